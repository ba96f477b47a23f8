/*
 * Fused training and inference kernels for tiny 1-D CNNs (the VNN family, LeNet5).
 *
 * Why: at these sizes PyTorch on a CPU spends its time in memory-bound passes
 * over batch-sized tensors (the first conv's output alone is B x 32 x 139
 * floats) and in dispatch, not in arithmetic. Here a block of samples runs
 * its whole forward and backward pass layer by layer in buffers that stay in
 * L1/L2, and only the weight gradients are accumulated across blocks. Python
 * calls these functions through ctypes from several threads at once (ctypes
 * releases the GIL), each thread on its own slice of the batch and its own
 * gradient buffer.
 *
 * A network is a list of layers, SPEC_W int32 each:
 *   CONV  {L_CONV, c_in, c_out, kernel, stride, l_in, l_out, relu}
 *   POOL  {L_POOL, c, kernel, stride, l_in, l_out, 0, 0}           (max-pooling)
 *   DENSE {L_DENSE, n_in, n_out, relu, dropout, 0, 0, 0}           (dropout before it)
 * Activations are channels-last: element (position l, channel c) of a layer's
 * output lives at l * C + c, so a conv window is one contiguous run and the
 * inner loops run over output channels (vectorizable, no reductions).
 * Parameters, in layer order: CONV W[k][c_in][c_out] then b[c_out]; DENSE
 * W[n_in][n_out] then b[n_out], where a DENSE input index is l * C + c. The
 * Python side converts to and from PyTorch's layouts.
 *
 * The semantics equal PyTorch's Conv1d (no padding) -> ReLU -> MaxPool1d
 * (first maximum wins) -> Flatten -> Dropout -> Linear, and cross-entropy with
 * mean reduction (grad_scale = 1 / batch). Dropout masks come from a counter
 * hash of (seed, global sample index, layer, element), so results do not
 * depend on how the batch is split across threads.
 */
#if defined(__GNUC__) && !defined(__clang__)
/* Keep short copy loops inline: GCC would otherwise turn each into a memcpy call,
 * which for rows of 6-32 floats costs more than the copy. */
#pragma GCC optimize("no-tree-loop-distribute-patterns")
#endif
#include <math.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

/* The constants this file shares with Python come from tinydrive.train.kernels as -D flags
 * (layer spec layout from kernels.py, lookup table from data/lut.py, inner columns from
 * train/augment.py), so the two sides cannot drift apart. */
#if !defined(TD_SPEC_WIDTH) || !defined(TD_LAYER_CONV) || !defined(TD_LAYER_POOL) || !defined(TD_LAYER_DENSE) || \
    !defined(TD_LUT_KNEE) || !defined(TD_LUT_OFFSET) || !defined(TD_LUT_SPLIT) || !defined(TD_INNER_FIRST)
#error "compile through tinydrive.train.kernels, which defines the TD_* constants"
#endif
#define SPEC_W TD_SPEC_WIDTH
enum { L_CONV = TD_LAYER_CONV, L_POOL = TD_LAYER_POOL, L_DENSE = TD_LAYER_DENSE };

static inline uint64_t splitmix64(uint64_t x) {
    x += 0x9E3779B97F4A7C15ULL;
    x = (x ^ (x >> 30)) * 0xBF58476D1CE4E5B9ULL;
    x = (x ^ (x >> 27)) * 0x94D049BB133111EBULL;
    return x ^ (x >> 31);
}

static int out_size(const int32_t *L) {
    switch (L[0]) {
    case L_CONV: return L[2] * L[6];
    case L_POOL: return L[1] * L[5];
    default: return L[2];
    }
}

static int in_size(const int32_t *L) {
    switch (L[0]) {
    case L_CONV: return L[1] * L[5];
    case L_POOL: return L[1] * L[4];
    default: return L[1];
    }
}

static int param_size(const int32_t *L) {
    switch (L[0]) {
    case L_CONV: return L[3] * L[1] * L[2] + L[2];
    case L_DENSE: return L[1] * L[2] + L[2];
    default: return 0;
    }
}

/* Number of float parameters of a network, or -1 if the spec is inconsistent. */
static int param_count(const int32_t *spec, int n_layers) {
    int total = 0;
    for (int i = 0; i < n_layers; i++) {
        const int32_t *L = spec + i * SPEC_W;
        if (L[0] < L_CONV || L[0] > L_DENSE) return -1;
        if (i > 0 && in_size(L) != out_size(spec + (i - 1) * SPEC_W)) return -1;
        total += param_size(L);
    }
    return total;
}

/* Samples processed together, layer by layer: as many as keep a block's
 * activations and gradients within about 2 MB (L2), between 4 and 64. */
#define BLOCK_BYTES (2 << 20)
#define SB_MIN 4
#define SB_MAX 64

/*
 * The one arithmetic primitive: C[m][n] += sum_k A[m * a_rs + k * a_cs] * B[k * ldb + n],
 * for m < M, n < N, k < K. Rows of C must not overlap. Register blocks keep 8
 * independent vector accumulators across the k loop (enough to hide the FMA
 * latency); the last N % VW columns go through zero-padded scratch.
 */
/* Vector width in floats: 16 where AVX-512 is available (-march=native), else 8. */
#if defined(__AVX512F__)
#define VW 16
#else
#define VW 8
#endif
typedef float vf __attribute__((vector_size(VW * 4)));

/* The vector width this build uses, in floats (16 with AVX-512, else 8). */
int td_vector_width(void) { return VW; }

static inline vf loadv(const float *p) { vf v; memcpy(&v, p, sizeof v); return v; }
static inline void storev(float *p, vf v) { memcpy(p, &v, sizeof v); }

/* Short copies inline (a libc memcpy call per conv row costs more than the copy). */
static inline void copy_floats(float *restrict dst, const float *restrict src, int n) {
    int i = 0;
    for (; i + VW <= n; i += VW) storev(dst + i, loadv(src + i));
    for (; i < n; i++) dst[i] = src[i];
}

/* One row of C, full vectors only (N a multiple of VW). */
static void gemm_row(int N, int K, const float *a, int a_cs, const float *B, int ldb, float *c) {
    int n = 0;
    for (; n + 2 * VW <= N; n += 2 * VW) {
        vf c0 = loadv(c + n), c1 = loadv(c + n + VW);
        vf d0 = {0}, d1 = {0};
        int k = 0;
        for (; k + 2 <= K; k += 2) { /* two k per step: 4 independent chains */
            const float av = a[(size_t)k * a_cs], aw = a[(size_t)(k + 1) * a_cs];
            const float *b = B + (size_t)k * ldb + n, *b2 = b + ldb;
            c0 += av * loadv(b); c1 += av * loadv(b + VW); d0 += aw * loadv(b2); d1 += aw * loadv(b2 + VW);
        }
        for (; k < K; k++) {
            const float av = a[(size_t)k * a_cs];
            const float *b = B + (size_t)k * ldb + n;
            c0 += av * loadv(b); c1 += av * loadv(b + VW);
        }
        storev(c + n, c0 + d0); storev(c + n + VW, c1 + d1);
    }
    for (; n + VW <= N; n += VW) {
        vf c0 = loadv(c + n), d0 = {0};
        int k = 0;
        for (; k + 2 <= K; k += 2) {
            c0 += a[(size_t)k * a_cs] * loadv(B + (size_t)k * ldb + n);
            d0 += a[(size_t)(k + 1) * a_cs] * loadv(B + (size_t)(k + 1) * ldb + n);
        }
        for (; k < K; k++) c0 += a[(size_t)k * a_cs] * loadv(B + (size_t)k * ldb + n);
        storev(c + n, c0 + d0);
    }
}

/* Full vector-width column blocks only (NV = a multiple of VW). Blocks of 4 rows x 2
 * vectors, or 8 rows x 1 vector, keep 8 independent accumulators in registers. */
static void gemm_blocks(int M, int NV, int K, const float *A, int a_rs, int a_cs, const float *B, int ldb,
                        float *C, int ldc) {
    int n = 0;
    for (; n + 2 * VW <= NV; n += 2 * VW) {
        int m = 0;
        for (; m + 4 <= M; m += 4) {
            const float *a0 = A + (size_t)m * a_rs, *a1 = a0 + a_rs, *a2 = a1 + a_rs, *a3 = a2 + a_rs;
            float *r0 = C + (size_t)m * ldc + n, *r1 = r0 + ldc, *r2 = r1 + ldc, *r3 = r2 + ldc;
            vf x00 = loadv(r0), x01 = loadv(r0 + VW), x10 = loadv(r1), x11 = loadv(r1 + VW);
            vf x20 = loadv(r2), x21 = loadv(r2 + VW), x30 = loadv(r3), x31 = loadv(r3 + VW);
            for (int k = 0; k < K; k++) {
                const float *b = B + (size_t)k * ldb + n;
                const vf b0 = loadv(b), b1 = loadv(b + VW);
                const size_t ka = (size_t)k * a_cs;
                const float s0 = a0[ka], s1 = a1[ka], s2 = a2[ka], s3 = a3[ka];
                x00 += s0 * b0; x01 += s0 * b1; x10 += s1 * b0; x11 += s1 * b1;
                x20 += s2 * b0; x21 += s2 * b1; x30 += s3 * b0; x31 += s3 * b1;
            }
            storev(r0, x00); storev(r0 + VW, x01); storev(r1, x10); storev(r1 + VW, x11);
            storev(r2, x20); storev(r2 + VW, x21); storev(r3, x30); storev(r3 + VW, x31);
        }
        for (; m < M; m++) gemm_row(2 * VW, K, A + (size_t)m * a_rs, a_cs, B + n, ldb, C + (size_t)m * ldc + n);
    }
    for (; n + VW <= NV; n += VW) {
        int m = 0;
        for (; m + 8 <= M; m += 8) {
            const float *a0 = A + (size_t)m * a_rs;
            float *r0 = C + (size_t)m * ldc + n;
            vf x[8];
            for (int i = 0; i < 8; i++) x[i] = loadv(r0 + (size_t)i * ldc);
            for (int k = 0; k < K; k++) {
                const vf b0 = loadv(B + (size_t)k * ldb + n);
                const float *ak = a0 + (size_t)k * a_cs;
                for (int i = 0; i < 8; i++) x[i] += ak[(size_t)i * a_rs] * b0;
            }
            for (int i = 0; i < 8; i++) storev(r0 + (size_t)i * ldc, x[i]);
        }
        for (; m < M; m++) gemm_row(VW, K, A + (size_t)m * a_rs, a_cs, B + n, ldb, C + (size_t)m * ldc + n);
    }
}

/* A per-thread scratch buffer that grows as needed (never shrinks, never freed
 * while the thread lives: the Python side keeps a fixed pool of threads). */
static __thread float *tl_scratch = NULL;
static __thread size_t tl_scratch_n = 0;

static float *scratch(size_t n) {
    if (n > tl_scratch_n) {
        free(tl_scratch);
        tl_scratch = malloc(sizeof(float) * n);
        if (!tl_scratch) abort();
        tl_scratch_n = n;
    }
    return tl_scratch;
}

static void gemm_acc(int M, int N, int K, const float *A, int a_rs, int a_cs, const float *B, int ldb,
                     float *C, int ldc) {
    const int nv = N - N % VW, rest = N - nv;
    if (M <= 0 || K <= 0) return;
    if (nv) gemm_blocks(M, nv, K, A, a_rs, a_cs, B, ldb, C, ldc);
    if (!rest) return;
    /* The last N % VW columns: copy them into zero-padded VW-wide scratch, so
     * they run through the vector kernel too instead of a scalar loop. */
    float *bp = scratch((size_t)(K + M) * VW), *cp = bp + (size_t)K * VW;
    memset(bp, 0, sizeof(float) * (size_t)(K + M) * VW);
    for (int k = 0; k < K; k++) copy_floats(bp + (size_t)k * VW, B + (size_t)k * ldb + nv, rest);
    for (int m = 0; m < M; m++) copy_floats(cp + (size_t)m * VW, C + (size_t)m * ldc + nv, rest);
    gemm_blocks(M, VW, K, A, a_rs, a_cs, bp, VW, cp, VW);
    for (int m = 0; m < M; m++) copy_floats(C + (size_t)m * ldc + nv, cp + (size_t)m * VW, rest);
}

static void relu_inplace(float *x, int n) {
    for (int i = 0; i < n; i++) x[i] = x[i] > 0.f ? x[i] : 0.f;
}

/* Zero the gradient where the ReLU output was zero. */
static void relu_backward(const float *out, float *dout, int n) {
    for (int i = 0; i < n; i++) dout[i] = out[i] > 0.f ? dout[i] : 0.f;
}

static void conv_forward(const int32_t *L, const float *W, const float *in, float *out) {
    const int cin = L[1], cout = L[2], k = L[3], s = L[4], lout = L[6];
    const int kc = k * cin;
    const float *b = W + kc * cout;
    for (int l = 0; l < lout; l++) copy_floats(out + l * cout, b, cout);
    /* Y[l][co] += sum_j window_l[j] * W[j][co]; window_l starts at in + l * s * cin */
    gemm_acc(lout, cout, kc, in, s * cin, 1, W, cout, out, cout);
    if (L[7]) relu_inplace(out, lout * cout);
}

/* dy is already masked by the ReLU. din (may be NULL) is overwritten; tmp holds l_out x kc floats. */
static void conv_backward(const int32_t *L, const float *WT, const float *in, const float *dy,
                          float *dW, float *din, float *tmp) {
    const int cin = L[1], cout = L[2], k = L[3], s = L[4], lin = L[5], lout = L[6];
    const int kc = k * cin;
    float *db = dW + kc * cout;
    for (int l = 0; l < lout; l++)
        for (int co = 0; co < cout; co++) db[co] += dy[l * cout + co];
    /* dW[j][co] += sum_l window_l[j] * dy[l][co] */
    gemm_acc(kc, cout, lout, in, 1, s * cin, dy, cout, dW, cout);
    if (!din) return;
    /* dwindow_l[j] = sum_co dy[l][co] * W[j][co] (WT[co][j] = W[j][co]); then overlap-add */
    memset(tmp, 0, sizeof(float) * lout * kc);
    gemm_acc(lout, kc, cout, dy, cout, 1, WT, kc, tmp, kc);
    memset(din, 0, sizeof(float) * lin * cin);
    for (int l = 0; l < lout; l++) {
        float *d = din + l * s * cin;
        const float *t = tmp + l * kc;
        for (int j = 0; j < kc; j++) d[j] += t[j];
    }
}

static void pool_forward(const int32_t *L, const float *in, float *out, int32_t *arg) {
    const int c = L[1], k = L[2], s = L[3], lout = L[5];
    for (int l = 0; l < lout; l++) {
        float *y = out + l * c;
        int32_t *a = arg + l * c;
        const int start = l * s;
        copy_floats(y, in + start * c, c);
        for (int ch = 0; ch < c; ch++) a[ch] = start;
        for (int kk = 1; kk < k; kk++) {
            const float *x = in + (start + kk) * c;
            const int32_t pos = start + kk;
            for (int ch = 0; ch < c; ch++) { /* branch-free, so it vectorizes; first maximum wins */
                const int gt = x[ch] > y[ch];
                y[ch] = gt ? x[ch] : y[ch];
                a[ch] = gt ? pos : a[ch];
            }
        }
    }
}

static void pool_backward(const int32_t *L, const int32_t *arg, const float *dy, float *din) {
    const int c = L[1], lin = L[4], lout = L[5];
    memset(din, 0, sizeof(float) * c * lin);
    for (int l = 0; l < lout; l++)
        for (int ch = 0; ch < c; ch++) din[arg[l * c + ch] * c + ch] += dy[l * c + ch];
}

/* Per-call buffers: for activation a (a = 0 the input, a = i + 1 the output of
 * layer i), sb samples of size[a] floats each, sample-major. */
typedef struct {
    int *size, *par_off;
    float **act, **grad, **drop, **mask;
    int32_t **arg;
    float *wt, *tmp;
    int n_act, sb;
} work_t;

static void work_free(work_t *w) {
    for (int a = 0; a < w->n_act; a++) {
        if (w->act) free(w->act[a]);
        if (w->grad) free(w->grad[a]);
        if (w->drop) free(w->drop[a]);
        if (w->mask) free(w->mask[a]);
        if (w->arg) free(w->arg[a]);
    }
    free(w->act); free(w->grad); free(w->drop); free(w->mask); free(w->arg);
    free(w->size); free(w->par_off); free(w->wt); free(w->tmp);
}

static int work_alloc(work_t *w, const int32_t *spec, int n, int need_backward) {
    memset(w, 0, sizeof(*w));
    w->n_act = n + 1;
    w->size = malloc(sizeof(int) * (n + 1));
    w->par_off = malloc(sizeof(int) * (n + 1));
    w->act = calloc(n + 1, sizeof(float *));
    w->grad = calloc(n + 1, sizeof(float *));
    w->drop = calloc(n + 1, sizeof(float *));
    w->mask = calloc(n + 1, sizeof(float *));
    w->arg = calloc(n + 1, sizeof(int32_t *));
    if (!w->size || !w->par_off || !w->act || !w->grad || !w->drop || !w->mask || !w->arg)
        return -1;
    int p = 0, t = 0, tmp = 1;
    w->size[0] = in_size(spec);
    for (int i = 0; i < n; i++) {
        const int32_t *L = spec + i * SPEC_W;
        w->par_off[i] = p;
        p += param_size(L);
        t += param_size(L);
        w->size[i + 1] = out_size(L);
        if (L[0] == L_CONV && L[6] * L[3] * L[1] > tmp) tmp = L[6] * L[3] * L[1];
    }
    w->par_off[n] = p;
    size_t per_sample = 0;
    for (int a = 0; a <= n; a++) per_sample += (size_t)w->size[a] * sizeof(float) * (need_backward ? 3 : 2);
    int sb = (int)(BLOCK_BYTES / (per_sample ? per_sample : 1));
    sb = sb < SB_MIN ? SB_MIN : (sb > SB_MAX ? SB_MAX : sb);
    w->sb = sb - sb % 4;
    for (int a = 0; a <= n; a++) {
        const size_t sz = (size_t)w->sb * w->size[a];
        w->act[a] = calloc(sz, sizeof(float));
        if (!w->act[a]) return -1;
        if (a < n && spec[a * SPEC_W] == L_DENSE) {
            w->drop[a] = calloc(sz, sizeof(float));
            w->mask[a] = calloc(sz, sizeof(float));
            if (!w->drop[a] || !w->mask[a]) return -1;
        }
        if (a > 0 && spec[(a - 1) * SPEC_W] == L_POOL) {
            w->arg[a] = calloc(sz, sizeof(int32_t));
            if (!w->arg[a]) return -1;
        }
        if (need_backward) {
            w->grad[a] = calloc(sz, sizeof(float));
            if (!w->grad[a]) return -1;
        }
    }
    if (need_backward) {
        w->wt = calloc((size_t)t + 1, sizeof(float));
        w->tmp = calloc((size_t)tmp, sizeof(float));
        if (!w->wt || !w->tmp) return -1;
    }
    return 0;
}

/* wt[co][j] = W[j][co] for convs and dense layers (used by the backward pass). */
static void transpose_weights(const int32_t *spec, int n, const float *params, float *wt) {
    int off = 0;
    for (int i = 0; i < n; i++) {
        const int32_t *L = spec + i * SPEC_W;
        int rows, cols;
        if (L[0] == L_CONV) { rows = L[3] * L[1]; cols = L[2]; }
        else if (L[0] == L_DENSE) { rows = L[1]; cols = L[2]; }
        else continue;
        const float *W = params + off;
        float *T = wt + off;
        for (int r = 0; r < rows; r++)
            for (int c = 0; c < cols; c++) T[c * rows + r] = W[r * cols + c];
        off += param_size(L);
    }
}

/* The transposed weights (n_params floats, same offsets as the parameters): compute
 * once per optimisation step and pass to td_train_lines. Returns 0 or -1. */
int td_transpose(const int32_t *spec, int n_layers, const float *params, float *wt) {
    if (param_count(spec, n_layers) < 0) return -1;
    transpose_weights(spec, n_layers, params, wt);
    return 0;
}

/* Each thread keeps the workspace of the last network it ran (one for training,
 * one for inference), so a call allocates nothing. */
static __thread work_t tl_work[2];
static __thread int32_t *tl_spec[2] = {NULL, NULL};
static __thread int tl_layers[2] = {0, 0};

static work_t *get_work(const int32_t *spec, int n, int need_backward) {
    const int i = need_backward ? 1 : 0;
    const size_t bytes = sizeof(int32_t) * (size_t)n * SPEC_W;
    if (tl_spec[i] && tl_layers[i] == n && memcmp(tl_spec[i], spec, bytes) == 0) return &tl_work[i];
    if (tl_spec[i]) { work_free(&tl_work[i]); free(tl_spec[i]); tl_spec[i] = NULL; }
    if (work_alloc(&tl_work[i], spec, n, need_backward) != 0) { work_free(&tl_work[i]); return NULL; }
    tl_spec[i] = malloc(bytes);
    if (!tl_spec[i]) { work_free(&tl_work[i]); return NULL; }
    memcpy(tl_spec[i], spec, bytes);
    tl_layers[i] = n;
    return &tl_work[i];
}

/* Forward ns <= w->sb samples (inputs already in act[0]); sample0 is the global index of the first. */
static void forward_block(const int32_t *spec, int n, const float *params, work_t *w, int ns,
                          float dropout, uint64_t seed, int64_t sample0) {
    const float keep = 1.f - dropout;
    const float scale = keep > 0.f ? 1.f / keep : 0.f;
    for (int i = 0; i < n; i++) {
        const int32_t *L = spec + i * SPEC_W;
        const int si = w->size[i], so = w->size[i + 1];
        float *in = w->act[i], *out = w->act[i + 1];
        const float *W = params + w->par_off[i];
        if (L[0] == L_CONV) {
            for (int s = 0; s < ns; s++) conv_forward(L, W, in + s * si, out + s * so);
        } else if (L[0] == L_POOL) {
            for (int s = 0; s < ns; s++) pool_forward(L, in + s * si, out + s * so, w->arg[i + 1] + s * so);
        } else {
            const int nin = L[1], nout = L[2];
            const float *src = in;
            if (L[4] && dropout > 0.f) {
                for (int s = 0; s < ns; s++) {
                    float *d = w->drop[i] + s * si, *m = w->mask[i] + s * si;
                    const float *x = in + s * si;
                    const uint64_t base = splitmix64(seed ^ splitmix64((uint64_t)(sample0 + s) * 131u + (uint64_t)i));
                    for (int j = 0; j < nin; j++) {
                        const uint64_t r = splitmix64(base + (uint64_t)j);
                        const float u = (float)(r >> 40) * (1.0f / 16777216.0f);
                        m[j] = u >= dropout ? scale : 0.f;
                        d[j] = x[j] * m[j];
                    }
                }
                src = w->drop[i];
            }
            for (int s = 0; s < ns; s++) copy_floats(out + s * nout, W + nin * nout, nout);
            gemm_acc(ns, nout, nin, src, nin, 1, W, nout, out, nout);
            if (L[3]) relu_inplace(out, ns * nout);
        }
    }
}

static void backward_block(const int32_t *spec, int n, const float *wt, work_t *w, int ns,
                           float dropout, float *grad) {
    for (int i = n - 1; i >= 0; i--) {
        const int32_t *L = spec + i * SPEC_W;
        const int si = w->size[i], so = w->size[i + 1];
        float *in = w->act[i], *out = w->act[i + 1];
        float *dout = w->grad[i + 1];
        float *din = i > 0 ? w->grad[i] : NULL;
        float *dW = grad + w->par_off[i];
        const float *WT = wt + w->par_off[i];
        if (L[0] == L_CONV) {
            if (L[7]) relu_backward(out, dout, ns * so);
            for (int s = 0; s < ns; s++)
                conv_backward(L, WT, in + s * si, dout + s * so, dW, din ? din + s * si : NULL, w->tmp);
        } else if (L[0] == L_POOL) {
            if (din)
                for (int s = 0; s < ns; s++) pool_backward(L, w->arg[i + 1] + s * so, dout + s * so, din + s * si);
        } else {
            const int nin = L[1], nout = L[2];
            if (L[3]) relu_backward(out, dout, ns * nout);
            const int dropped = L[4] && dropout > 0.f;
            const float *src = dropped ? w->drop[i] : in;
            float *db = dW + nin * nout;
            for (int s = 0; s < ns; s++)
                for (int o = 0; o < nout; o++) db[o] += dout[s * nout + o];
            /* dW[j][o] += sum_s src[s][j] * dout[s][o] */
            gemm_acc(nin, nout, ns, src, 1, nin, dout, nout, dW, nout);
            if (din) {
                memset(din, 0, sizeof(float) * ns * nin);
                gemm_acc(ns, nin, nout, dout, nout, 1, WT, nin, din, nin);
                if (dropped) {
                    const float *mk = w->mask[i];
                    for (int j = 0; j < ns * nin; j++) din[j] *= mk[j];
                }
            }
        }
    }
}

/*
 * Line-scan augmentation of one sample, the C twin of tinydrive.train.augment.apply_augment
 * (the numpy reference; tests check they agree). p holds {flags, shift, ratio, gain,
 * offset, sigma}; flags bit 1 mirrors the inner pixels 2..141, bit 2 rescales the
 * exposure through the published contrast lookup table. Output: float in [0, 1].
 */
#define INNER0 TD_INNER_FIRST
#define LUT_KNEE ((float)TD_LUT_KNEE)
#define LUT_OFFSET ((float)TD_LUT_OFFSET)
#define LUT_SPLIT ((float)TD_LUT_SPLIT)

static void augment_line(const uint8_t *line, int width, const float *p, uint64_t noise_seed,
                         int64_t sample, float *x) {
    const int flags = (int)p[0], shift = (int)p[1];
    const float ratio = p[2], gain = p[3], offset = p[4], sigma = p[5];
    const int inner = width - 3;
    for (int i = 0; i < width; i++) x[i] = (float)line[i];
    for (int i = 0; i < inner; i++) {
        int j = i - shift;
        j = j < 0 ? 0 : (j > inner - 1 ? inner - 1 : j);
        if (flags & 1) j = inner - 1 - j;
        x[INNER0 + i] = (float)line[INNER0 + j];
    }
    if (flags & 2) {
        for (int i = 0; i < width; i++) {
            const float raw = (x[i] < LUT_SPLIT ? x[i] : x[i] - LUT_OFFSET) * ratio;
            float y = raw < LUT_KNEE ? raw : raw + LUT_OFFSET;
            x[i] = y < 0.f ? 0.f : (y > 255.f ? 255.f : y);
        }
    }
    for (int i = 0; i < width; i++) x[i] = x[i] * gain + offset;
    if (sigma > 0.f) {
        const uint64_t base = splitmix64(noise_seed ^ splitmix64((uint64_t)sample * 0x632BE59BD9B4E019ULL));
        for (int i = 0; i < width; i++) {
            /* Irwin-Hall: four 16-bit uniforms of one hash, centred and scaled to unit variance */
            const uint64_t r = splitmix64(base + (uint64_t)i);
            const float u = (float)(r & 0xFFFF) + (float)((r >> 16) & 0xFFFF) + (float)((r >> 32) & 0xFFFF) +
                            (float)(r >> 48);
            const float z = (u * (1.f / 65536.f) - 2.f) * 1.7320508f;
            x[i] += z * sigma;
        }
    }
    for (int i = 0; i < width; i++) {
        const float y = x[i] < 0.f ? 0.f : (x[i] > 255.f ? 255.f : x[i]);
        x[i] = y * (float)(1.0 / 255.0);
    }
}

/*
 * Forward and backward over n samples from uint8 lines augmented on the fly; grad (param
 * layout) is overwritten with the sum.
 *   lines: n x l_in; aug: n x 6 (see augment_line); labels: n class indices; grad_scale
 *   multiplies dLoss/dlogits (1 / whole batch for a mean loss); sample_base: global index
 *   of lines[0] (for dropout and noise); wt: the weights transposed by td_transpose, or NULL.
 *   stats[0] += summed loss, stats[1] += correct predictions.
 * Returns 0, or -1 if memory could not be allocated or the spec is inconsistent.
 */
int td_train_lines(const int32_t *spec, int n_layers, const float *params, const float *wt, float *grad,
                   const uint8_t *lines, const float *aug, uint64_t noise_seed, const int32_t *labels, int n,
                   float dropout, uint64_t seed, int64_t sample_base, float grad_scale, double *stats) {
    const int n_params = param_count(spec, n_layers);
    if (n_params < 0) return -1;
    work_t *w = get_work(spec, n_layers, 1);
    if (!w) return -1;
    memset(grad, 0, sizeof(float) * (size_t)n_params);
    if (!wt) {
        transpose_weights(spec, n_layers, params, w->wt);
        wt = w->wt;
    }
    const int l_in = w->size[0], n_out = w->size[n_layers];
    double loss_sum = 0.0, correct = 0.0;
    for (int s0 = 0; s0 < n; s0 += w->sb) {
        const int ns = n - s0 < w->sb ? n - s0 : w->sb;
        for (int s = 0; s < ns; s++)
            augment_line(lines + (size_t)(s0 + s) * l_in, l_in, aug + (size_t)(s0 + s) * 6, noise_seed,
                         sample_base + s0 + s, w->act[0] + s * l_in);
        forward_block(spec, n_layers, params, w, ns, dropout, seed, sample_base + s0);
        for (int s = 0; s < ns; s++) {
            const float *z = w->act[n_layers] + s * n_out;
            float *dz = w->grad[n_layers] + s * n_out;
            int best = 0;
            float m = z[0];
            for (int o = 1; o < n_out; o++) if (z[o] > m) { m = z[o]; best = o; }
            double se = 0.0;
            for (int o = 0; o < n_out; o++) se += exp((double)(z[o] - m));
            const int y = labels[s0 + s];
            loss_sum += log(se) + (double)m - (double)z[y];
            correct += best == y;
            for (int o = 0; o < n_out; o++) {
                const double p = exp((double)(z[o] - m)) / se;
                dz[o] = (float)((p - (o == y ? 1.0 : 0.0)) * grad_scale);
            }
        }
        backward_block(spec, n_layers, wt, w, ns, dropout, grad);
    }
    stats[0] += loss_sum;
    stats[1] += correct;
    return 0;
}

/*
 * One SGD step with momentum, as torch.optim.SGD (dampening 0): the n_grads
 * gradient vectors in grads (n floats each, from the threads' slices of the
 * batch) are summed into g, then g += wd * p; v = mu * v + g;
 * p -= lr * (nesterov ? g + mu * v : v).
 */
void td_sgd(float *params, float *velocity, const float *grads, int n_grads, int n, float lr, float momentum,
            float weight_decay, int nesterov) {
    for (int i = 0; i < n; i++) {
        float g = 0.f;
        for (int k = 0; k < n_grads; k++) g += grads[(size_t)k * n + i];
        g += weight_decay * params[i];
        const float v = momentum * velocity[i] + g;
        velocity[i] = v;
        params[i] -= lr * (nesterov ? g + momentum * v : v);
    }
}

/* Inference (no dropout): logits for n samples. Returns 0 or -1. */
int td_forward(const int32_t *spec, int n_layers, const float *params, const float *x, int n,
               float *logits) {
    if (param_count(spec, n_layers) < 0) return -1;
    work_t *w = get_work(spec, n_layers, 0);
    if (!w) return -1;
    const int l_in = w->size[0], n_out = w->size[n_layers];
    for (int s0 = 0; s0 < n; s0 += w->sb) {
        const int ns = n - s0 < w->sb ? n - s0 : w->sb;
        memcpy(w->act[0], x + (size_t)s0 * l_in, sizeof(float) * ns * l_in);
        forward_block(spec, n_layers, params, w, ns, 0.f, 0, 0);
        memcpy(logits + (size_t)s0 * n_out, w->act[n_layers], sizeof(float) * ns * n_out);
    }
    return 0;
}
