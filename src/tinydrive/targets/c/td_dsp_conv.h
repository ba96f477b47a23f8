/* td_dsp_conv.h: one convolution stage of the DSP backend (and the max pool fused into it), included once per
   stage by the generated tinydrive_<model>_dsp.c (tinydrive/targets/dsp.py:_conv_stage), after it defines:
     TD_STAGE, TD_DOT     the stage function's name, and its dot-product kernel's (generated Thumb-2)
     TD_W, TD_FIELD       the packed int16 weights, and the receptive field's length (even)
     TD_STORE             int8_t for the last stage (the logits), int16_t otherwise
     TD_BLOCKS, TD_OUT_CH blocks of TD_BLOCK output channels, and the channels
     TD_X, TD_X_END       where the first pass reads, and how far past it the passes stop (int16 elements)
     TD_POOLED, TD_POOL_KERNEL, TD_POOL_STRIDE   pooled outputs per channel, the pool's window and stride (1, 1: none)
     TD_CONSTANTS         the declaration of one channel's bias and requantization constants
     TD_REQUANT           the requantization of best + bias with them
     TD_OUT_ZERO, TD_ACT_MIN, TD_ACT_MAX   the output's zero point and clamp
   It #undefs them at the end. */
static void TD_STAGE(TD_STORE *y)
{
    int ob, j, q, r;
    for (ob = 0; ob < TD_BLOCKS; ++ob) {
        TD_DOT(TD_X, TD_W + ob * (TD_FIELD * TD_BLOCK), td_acc, TD_X + TD_X_END);
        for (q = 0; q < (TD_OUT_CH < TD_BLOCK ? TD_OUT_CH : TD_BLOCK); ++q) {
            const int c = ob * TD_BLOCK + q;
            const int32_t *acc = td_acc + q;
            TD_STORE *out = y + c;
            TD_CONSTANTS
            if (c >= TD_OUT_CH) break;
            /* max(requant(a_k)) = requant(max(a_k)): the pool takes the raw accumulators' maximum */
            for (j = 0; j < TD_POOLED; ++j, acc += TD_BLOCK * TD_POOL_STRIDE, out += TD_OUT_CH) {
                int32_t best = acc[0];
#pragma GCC unroll 8
                for (r = 1; r < TD_POOL_KERNEL; ++r) if (acc[TD_BLOCK * r] > best) best = acc[TD_BLOCK * r];
                *out = (TD_STORE)td_clamp(TD_OUT_ZERO + TD_REQUANT, TD_ACT_MIN, TD_ACT_MAX);
            }
        }
    }
}

#undef TD_STAGE
#undef TD_DOT
#undef TD_W
#undef TD_FIELD
#undef TD_STORE
#undef TD_BLOCKS
#undef TD_OUT_CH
#undef TD_X
#undef TD_X_END
#undef TD_POOLED
#undef TD_POOL_KERNEL
#undef TD_POOL_STRIDE
#undef TD_CONSTANTS
#undef TD_REQUANT
#undef TD_OUT_ZERO
#undef TD_ACT_MIN
#undef TD_ACT_MAX
