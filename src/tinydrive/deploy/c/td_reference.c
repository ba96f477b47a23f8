/* td_reference.c: the reference kernels and the entry point of the generated C. tinydrive/deploy/c_export.py
   pastes this file into every tinydrive_<model>.c after the generated part (the exported module stays two
   files), which defines:
     TD_TFLITE      1: the tflite scheme's requantization (Q31 multiplier, double rounding); 0: pow2 shifts
     TD_RUN         the entry point, tinydrive_<model>_run
     TD_INPUT       pixels per line; TD_OUTPUT logits per line
     TD_IN_OFFSET   where the input sits in the arena; TD_OUT_OFFSET where the logits do
     TD_LAYERS      the per-layer kernel calls, in order, each after its TD_MARK("L<i>")
     arena          the static activation arena, and the layers' const tables
   C99, integer only: each kernel is the loop nest of its tinydrive/quant/engine.py operator, bit for bit. */

#ifndef TD_MARK
#define TD_MARK(name) /* a layer marker for the firmware's cycle counter; nothing here */
#endif

/* ---- arithmetic (reference: tinydrive/quant/arith.py) ---------------------- */

/* floor(x / 2^s) for s >= 0, without relying on signed right shifts */
static int64_t td_floor_shift(int64_t x, int s)
{
    const int64_t d = (int64_t)1 << s;
    return x >= 0 ? x / d : -((-x + d - 1) / d);
}

#if TD_TFLITE
/* gemmlowp SaturatingRoundingDoublingHighMul */
static int32_t td_srdhm(int32_t a, int32_t b)
{
    int64_t ab, nudge;
    if (a == INT32_MIN && b == INT32_MIN) return INT32_MAX;
    ab = (int64_t)a * (int64_t)b;
    nudge = ab >= 0 ? ((int64_t)1 << 30) : (1 - ((int64_t)1 << 30));
    return (int32_t)((ab + nudge) / ((int64_t)1 << 31)); /* C division truncates toward zero */
}

/* gemmlowp RoundingDivideByPOT: x / 2^e rounded half away from zero */
static int32_t td_rdbpot(int32_t x, int e)
{
    const int64_t mask = ((int64_t)1 << e) - 1;
    const int64_t remainder = (int64_t)x & mask;
    const int64_t threshold = (mask >> 1) + (x < 0 ? 1 : 0);
    return (int32_t)(td_floor_shift(x, e) + (remainder > threshold ? 1 : 0));
}

/* TFLM MultiplyByQuantizedMultiplier (double rounding, the CMSIS-NN default) */
static int32_t td_requant(int32_t acc, int32_t multiplier, int32_t shift)
{
    const int left = shift > 0 ? (int)shift : 0;
    const int right = shift > 0 ? 0 : (int)-shift;
    return td_rdbpot(td_srdhm((int32_t)((int64_t)acc * ((int64_t)1 << left)), multiplier), right);
}
#else
static int32_t td_sat32(int64_t x)
{
    return x > INT32_MAX ? INT32_MAX : (x < INT32_MIN ? INT32_MIN : (int32_t)x);
}

/* power-of-two requantization: (acc + 2^(s-1)) >> s, or a saturated left shift */
static int32_t td_requant(int32_t acc, int32_t multiplier, int32_t shift)
{
    (void)multiplier;
    if (shift > 0) return td_sat32(td_floor_shift((int64_t)acc + ((int64_t)1 << (shift - 1)), (int)shift));
    return td_sat32((int64_t)acc * ((int64_t)1 << (-shift)));
}
#endif

static int8_t td_clamp(int32_t v, int32_t lo, int32_t hi)
{
    return (int8_t)(v < lo ? lo : (v > hi ? hi : v));
}

/* ---- kernels (reference: tinydrive/quant/engine.py) ------------------------ */

/* out[o][t] = clamp(Z_out + requant(bias[o] + sum_{i,k} (in[i][t*stride+k] - Z_in) * w[o][i][k])) */
static void td_conv1d(const int8_t *in, int in_ch, int in_len, const int8_t *w, const int32_t *bias,
                      const int32_t *mult, const int32_t *shift, int out_ch, int kernel, int stride,
                      int32_t in_zero, int32_t out_zero, int32_t act_min, int32_t act_max, int8_t *out)
{
    const int out_len = (in_len - kernel) / stride + 1;
    int o, t, i, k;
    for (o = 0; o < out_ch; ++o) {
        for (t = 0; t < out_len; ++t) {
            int32_t acc = bias[o];
            for (i = 0; i < in_ch; ++i) {
                const int8_t *x = in + i * in_len + t * stride;
                const int8_t *wk = w + (o * in_ch + i) * kernel;
                for (k = 0; k < kernel; ++k) acc += ((int32_t)x[k] - in_zero) * (int32_t)wk[k];
            }
            out[o * out_len + t] = td_clamp(out_zero + td_requant(acc, mult ? mult[o] : 0, shift[o]), act_min,
                                            act_max);
        }
    }
}

static void td_max_pool1d(const int8_t *in, int ch, int in_len, int kernel, int stride, int8_t *out)
{
    const int out_len = (in_len - kernel) / stride + 1;
    int c, t, k;
    for (c = 0; c < ch; ++c) {
        for (t = 0; t < out_len; ++t) {
            int8_t m = in[c * in_len + t * stride];
            for (k = 1; k < kernel; ++k) {
                const int8_t v = in[c * in_len + t * stride + k];
                if (v > m) m = v;
            }
            out[c * out_len + t] = m;
        }
    }
}

/* out[o] = clamp(Z_out + requant(bias[o] + sum_i (in[i] - Z_in) * w[o][i])); in is flattened channel-major */
static void td_fully_connected(const int8_t *in, int n_in, const int8_t *w, const int32_t *bias,
                               const int32_t *mult, const int32_t *shift, int n_out, int32_t in_zero,
                               int32_t out_zero, int32_t act_min, int32_t act_max, int8_t *out)
{
    int o, i;
    for (o = 0; o < n_out; ++o) {
        int32_t acc = bias[o];
        const int8_t *wo = w + o * n_in;
        for (i = 0; i < n_in; ++i) acc += ((int32_t)in[i] - in_zero) * (int32_t)wo[i];
        out[o] = td_clamp(out_zero + td_requant(acc, mult ? mult[o] : 0, shift[o]), act_min, act_max);
    }
}

/* ---- the entry point ------------------------------------------------------- */

int TD_RUN(const uint8_t line[TD_INPUT], int8_t logits[TD_OUTPUT])
{
    int i, best = 0;
    TD_MARK("in");
    for (i = 0; i < TD_INPUT; ++i) arena[TD_IN_OFFSET + i] = (int8_t)((int32_t)line[i] - 128); /* q = x - 128 */
    TD_LAYERS
    TD_MARK("out");
    for (i = 0; i < TD_OUTPUT; ++i) {
        logits[i] = arena[TD_OUT_OFFSET + i];
        if (logits[i] > logits[best]) best = i;
    }
    return best;
}
