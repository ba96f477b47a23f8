/* td_dsp_dense.h: one dense stage of the DSP backend, included once per stage by the generated
   tinydrive_<model>_dsp.c (tinydrive/targets/dsp.py:_dense_stage), after it defines:
     TD_STAGE             the stage function's name
     TD_W, TD_FIELD       the packed int16 weights, and the inputs (padded to even)
     TD_X                 the int16 input buffer
     TD_STORE             int8_t for the last stage (the logits), int16_t otherwise
     TD_BLOCKS, TD_OUT_CH blocks of TD_BLOCK output channels, and the outputs
     TD_REQUANT           the requantization of a[q] + bias of output c
     TD_OUT_ZERO, TD_ACT_MIN, TD_ACT_MAX   the output's zero point and clamp
   It #undefs them at the end. */
static void TD_STAGE(TD_STORE *y)
{
    int ob, q;
    for (ob = 0; ob < TD_BLOCKS; ++ob) {
        const int16_t *w = TD_W + ob * (TD_FIELD * TD_BLOCK);
        int32_t a[4] = {0, 0, 0, 0}, a0 = 0, a1 = 0, a2 = 0, a3 = 0;
        int p;
#pragma GCC unroll 8
        for (p = 0; p < TD_FIELD / 2; ++p) {
            const uint32_t c0 = td_ld(TD_X + 2 * p);
            const int16_t *wp = w + (2 * TD_BLOCK) * p;
            a0 = __smlad(c0, td_ld(wp), a0);
            a1 = __smlad(c0, td_ld(wp + 2), a1);
            a2 = __smlad(c0, td_ld(wp + 4), a2);
            a3 = __smlad(c0, td_ld(wp + 6), a3);
        }
        a[0] = a0; a[1] = a1; a[2] = a2; a[3] = a3;
        for (q = 0; q < TD_BLOCK; ++q) {
            const int c = ob * TD_BLOCK + q;
            if (c >= TD_OUT_CH) break;
            y[c] = (TD_STORE)td_clamp(TD_OUT_ZERO + TD_REQUANT, TD_ACT_MIN, TD_ACT_MAX);
        }
    }
}

#undef TD_STAGE
#undef TD_W
#undef TD_FIELD
#undef TD_X
#undef TD_STORE
#undef TD_BLOCKS
#undef TD_OUT_CH
#undef TD_REQUANT
#undef TD_OUT_ZERO
#undef TD_ACT_MIN
#undef TD_ACT_MAX
