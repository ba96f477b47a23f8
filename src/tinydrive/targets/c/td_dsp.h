/* td_dsp.h: the Cortex-M4 DSP backend's helpers and buffers (tinydrive/targets/dsp.py explains the kernels).
   Included first by every generated tinydrive_<model>_dsp.c, after it defines:
     TD_TFLITE      1: the tflite scheme's requantization; 0: pow2 shifts
     TD_LINE_COPY   int16 elements of each copy of the line (143 + padding, even)
     TD_BUF_ELEMS   int16 elements of each of the two activation buffers
     TD_ACC_WORDS   int32 accumulators one convolution pass stores */
#include <stdint.h>
#include <arm_acle.h>

#ifndef TD_MARK
#define TD_MARK(name)
#endif

/* one unaligned-safe 32-bit load (two int16 values): GCC emits a single LDR on the Cortex-M4 */
static inline uint32_t td_ld(const int16_t *p)
{
    uint32_t v;
    __builtin_memcpy(&v, p, 4);
    return v;
}

static inline int32_t td_clamp(int32_t v, int32_t lo, int32_t hi)
{
    if (lo == -128 && hi == 127) return __ssat(v, 8); /* the constant bounds fold: one SSAT */
    if (hi == 127) { v = __ssat(v, 8); return v < lo ? lo : v; }
    return v < lo ? lo : (v > hi ? hi : v);
}

#if TD_TFLITE
/* TFLM MultiplyByQuantizedMultiplier for a positive multiplier and |acc| < 2^30 (see tinydrive/targets/dsp.py) */
static inline int32_t td_rq(int32_t acc, int32_t m, int32_t left, int32_t right)
{
    int32_t x = (int32_t)((uint32_t)acc << left);
    x = (int32_t)(((int64_t)x * m + (1 << 30)) >> 31);
    if (right > 0) x = (x + (1 << (right - 1)) + (x >> 31)) >> right;
    return x;
}

/* the same when the layer never shifts left and always right (right >= 1) */
static inline int32_t td_rq_right(int32_t acc, int32_t m, int32_t right)
{
    const int32_t x = (int32_t)(((int64_t)acc * m + (1 << 30)) >> 31);
    return (x + (1 << (right - 1)) + (x >> 31)) >> right;
}
#else
/* power-of-two requantization: (acc + 2^(s-1)) >> s, or a saturated left shift (|acc| < 2^30) */
static inline int32_t td_rq(int32_t acc, int32_t shift)
{
    int64_t v;
    if (shift > 0) return (acc + (1 << (shift - 1))) >> shift;
    v = (int64_t)acc * ((int64_t)1 << (-shift));
    return v > INT32_MAX ? INT32_MAX : (v < INT32_MIN ? INT32_MIN : (int32_t)v);
}

/* the same when every shift of the layer is a right shift (shift >= 1) */
static inline int32_t td_rq_right(int32_t acc, int32_t shift)
{
    return (acc + (1 << (shift - 1))) >> shift;
}
#endif

/* the line as int16 (q = x - 128), and shifted by one pixel so that odd positions' pairs are word-aligned */
static int16_t td_x_a[2 * TD_LINE_COPY] __attribute__((aligned(4)));
static int16_t td_buf0[TD_BUF_ELEMS] __attribute__((aligned(4)));
static int16_t td_buf1[TD_BUF_ELEMS] __attribute__((aligned(4)));
static int32_t td_acc[TD_ACC_WORDS];
