/* td_dsp_dot.h: one convolution's dot-product kernel, a naked Thumb-2 function, included once per convolution by
   the generated tinydrive_<model>_dsp.c (tinydrive/targets/dsp.py:_dot_kernel explains the registers), after it
   defines TD_DOT (the function's name) and TD_DOT_ASM (its instructions, unrolled for the receptive field).
   It #undefs TD_DOT_ASM at the end; TD_DOT stays for the stage (td_dsp_conv.h). */
__attribute__((naked, noinline)) static void TD_DOT(const int16_t *x, const int16_t *w, int32_t *acc,
                                                    const int16_t *x_end)
{
    __asm__ volatile(
        TD_DOT_ASM
    );
}

#undef TD_DOT_ASM
