/* td_cmsis_run.h: the cmsis-nn backend's entry point, included last by the generated tinydrive_<model>_cmsis.c
   (tinydrive/targets/cmsis.py), after it defines TD_RUN (tinydrive_<model>_run), TD_LINE and TD_STATES (pixels
   and logits per line), TD_LAST (the buffer the last layer writes) and TD_LAYERS (the layer macros of
   td_cmsis.h, in order, each after its TD_MARK("L<i>")). */
int TD_RUN(const uint8_t line[TD_LINE], int8_t logits[TD_STATES])
{
    cmsis_nn_context ctx = {td_scratch, TD_SCRATCH};
    int i, best = 0;
    TD_MARK("in");
    for (i = 0; i < TD_LINE; ++i) td_a[i] = (int8_t)((int32_t)line[i] - 128);
    TD_LAYERS
    TD_MARK("out");
    for (i = 0; i < TD_STATES; ++i) {
        logits[i] = TD_LAST[i];
        if (logits[i] > logits[best]) best = i;
    }
    return best;
}
