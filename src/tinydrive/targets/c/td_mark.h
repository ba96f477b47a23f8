/* tinydrive firmware: markers, a global label td_mark_<name>_<n> where the code reaches them (no instruction) */
/* Layer markers: a global label per call site, for the cycle counter (tinydrive/targets/cycles.py); no instruction.
   %= makes each copy unique when the compiler duplicates a marker's block. Force-included (-include) in every
   source of the firmware; outside it the generated modules define TD_MARK to nothing. */
#define TD_MARK(name) __asm__ volatile(".global td_mark_" name "_%=\ntd_mark_" name "_%=:" ::: "memory")
