/* td_cmsis.h: the cmsis-nn backend's glue, one macro per layer kind calling CMSIS-NN (tinydrive/targets/cmsis.py).
   Included first by every generated tinydrive_<model>_cmsis.c, after it defines TD_SCRATCH (scratch bytes for
   the convolutions) and TD_ACT_ELEMS (int8 elements of each of the two activation buffers). The layer macros run
   inside the entry point (td_cmsis_run.h: ctx is its CMSIS-NN context) and return -1 from it when CMSIS-NN
   refuses. CMSIS-NN's tensors are NHWC: a 1-D layer of length L and C channels is a 1 x L image of C channels. */
#include <stdint.h>
#include "arm_nnfunctions.h"

#ifndef TD_MARK
#define TD_MARK(name)
#endif

static int8_t td_a[TD_ACT_ELEMS], td_b[TD_ACT_ELEMS];
static int16_t td_scratch[TD_SCRATCH / 2];

/* a 1-D convolution as a 1 x K one on a 1 x L image; weights [out][k][in], per-channel requantization */
#define TD_CMSIS_CONV(SRC, DST, W, B, M, S, IN_OFFSET, OUT_OFFSET, STRIDE, ACT_MIN, ACT_MAX, IN_LEN, IN_CH, OUT_CH, \
                      K, OUT_LEN) \
    do { \
        const cmsis_nn_conv_params cp = {.input_offset = IN_OFFSET, .output_offset = OUT_OFFSET, \
            .stride = {.w = STRIDE, .h = 1}, .padding = {.w = 0, .h = 0}, .dilation = {.w = 1, .h = 1}, \
            .activation = {.min = ACT_MIN, .max = ACT_MAX}}; \
        const cmsis_nn_per_channel_quant_params qp = {(int32_t *)M, (int32_t *)S}; \
        const cmsis_nn_dims in = {1, 1, IN_LEN, IN_CH}, f = {OUT_CH, 1, K, IN_CH}; \
        const cmsis_nn_dims b = {1, 1, 1, OUT_CH}, o = {1, 1, OUT_LEN, OUT_CH}; \
        if (arm_convolve_wrapper_s8_get_buffer_size(&cp, &in, &f, &o) > TD_SCRATCH) return -1; \
        if (arm_convolve_wrapper_s8(&ctx, &cp, &qp, &in, SRC, &f, W, &b, B, &o, DST) != ARM_CMSIS_NN_SUCCESS) \
            return -1; \
    } while (0)

/* a 1-D max pool as a 1 x K one */
#define TD_CMSIS_POOL(SRC, DST, STRIDE, KERNEL, IN_LEN, CH, OUT_LEN) \
    do { \
        const cmsis_nn_pool_params pp = {.stride = {.w = STRIDE, .h = 1}, .padding = {.w = 0, .h = 0}, \
            .activation = {.min = -128, .max = 127}}; \
        const cmsis_nn_dims in = {1, 1, IN_LEN, CH}, f = {1, 1, KERNEL, 1}, o = {1, 1, OUT_LEN, CH}; \
        if (arm_max_pool_s8(&ctx, &pp, &in, SRC, &f, &o, DST) != ARM_CMSIS_NN_SUCCESS) return -1; \
    } while (0)

/* a dense layer with per-channel requantization (the tflite scheme's; arm_fully_connected_s8 is per-tensor) */
#define TD_CMSIS_DENSE(SRC, DST, W, B, M, S, IN_OFFSET, OUT_OFFSET, ACT_MIN, ACT_MAX, N_IN, N_OUT) \
    do { \
        const cmsis_nn_fc_params fp = {.input_offset = IN_OFFSET, .filter_offset = 0, \
            .output_offset = OUT_OFFSET, .activation = {.min = ACT_MIN, .max = ACT_MAX}}; \
        const cmsis_nn_per_channel_quant_params qp = {(int32_t *)M, (int32_t *)S}; \
        const cmsis_nn_dims in = {1, 1, 1, N_IN}, f = {N_IN, 1, 1, N_OUT}; \
        const cmsis_nn_dims b = {1, 1, 1, N_OUT}, o = {1, 1, 1, N_OUT}; \
        if (arm_fully_connected_per_channel_s8(&ctx, &fp, &qp, &in, SRC, &f, W, &b, B, &o, DST) \
            != ARM_CMSIS_NN_SUCCESS) return -1; \
    } while (0)
