"""The integer reference engine: what an int8 model computes, defined operator by operator.

Integer arithmetic only (numpy int64 holding int8 / int32 values), batched
over lines. Each operator is the plain definition with its quantization
algebra; the generated C and the .tflite model must agree with it bit for
bit. Notation: a real value r is represented by an integer q as
``r = s (q - Z)`` (scale s, zero point Z; Z = 0 in the pow2 scheme).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view

from tinydrive.errors import ModelError
from tinydrive.quant.arith import multiply_by_quantized_multiplier, rounding_shift
from tinydrive.states import LINE_WIDTH, NUM_STATES

if TYPE_CHECKING:  # for the annotations only: the model calls the engine (QuantModel.predict), never back
    from tinydrive.quant.model import QLayer, QuantModel


def quantize_input(lines: np.ndarray) -> np.ndarray:
    """uint8 lines (B, 143) -> int8 input (B, 1, 143): ``q = x - 128``.

    tflite: ``r = x / 255 = (1/255) (q - (-128))``, scale 1/255, zero point -128.
    pow2: ``q / 256`` is the Q0.8 value; the quantizer folded the exact
    ``x / 255 = (256/255) (q / 256) + 128/255`` into the first layer.
    """
    lines = np.asarray(lines)
    if lines.ndim != 2 or lines.shape[1] != LINE_WIDTH:
        raise ModelError(f"lines have shape {lines.shape}: expected (N, {LINE_WIDTH})")
    return (lines.astype(np.int64) - 128)[:, None, :]


def requantize(acc: np.ndarray, layer: QLayer, scheme: str, channel_axis: int) -> np.ndarray:
    """int32 accumulators -> int8 outputs of one layer, per output channel.

    tflite: ``q_out = Z_out + MultiplyByQuantizedMultiplier(acc, m_c, e_c)``
    where ``m_c 2^(e_c - 31) = s_in s_w,c / s_out`` (double rounding, TFLM).
    pow2: ``q_out = (acc + 2^(s-1)) >> s`` with ``s = n_in + n_w - n_out``.
    Then the clamp to ``[act_min, act_max]`` (the fused ReLU when act_min = Z_out).
    """
    shape = [1] * acc.ndim
    shape[channel_axis] = -1
    if scheme == "tflite":
        out = layer.out_zero + multiply_by_quantized_multiplier(
            acc, layer.multiplier.astype(np.int64).reshape(shape), layer.shift.astype(np.int64).reshape(shape))
    else:
        shifts = layer.shift.astype(np.int64)
        if np.all(shifts == shifts[0]):
            out = rounding_shift(acc, int(shifts[0]))
        else:
            out = np.concatenate([rounding_shift(np.take(acc, [c], axis=channel_axis), int(s))
                                  for c, s in enumerate(shifts)], axis=channel_axis)
    return np.clip(out, layer.act_min, layer.act_max)


def conv1d(q_in: np.ndarray, layer: QLayer, scheme: str) -> np.ndarray:
    """Convolution (no padding) + fused ReLU: (B, C_in, L) int8 -> (B, C_out, L_out) int8.

    ``acc[b, o, t] = bias[o] + sum_{i,k} (q_in[b, i, t*stride + k] - Z_in) * w[o, i, k]``
    is exactly ``s_in s_w,o`` times the real convolution (bias quantized at
    ``s_in s_w,o``), then :func:`requantize`. The sum is exact: |acc| < 2^31,
    computed in float64 (exact below 2^53) for speed.
    """
    w = layer.weight.astype(np.float64)
    out_ch, in_ch, k = w.shape
    x = (q_in - layer.in_zero).astype(np.float64)
    windows = sliding_window_view(x, k, axis=2)[:, :, ::layer.stride, :]  # (B, C_in, L_out, K)
    b, _, l_out, _ = windows.shape
    cols = windows.transpose(0, 2, 1, 3).reshape(b * l_out, in_ch * k)
    acc = cols @ w.reshape(out_ch, in_ch * k).T + layer.bias.astype(np.float64)
    acc = np.rint(acc).astype(np.int64).reshape(b, l_out, out_ch).transpose(0, 2, 1)
    return requantize(acc, layer, scheme, channel_axis=1)


def max_pool1d(q_in: np.ndarray, layer: QLayer) -> np.ndarray:
    """Max pooling (no padding, floor mode) on int8: scale and zero point unchanged."""
    windows = sliding_window_view(q_in, layer.kernel, axis=2)[:, :, ::layer.stride, :]
    return windows.max(axis=3)


def fully_connected(q_in: np.ndarray, layer: QLayer, scheme: str) -> np.ndarray:
    """Dense layer (+ optional fused ReLU): (B, N_in) int8 -> (B, N_out) int8.

    ``acc[b, o] = bias[o] + sum_i (q_in[b, i] - Z_in) * w[o, i]``, then :func:`requantize`.
    The input is the previous activation flattened channel-major (PyTorch's order).
    """
    x = (q_in.reshape(q_in.shape[0], -1) - layer.in_zero).astype(np.float64)
    acc = x @ layer.weight.astype(np.float64).T + layer.bias.astype(np.float64)
    return requantize(np.rint(acc).astype(np.int64), layer, scheme, channel_axis=1)


def run(model: QuantModel, lines: np.ndarray, batch_size: int = 8192) -> np.ndarray:
    """The int8 logits (B, 7) of uint8 lines (B, 143); the state is their argmax."""
    lines = np.asarray(lines)
    out = []
    for start in range(0, max(1, len(lines)), batch_size):
        q = quantize_input(lines[start:start + batch_size])
        for layer in model.layers:
            if layer.kind == "conv":
                q = conv1d(q, layer, model.scheme)
            elif layer.kind == "pool":
                q = max_pool1d(q, layer)
            elif layer.kind == "dense":
                q = fully_connected(q, layer, model.scheme)
            else:
                raise ModelError(f"{model.model}: layer kind {layer.kind!r} is not supported by the int8 engine")
        out.append(q.reshape(q.shape[0], -1))
    return np.concatenate(out).astype(np.int8) if out else np.zeros((0, NUM_STATES), np.int8)


def predict(model: QuantModel, lines: np.ndarray) -> np.ndarray:
    """The state index of each line: argmax of the int8 logits (first maximum on ties, as C does)."""
    return run(model, lines).argmax(axis=1)
