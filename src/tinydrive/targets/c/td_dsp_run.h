/* td_dsp_run.h: the DSP backend's entry point, included last by the generated tinydrive_<model>_dsp.c
   (tinydrive/targets/dsp.py), after it defines TD_RUN (tinydrive_<model>_run), TD_LINE and TD_STATES (pixels and
   logits per line), TD_SHIFTED (1: the first convolution reads the line's one-pixel-shifted copy) and TD_STAGES
   (the stage calls, in order, each after its TD_MARK("L<i>")). */
int TD_RUN(const uint8_t line[TD_LINE], int8_t logits[TD_STATES])
{
    int i, best = 0;
    TD_MARK("in");
    for (i = 0; i < TD_LINE; ++i) td_x_a[i] = (int16_t)((int32_t)line[i] - 128);
#if TD_SHIFTED
    for (i = 0; i < TD_LINE - 1; ++i) td_x_a[TD_LINE_COPY + i] = td_x_a[i + 1];
#endif
    TD_STAGES
    TD_MARK("out");
    for (i = 1; i < TD_STATES; ++i) if (logits[i] > logits[best]) best = i;
    return best;
}
