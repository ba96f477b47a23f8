"""Post-training quantization of a trained network to int8 (paper Section IV-A).

Weights are quantized directly; activation ranges are calibrated by running
the float network on calibration lines (a training split, never a test
split). Two schemes (reference/ecosystem.md):

* ``tflite``: the TFLite int8 specification. Weights symmetric int8 in
  [-127, 127] per output channel, activations asymmetric int8 per tensor,
  int32 biases at ``s_in * s_w``, a Q31 multiplier and shift per channel.
* ``pow2``: per-tensor power-of-two fixed point (Qm.n): every scale is
  ``2^-n``, requantization a rounding shift (what the paper's own code did
  for the legacy CMSIS-NN q7 kernels).

Conv + ReLU are fused, max-pooling works on int8 with unchanged parameters,
the last layer gives int8 logits.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch
from torch import nn

from tinydrive.errors import ModelError
from tinydrive.nets.models import LineNet, lines_to_input
from tinydrive.quant.arith import INT32_MAX, INT32_MIN, quantize_multiplier
from tinydrive.quant.model import SCHEMES, QLayer, QuantModel, check_model
from tinydrive.states import LINE_WIDTH

#: The int8 input: q = x - 128 for uint8 pixels x.
INPUT_ZERO_TFLITE = -128


#: How activation ranges are taken from the calibration lines.
CALIBRATIONS = ("minmax", "percentile")


@dataclass(frozen=True)
class QuantConfig:
    """How to quantize.

    Attributes:
        scheme: ``tflite`` or ``pow2``.
        calibration: ``minmax`` (the observed range) or ``percentile``
            (the range clipped to the ``percentile`` of the values, both ends).
        percentile: used with ``calibration="percentile"``.
    """

    scheme: str = "tflite"
    calibration: str = "minmax"
    percentile: float = 99.99

    def __post_init__(self) -> None:
        if self.scheme not in SCHEMES:
            raise ModelError(f"scheme {self.scheme!r}: expected one of {', '.join(SCHEMES)}")
        if self.calibration not in CALIBRATIONS:
            raise ModelError(f"calibration {self.calibration!r}: expected minmax or percentile")
        if not 50.0 < self.percentile <= 100.0:
            raise ModelError(f"percentile {self.percentile!r}: expected 50 < percentile <= 100")


def _float_layers(net: LineNet) -> list[tuple[str, nn.Module, bool, str]]:
    """The network as (kind, module, relu-after, module path) in order; raises on anything else."""
    out: list[tuple[str, nn.Module, bool, str]] = []
    mods = [(f"features.{i}", m) for i, m in enumerate(net.features)]
    mods += [(f"classifier.{i}", m) for i, m in enumerate(net.classifier)]
    for i, (path, m) in enumerate(mods):
        where = f"{net.name}: layer {path} ({type(m).__name__})"
        follow_relu = i + 1 < len(mods) and isinstance(mods[i + 1][1], nn.ReLU)
        if isinstance(m, nn.Conv1d):
            if m.padding not in ((0,), 0) or m.dilation != (1,) or m.groups != 1:
                raise ModelError(f"{where}: only unpadded, undilated, ungrouped conv1d is supported")
            out.append(("conv", m, follow_relu, path))
        elif isinstance(m, nn.MaxPool1d):
            if m.padding not in (0, (0,)) or m.dilation not in (1, (1,)) or m.ceil_mode:
                raise ModelError(f"{where}: only unpadded floor-mode max-pooling is supported")
            out.append(("pool", m, False, path))
        elif isinstance(m, nn.Linear):
            out.append(("dense", m, follow_relu, path))
        elif isinstance(m, (nn.ReLU, nn.Dropout, nn.Flatten)):
            continue  # fused (ReLU), identity at inference (dropout), a view (flatten)
        else:
            raise ModelError(f"{where} is not supported by the int8 quantizer; supported: Conv1d+ReLU, "
                             f"MaxPool1d, Linear(+ReLU)")
    return out


def _check_finite(name: str, path: str, module: nn.Module) -> None:
    for pname, p in module.named_parameters():
        if not torch.isfinite(p).all():
            bad = int((~torch.isfinite(p)).sum())
            raise ModelError(f"{name}: layer {path} ({type(module).__name__}) {pname} has {bad} NaN or Inf "
                             f"value(s): cannot quantize")


@torch.no_grad()
def activation_ranges(net: LineNet, lines: np.ndarray, config: QuantConfig) -> list[tuple[float, float]]:
    """(low, high) of each layer's output (after its fused ReLU) on calibration lines."""
    layers = _float_layers(net)
    net.eval()
    ranges: list[list[float]] = [[math.inf, -math.inf] for _ in layers]
    samples: list[list[np.ndarray]] = [[] for _ in layers]
    for start in range(0, len(lines), 4096):
        x = lines_to_input(torch.from_numpy(np.ascontiguousarray(lines[start:start + 4096])))
        for j, (kind, m, relu, _) in enumerate(layers):
            if kind == "dense":
                x = x.reshape(x.shape[0], -1)
            x = m(x)
            if relu:
                x = torch.relu(x)
            values = x.numpy()
            ranges[j][0] = min(ranges[j][0], float(values.min()))
            ranges[j][1] = max(ranges[j][1], float(values.max()))
            if config.calibration == "percentile":
                flat = values.ravel()
                samples[j].append(flat[:: max(1, flat.size // 200_000)])
    if config.calibration == "percentile":
        out = []
        for j in range(len(layers)):
            v = np.concatenate(samples[j])
            out.append((float(np.percentile(v, 100 - config.percentile)), float(np.percentile(v, config.percentile))))
        return out
    return [(lo, hi) for lo, hi in ranges]


def _f32(value: float) -> float:
    """``value`` rounded to float32 (how a .tflite file stores a scale)."""
    return float(np.float32(value))


def _pow2_exponent(amax: float) -> int:
    """Largest n with amax * 2^n <= 127 (the Qm.n fraction bits); 7 for an all-zero tensor."""
    if amax <= 0 or not math.isfinite(amax):
        return 7
    return int(math.floor(math.log2(127.0 / amax)))


def _affine(lo: float, hi: float) -> tuple[float, int]:
    """TFLite asymmetric int8 (scale, zero point) covering [lo, hi] and 0."""
    lo, hi = min(lo, 0.0), max(hi, 0.0)
    if hi - lo <= 0:
        return 1.0, -128
    scale = (hi - lo) / 255.0
    zero = int(round(-128 - lo / scale))
    return scale, int(np.clip(zero, -128, 127))


def quantize(net: LineNet, calibration_lines: np.ndarray, config: QuantConfig | None = None,
             calibration_info: dict | None = None) -> QuantModel:
    """Quantize ``net`` with activation ranges from ``calibration_lines`` (uint8, (N, 143)).

    Raises:
        ModelError: an unsupported layer, NaN/Inf weights, calibration
            lines that are empty or not (N, 143) uint8-valued, or a result
            :func:`tinydrive.quant.model.check_model` refuses (an int32
            accumulator or requantization out of range).
    """
    config = config or QuantConfig()
    lines = np.asarray(calibration_lines)
    if lines.ndim != 2 or lines.shape[1] != LINE_WIDTH:
        raise ModelError(f"calibration lines have shape {lines.shape}: expected (N, {LINE_WIDTH})")
    if len(lines) == 0:
        raise ModelError("the calibration set is empty: give a dataset with a training split")
    if lines.dtype != np.uint8:
        if np.any(lines < 0) or np.any(lines > 255):
            raise ModelError("calibration lines must hold pixel values 0..255")
        lines = lines.astype(np.uint8)
    float_layers = _float_layers(net)
    for _, m, _, path in float_layers:
        _check_finite(net.name, path, m)
    ranges = activation_ranges(net, lines, config)
    tflite = config.scheme == "tflite"

    if tflite:
        # scales are stored as float32 in a .tflite file and TFLite derives the
        # multipliers from those float32 values (in double): so do we
        in_scale, in_zero = _f32(1.0 / 255.0), INPUT_ZERO_TFLITE
    else:
        in_scale, in_zero = 2.0 ** -8, 0
    input_scale, input_zero = in_scale, in_zero
    n_in = 8  # pow2 fraction bits of the current activation
    shape: tuple[int, ...] = (1, LINE_WIDTH)
    layers: list[QLayer] = []
    for j, (kind, m, relu, path) in enumerate(float_layers):
        lo, hi = ranges[j]
        if kind == "pool":
            k, s = int(np.ravel(m.kernel_size)[0]), int(np.ravel(m.stride)[0])
            out_shape = (shape[0], (shape[1] - k) // s + 1)
            layers.append(QLayer("pool", shape, out_shape, kernel=k, stride=s, in_zero=in_zero, out_zero=in_zero,
                                 in_scale=in_scale, out_scale=in_scale))
            shape = out_shape
            continue
        w = m.weight.detach().double().numpy().copy()
        b = m.bias.detach().double().numpy().copy()
        if j == 0 and not tflite:
            # pow2 has no zero point: x/255 = (256/255) (q/256) + 128/255 with q = x - 128
            b = b + (128.0 / 255.0) * w.reshape(w.shape[0], -1).sum(axis=1)
            w = w * (256.0 / 255.0)
        if kind == "conv":
            k, s = m.kernel_size[0], m.stride[0]
            out_shape = (w.shape[0], (shape[1] - k) // s + 1)
        else:
            k, s = 0, 1
            out_shape = (w.shape[0],)
        if tflite:
            w_max = np.abs(w.reshape(w.shape[0], -1)).max(axis=1)
            w_scale = np.where(w_max > 0, w_max / 127.0, 1.0).astype(np.float32).astype(np.float64)
            qw = np.clip(np.rint(w / w_scale.reshape((-1,) + (1,) * (w.ndim - 1))), -127, 127).astype(np.int8)
            out_scale, out_zero = _affine(lo, hi)
            out_scale = _f32(out_scale)
            bias_scale = in_scale * w_scale
            multipliers, shifts = zip(*(quantize_multiplier(float(bs / out_scale)) for bs in bias_scale))
            multiplier = np.array(multipliers, dtype=np.int32)
            shift = np.array(shifts, dtype=np.int32)
            weight_scale = [float(v) for v in w_scale]
        else:
            n_w = _pow2_exponent(float(np.abs(w).max()))
            qw = np.clip(np.rint(w * 2.0 ** n_w), -127, 127).astype(np.int8)
            n_out = _pow2_exponent(max(abs(lo), abs(hi)))
            out_scale, out_zero = 2.0 ** -n_out, 0
            bias_scale = np.full(w.shape[0], 2.0 ** -(n_in + n_w))
            multiplier = np.zeros(w.shape[0], dtype=np.int32)
            shift = np.full(w.shape[0], n_in + n_w - n_out, dtype=np.int32)
            weight_scale = [2.0 ** -n_w]
            n_in = n_out
        qb = np.rint(b / bias_scale)
        if np.any(qb > INT32_MAX) or np.any(qb < INT32_MIN):
            raise ModelError(f"{net.name}: layer {path} ({kind}) bias does not fit int32 at its scale")
        layers.append(QLayer(kind, shape, out_shape, kernel=k, stride=s, relu=relu, weight=qw,
                             bias=qb.astype(np.int32), multiplier=multiplier, shift=shift, in_zero=in_zero,
                             out_zero=out_zero, act_min=max(-128, out_zero) if relu else -128, act_max=127,
                             in_scale=in_scale, out_scale=out_scale, weight_scale=weight_scale))
        in_scale, in_zero = out_scale, out_zero
        shape = out_shape
    model = QuantModel(model=net.name, scheme=config.scheme, layers=layers, input_scale=input_scale,
                       input_zero=input_zero, calibration={"method": config.calibration,
                                                           "percentile": config.percentile,
                                                           "rows": int(len(lines)), **(calibration_info or {})})
    check_model(model, net.name)  # what the loader would refuse is refused here, before it is saved or run
    return model
