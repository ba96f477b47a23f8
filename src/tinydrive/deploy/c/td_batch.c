/* td_batch.c: the host build's batch wrapper around one generated module (tinydrive/deploy/host.py).
   TD_RUN (the module's entry point), TD_LINE and TD_STATES come as -D flags from the Python, so that the
   compiled library's cache key (its sources and flags) names everything it was built from. */
#include <stdint.h>

int TD_RUN(const uint8_t line[TD_LINE], int8_t logits[TD_STATES]);

/* every line of a batch through the generated module, in order */
int td_run_batch(const uint8_t *lines, int n, int8_t *logits)
{
    int i;
    for (i = 0; i < n; ++i) TD_RUN(lines + (long)i * TD_LINE, logits + (long)i * TD_STATES);
    return n;
}
