"""Fixed-point arithmetic of the two requantization schemes, exactly as the C code does it.

Every function works on numpy int64 arrays holding int32 values and
reproduces C semantics bit for bit (arithmetic right shifts, division
truncating toward zero, int32 saturation).

**tflite** (TFLite int8 specification, TFLM reference kernels and CMSIS-NN's
default ``arm_nn_requantize``; reference/ecosystem.md): a real multiplier
``M = s_in * s_w / s_out`` in (0, 1) becomes a Q31 integer ``m`` and a shift
``e`` with ``M ~= m * 2^(e - 31)``; the accumulator is rescaled with the
gemmlowp double rounding::

    MultiplyByQuantizedMultiplier(x, m, e) =
        RoundingDivideByPOT(SaturatingRoundingDoublingHighMul(x << max(e, 0), m), max(-e, 0))

**pow2** (power-of-two Qm.n, the legacy CMSIS-NN q7 kernels, NNoM, PULP-NN):
scales are ``2^-n``; the accumulator at ``2^-(n_in + n_w)`` goes to the output's
``2^-n_out`` by a rounding right shift ``(x + 2^(s-1)) >> s`` with
``s = n_in + n_w - n_out`` (a left shift when s < 0, saturated).
"""

from __future__ import annotations

import math

import numpy as np

from tinydrive.errors import ModelError

INT32_MIN, INT32_MAX = -(2 ** 31), 2 ** 31 - 1
#: The shifts each scheme's requantization is exact for, both ends included (what a loaded model must hold).
#: tflite: the exponent e of ``M = m 2^(e-31)``, TFLite's ``QuantizeMultiplier`` range (RoundingDivideByPOT
#: divides by at most 2^31; a left shift e > 0 must also keep the accumulator in int32, checked per model).
#: pow2: the shift s; a right shift of at most 31 keeps ``2^(s-1)`` an int32, a left shift of at most 31
#: keeps an int32 accumulator times ``2^-s`` inside int64 before the saturation.
SHIFT_RANGE = {"tflite": (-31, 30), "pow2": (-31, 31)}
#: Smallest nonzero Q31 multiplier :func:`quantize_multiplier` makes: ``m 2^-31`` lies in [0.5, 1).
Q31_MIN = 1 << 30


def quantize_multiplier(real: float) -> tuple[int, int]:
    """TFLite's ``QuantizeMultiplier``: ``real ~= m * 2^(shift - 31)`` with m a Q31 in [2^30, 2^31).

    Returns ``(m, shift)``; ``(0, 0)`` for 0. (tensorflow/lite/kernels/internal/quantization_util.cc)

    Raises:
        ModelError: for a negative or non-finite multiplier.
    """
    if not math.isfinite(real) or real < 0:
        raise ModelError(f"requantization multiplier {real!r}: expected a finite number >= 0")
    if real == 0.0:
        return 0, 0
    q, shift = math.frexp(real)  # real = q * 2^shift, q in [0.5, 1)
    q_fixed = int(round(q * (1 << 31)))
    if q_fixed == 1 << 31:
        q_fixed //= 2
        shift += 1
    if shift < -31:
        return 0, 0
    if shift > 30:
        raise ModelError(f"requantization multiplier {real!r} is too large for int32 fixed point")
    return q_fixed, shift


def saturating_rounding_doubling_high_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """gemmlowp ``SaturatingRoundingDoublingHighMul``: ``round(a * b / 2^31)``, saturated (int32 values)."""
    a = np.asarray(a, dtype=np.int64)
    b = np.asarray(b, dtype=np.int64)
    overflow = (a == INT32_MIN) & (b == INT32_MIN)
    ab = a * b  # |a*b| < 2^62: exact in int64
    nudge = np.where(ab >= 0, 1 << 30, 1 - (1 << 30))
    s = ab + nudge
    # C integer division truncates toward zero
    high = np.where(s >= 0, s >> 31, -((-s) >> 31))
    return np.where(overflow, INT32_MAX, high)


def rounding_divide_by_pot(x: np.ndarray, exponent: np.ndarray | int) -> np.ndarray:
    """gemmlowp ``RoundingDivideByPOT``: ``x / 2^exponent`` rounded half away from zero."""
    x = np.asarray(x, dtype=np.int64)
    exponent = np.asarray(exponent, dtype=np.int64)
    mask = (np.int64(1) << exponent) - 1
    remainder = x & mask
    threshold = (mask >> 1) + (x < 0)
    return (x >> exponent) + (remainder > threshold)


def multiply_by_quantized_multiplier(x: np.ndarray, multiplier: np.ndarray, shift: np.ndarray) -> np.ndarray:
    """TFLM's ``MultiplyByQuantizedMultiplier`` (double rounding) on int32 accumulators."""
    x = np.asarray(x, dtype=np.int64)
    shift = np.asarray(shift, dtype=np.int64)
    left = np.maximum(shift, 0)
    right = np.maximum(-shift, 0)
    # x * (1 << left) wraps in int32 in C only if it overflows, which the
    # quantizer prevents (left > 0 only for multipliers >= 1, never used here)
    shifted = x << left
    return rounding_divide_by_pot(saturating_rounding_doubling_high_mul(shifted, multiplier), right)


def rounding_shift(x: np.ndarray, shift: int) -> np.ndarray:
    """pow2 requantization: ``(x + 2^(s-1)) >> s`` for s > 0 (round half up), ``x << -s`` otherwise, int32-saturated."""
    x = np.asarray(x, dtype=np.int64)
    if shift > 0:
        out = (x + (np.int64(1) << (shift - 1))) >> shift
    else:
        out = x << (-shift)
    return np.clip(out, INT32_MIN, INT32_MAX)
