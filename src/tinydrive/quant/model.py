"""An int8 network: integer weights, biases and requantization parameters, layer by layer.

A :class:`QuantModel` is what the quantizer makes and what every deployment
(the numpy reference engine, the generated C, the .tflite file) computes. On
disk it is a safetensors file (the integer tensors) whose metadata holds the
structure as JSON (``format`` = ``tinydrive-int8/1``); no pickle.

Tensor layout is PyTorch's: activations ``(channels, length)``, conv weights
``(out, in, kernel)``, dense weights ``(out, in)`` with the input flattened
channel-major.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from tinydrive.errors import ModelError, printable
from tinydrive.nets.models import MODEL_NAMES, Conv, Dense, LayerShape, Pool, layer_shapes
from tinydrive.quant import engine
from tinydrive.quant.arith import INT32_MAX, Q31_MIN, SHIFT_RANGE
from tinydrive.states import LINE_WIDTH, STATES
from tinydrive.storage import read_safetensors, save_safetensors
from tinydrive.validate import MAX_SEED, Fields, finite_number, parse_json

QUANT_FORMAT = "tinydrive-int8/1"
SCHEMES = ("pow2", "tflite")
LAYER_KINDS = ("conv", "pool", "dense")
#: dtype of each integer array of a conv or dense layer.
ARRAY_DTYPES = {"weight": np.int8, "bias": np.int32, "multiplier": np.int32, "shift": np.int32}
#: What the first layer of every network reads: one channel of one line.
INPUT_SHAPE = (1, LINE_WIDTH)


@dataclass
class QLayer:
    """One integer layer.

    ``kind`` is ``conv``, ``pool`` or ``dense``. For conv and dense: int8
    ``weight``, int32 ``bias``, and per output channel the requantization:
    ``multiplier`` (Q31, tflite; 0 for pow2) and ``shift`` (tflite: the
    exponent e of ``M = m 2^(e-31)``; pow2: the right shift). ``in_zero`` /
    ``out_zero`` are the zero points (0 for pow2); ``act_min`` / ``act_max``
    clamp the output (a fused ReLU raises ``act_min`` to the zero point).
    ``out_scale`` is the real value of one output step.
    """

    kind: str
    in_shape: tuple[int, ...]
    out_shape: tuple[int, ...]
    kernel: int = 0
    stride: int = 1
    relu: bool = False
    weight: np.ndarray | None = None
    bias: np.ndarray | None = None
    multiplier: np.ndarray | None = None
    shift: np.ndarray | None = None
    in_zero: int = 0
    out_zero: int = 0
    act_min: int = -128
    act_max: int = 127
    in_scale: float = 1.0
    out_scale: float = 1.0
    weight_scale: list[float] = field(default_factory=list)

    _ARRAYS = ("weight", "bias", "multiplier", "shift")

    def header(self) -> dict[str, Any]:
        """The non-array fields, JSON-ready."""
        return {k: v for k, v in asdict(self).items() if k not in self._ARRAYS}


@dataclass
class QuantModel:
    """A quantized network (see the module docstring).

    ``input_scale`` / ``input_zero`` describe the int8 input ``q = x - 128``
    made from the uint8 line ``x``; ``calibration`` records how the
    activation ranges were measured (data, split, rows, method).
    """

    model: str
    scheme: str
    layers: list[QLayer]
    input_scale: float
    input_zero: int
    seed: int | None = None
    calibration: dict[str, Any] = field(default_factory=dict)
    source: dict[str, Any] = field(default_factory=dict)

    @property
    def output_scale(self) -> float:
        """Real value of one step of the int8 logits."""
        return self.layers[-1].out_scale

    @property
    def output_zero(self) -> int:
        """Zero point of the int8 logits."""
        return self.layers[-1].out_zero

    def predict(self, lines) -> "np.ndarray":
        """State index per uint8 line, by the integer reference engine."""
        return engine.predict(self, lines)

    def weight_bytes(self) -> int:
        """Bytes of int8 weights, int32 biases and int32 requantization tables."""
        total = 0
        for layer in self.layers:
            if layer.kind in ("conv", "dense"):
                total += layer.weight.size + 4 * layer.bias.size
                total += 4 * layer.shift.size + (4 * layer.multiplier.size if self.scheme == "tflite" else 0)
        return total

    def save(self, path: str | Path) -> Path:
        """Write the model to ``path`` (safetensors + JSON metadata) atomically."""
        path = Path(path)
        tensors = {}
        for i, layer in enumerate(self.layers):
            for name in QLayer._ARRAYS:
                value = getattr(layer, name)
                if value is not None:
                    tensors[f"layers.{i}.{name}"] = np.ascontiguousarray(value)
        meta = {"format": QUANT_FORMAT, "model": self.model, "scheme": self.scheme,
                "classes": json.dumps(list(STATES)),
                "structure": json.dumps({"layers": [l.header() for l in self.layers],
                                         "input_scale": self.input_scale, "input_zero": self.input_zero,
                                         "seed": self.seed, "calibration": self.calibration,
                                         "source": self.source})}
        return save_safetensors(path, tensors, meta)

    @classmethod
    def load(cls, path: str | Path) -> "QuantModel":
        """Read a model written by :meth:`save`.

        Every layer, tensor and value is checked by :func:`check_model` before the model is returned.

        Raises:
            ModelError: missing file, not safetensors, not a tinydrive int8 model, or a layer, tensor
                or value that does not fit the network the file names (see :func:`check_model`).
        """
        path = Path(path)
        where = printable(str(path))
        if not path.is_file():
            raise ModelError(f"{where}: no such quantized model file")
        tensors, meta = read_safetensors(path, ModelError)
        fields = Fields(meta, where, ModelError, "metadata")
        if meta.get("format") != QUANT_FORMAT:
            raise ModelError(f"{where}: format {meta.get('format')!r}, expected {QUANT_FORMAT!r} (a file written "
                             f"by `tinydrive quantize`)")
        model = fields.text("model", MODEL_NAMES)
        scheme = fields.text("scheme", SCHEMES)
        if "classes" in meta:
            classes = parse_json(meta["classes"], f"{where}: metadata field 'classes'", ModelError)
            Fields({"classes": classes}, where, ModelError, "metadata").classes("classes")
        structure = Fields(parse_json(fields.text("structure"), f"{where}: metadata field 'structure'", ModelError),
                           where, ModelError, "structure")
        layers = [_layer(Fields(header, where, ModelError, f"structure.layers[{i}]"), i, tensors, scheme)
                  for i, header in enumerate(structure.items("layers"))]
        if not layers:
            raise structure.fail("layers", [], "at least one layer")
        known = {f"layers.{i}.{name}" for i in range(len(layers)) for name in QLayer._ARRAYS}
        stray = sorted(set(tensors) - known)
        if stray:
            raise ModelError(f"{where}: tensor {printable(stray[0])!r} belongs to no layer (expected "
                             f"layers.<0..{len(layers) - 1}>.<{'|'.join(QLayer._ARRAYS)}>)")
        seed = structure.get("seed", None)
        if seed is not None:
            seed = structure.integer("seed", low=0, high=MAX_SEED)
        source = structure.mapping("source", {})
        if "run" in source.data:
            source.text("run")
        if "seed" in source.data:
            source.integer("seed", low=0, high=MAX_SEED)
        loaded = cls(model=model, scheme=scheme, layers=layers,
                     input_scale=structure.number("input_scale", low=0.0),
                     input_zero=structure.integer("input_zero", low=-128, high=127),
                     seed=seed, calibration=structure.mapping("calibration", {}).data, source=source.data)
        check_model(loaded, where)
        return loaded


def _layer(header: Fields, index: int, tensors: dict[str, np.ndarray], scheme: str) -> QLayer:
    """Build layer ``index`` from its stored header and arrays, checking each field."""
    kind = header.text("kind", LAYER_KINDS)
    known = set(QLayer.__dataclass_fields__) - set(QLayer._ARRAYS)
    unknown = set(header.data) - known
    if unknown:
        raise header.fail(sorted(unknown)[0], header.data[sorted(unknown)[0]], f"no such field (known: "
                          f"{', '.join(sorted(known))})")
    values: dict[str, Any] = {"kind": kind}
    for key in ("in_shape", "out_shape"):
        shape = header.items(key)
        if not shape or any(isinstance(d, bool) or not isinstance(d, int) or d < 1 for d in shape):
            raise header.fail(key, shape, "a list of positive integers")
        values[key] = tuple(shape)
    for key in ("kernel", "stride"):
        if key in header.data:
            values[key] = header.integer(key, low=0 if key == "kernel" else 1)
    for key in ("in_zero", "out_zero", "act_min", "act_max"):  # int8 values
        if key in header.data:
            values[key] = header.integer(key, low=-128, high=127)
    for key in ("in_scale", "out_scale"):
        if key in header.data:
            values[key] = header.number(key, low=0.0)
    if "relu" in header.data:
        if not isinstance(header.get("relu"), bool):
            raise header.fail("relu", header.get("relu"), "true or false")
        values["relu"] = header.get("relu")
    if "weight_scale" in header.data:
        values["weight_scale"] = header.items("weight_scale")
    needed = () if kind == "pool" else ("weight", "bias", "shift") + (("multiplier",) if scheme == "tflite" else ())
    for name in QLayer._ARRAYS:
        array = tensors.get(f"layers.{index}.{name}")
        if array is None:
            if name in needed:
                raise ModelError(f"{header.where}: layer {index} ({kind}): tensor layers.{index}.{name} is missing")
            continue
        if array.dtype != ARRAY_DTYPES[name]:
            raise ModelError(f"{header.where}: layer {index} ({kind}): tensor layers.{index}.{name} has dtype "
                             f"{array.dtype}, expected {np.dtype(ARRAY_DTYPES[name])}")
        values[name] = array
    return QLayer(**values)


def check_model(model: QuantModel, where: str) -> None:
    """Check an int8 model against the network it names and against its own layer table.

    The one place where the shapes and ranges of an int8 model are checked: :meth:`QuantModel.load`
    calls it on every file and :func:`tinydrive.quant.quantize.quantize` on every model it makes, so
    the engine, the generated C, the exporters and the firmware builder only ever see checked models.
    Layer by layer:

    * kind, kernel, stride, relu, ``in_shape`` and ``out_shape`` are those of
      :func:`tinydrive.nets.models.layer_shapes` of ``model.model`` (the first layer reads ``(1, 143)``);
    * ``weight`` is ``(out, in, kernel)`` (conv) or ``(out, in_size)`` (dense), ``bias``, ``shift``
      and ``multiplier`` one per output channel; a pool layer has no tensors;
    * each layer's input zero point and scale are the previous output's (the input's for layer 0), a
      pool keeps them, pow2 zero points are 0; every scale is finite and > 0, ``weight_scale`` has one
      value per output channel (tflite) or one (pow2); ``act_min`` the fused ReLU's
      clamp (the zero point) or -128, ``act_max`` 127;
    * the requantization stays exact: ``shift`` within :data:`tinydrive.quant.arith.SHIFT_RANGE`, a
      tflite multiplier 0 or a Q31 in [2^30, 2^31) (pow2: 0), and the largest accumulator the bias and
      weights allow (times ``2^shift`` for a tflite left shift) fits int32.

    Raises:
        ModelError: one line naming ``where``, the layer (index and kind), the field, its value and
            what was expected.
    """
    shapes = layer_shapes(model.model)
    if len(model.layers) != len(shapes):
        raise ModelError(f"{where}: {len(model.layers)} layers, expected the {len(shapes)} of {model.model} "
                         f"({'; '.join(_describe(s) for s in shapes)})")
    tflite = model.scheme == "tflite"
    if not _positive(model.input_scale):
        raise ModelError(f"{where}: input_scale {model.input_scale!r}, expected a finite number > 0")
    if not tflite and model.input_zero != 0:
        raise ModelError(f"{where}: input_zero {model.input_zero}, expected 0 (the pow2 scheme has no zero points)")
    in_shape: tuple[int, ...] = INPUT_SHAPE
    zero, scale, source = model.input_zero, model.input_scale, "the input's"
    for index, (layer, arch) in enumerate(zip(model.layers, shapes)):
        def fail(name: str, value: Any, expected: str) -> ModelError:
            return ModelError(f"{where}: layer {index} ({layer.kind}): {name} {value}, expected {expected}")

        expected = _expected_header(arch, in_shape)
        for key, want in expected.items():
            if getattr(layer, key) != want:
                raise fail(key, getattr(layer, key), f"{want} ({model.model} layer {index}: {_describe(arch)})")
        if layer.in_zero != zero:
            raise fail("in_zero", layer.in_zero, f"{zero} ({source} zero point)")
        if layer.in_scale != scale:
            raise fail("in_scale", layer.in_scale, f"{scale!r} ({source} scale)")
        if not _positive(layer.out_scale):
            raise fail("out_scale", layer.out_scale, "a finite number > 0")
        if not tflite and layer.out_zero != 0:
            raise fail("out_zero", layer.out_zero, "0 (the pow2 scheme has no zero points)")
        # The clamp is the fused ReLU or none: the .tflite and ONNX exporters write it from ``relu``, the
        # engine, the C and the firmware from act_min / act_max, so the two must say the same.
        act_min = max(-128, layer.out_zero) if layer.relu else -128
        if layer.act_min != act_min:
            raise fail("act_min", layer.act_min, f"{act_min} (relu {str(layer.relu).lower()}, out_zero "
                                                 f"{layer.out_zero})")
        if layer.act_max != 127:
            raise fail("act_max", layer.act_max, "127 (int8; a fused ReLU clamps only below)")
        if layer.kind == "pool":
            _check_pool(layer, fail)
        else:
            _check_tensors(layer, tflite, fail)
        in_shape, zero, scale, source = layer.out_shape, layer.out_zero, layer.out_scale, f"layer {index}'s output"


def _positive(value: Any) -> bool:
    """Whether ``value`` is a finite number > 0 (a scale)."""
    return finite_number(value) and value > 0


def _describe(arch: LayerShape) -> str:
    """One layer of an architecture in words (for the messages)."""
    layer = arch.layer
    if isinstance(layer, Conv):
        return f"conv {arch.in_channels}->{arch.out_channels}, kernel {layer.kernel}, stride {layer.stride}"
    if isinstance(layer, Pool):
        return f"pool, kernel {layer.kernel}, stride {layer.stride}"
    return f"dense {arch.in_size}->{arch.out_channels}{' + relu' if layer.relu else ''}"


def _expected_header(arch: LayerShape, in_shape: tuple[int, ...]) -> dict[str, Any]:
    """The header fields a layer of architecture ``arch`` reading ``in_shape`` has (as the quantizer writes them)."""
    layer = arch.layer
    if isinstance(layer, Conv):
        return {"kind": "conv", "kernel": layer.kernel, "stride": layer.stride, "in_shape": in_shape,
                "out_shape": (arch.out_channels, arch.out_length), "relu": True}
    if isinstance(layer, Pool):
        return {"kind": "pool", "kernel": layer.kernel, "stride": layer.stride, "in_shape": in_shape,
                "out_shape": (arch.out_channels, arch.out_length), "relu": False}
    assert isinstance(layer, Dense)
    return {"kind": "dense", "kernel": 0, "stride": 1, "in_shape": in_shape, "out_shape": (arch.out_channels,),
            "relu": layer.relu}


def _check_pool(layer: QLayer, fail) -> None:
    """A max pool has no tensors and keeps its input's zero point and scale."""
    for name in QLayer._ARRAYS:
        if getattr(layer, name) is not None:
            raise fail(f"tensor {name}", f"of shape {getattr(layer, name).shape}", "none (a pool layer has no weights)")
    if layer.out_zero != layer.in_zero:
        raise fail("out_zero", layer.out_zero, f"in_zero ({layer.in_zero}): max pooling keeps the zero point")
    if layer.out_scale != layer.in_scale:
        raise fail("out_scale", layer.out_scale, f"in_scale ({layer.in_scale!r}): max pooling keeps the scale")
    if layer.weight_scale:
        raise fail("weight_scale", layer.weight_scale, "[] (a pool layer has no weights)")


def _check_tensors(layer: QLayer, tflite: bool, fail) -> None:
    """Shapes of a conv or dense layer's tensors, its weight scales and its requantization ranges."""
    out_ch = layer.out_shape[0]
    if layer.kind == "conv":
        want = (out_ch, layer.in_shape[0], layer.kernel)
        why = f"from kernel {layer.kernel} and {layer.in_shape[0]} -> {out_ch} channels"
    else:
        want = (out_ch, int(np.prod(layer.in_shape)))
        why = f"from in_shape {layer.in_shape} and out_shape {layer.out_shape}"
    if layer.weight.shape != want:
        raise fail("weight shape", layer.weight.shape, f"{want} {why}")
    for name in ("bias", "shift", "multiplier"):
        array = getattr(layer, name)
        if array is not None and array.shape != (out_ch,):
            raise fail(f"{name} shape", array.shape, f"{(out_ch,)}: one per output channel")
    scales = layer.weight_scale
    count = out_ch if tflite else 1
    if not isinstance(scales, list) or len(scales) != count or not all(_positive(v) for v in scales):
        raise fail("weight_scale", printable(repr(scales))[:80], f"{count} finite number(s) > 0 "
                   f"({'one per output channel' if tflite else 'one per tensor'})")
    low, high = SHIFT_RANGE["tflite" if tflite else "pow2"]
    shift = layer.shift.astype(np.int64)
    bad = np.flatnonzero((shift < low) | (shift > high))
    if bad.size:
        c = int(bad[0])
        raise fail(f"shift[{c}]", int(shift[c]), f"an integer from {low} to {high} (the "
                   f"{'tflite' if tflite else 'pow2'} requantization)")
    multiplier = np.zeros(out_ch, np.int64) if layer.multiplier is None else layer.multiplier.astype(np.int64)
    bad = np.flatnonzero(((multiplier != 0) & (multiplier < Q31_MIN)) if tflite else (multiplier != 0))
    if bad.size:
        c = int(bad[0])
        raise fail(f"multiplier[{c}]", int(multiplier[c]),
                   "0 or from 2^30 to 2^31-1 (a Q31 multiplier in [0.5, 1))" if tflite
                   else "0 (the pow2 scheme has no multiplier)")
    # the C code's int32 accumulator bias + sum (q - Z_in) w, at its largest: |q - Z_in| <= spread for int8 q
    spread = max(127 - layer.in_zero, layer.in_zero + 128)
    weights = np.abs(layer.weight.astype(np.int64)).reshape(out_ch, -1).sum(axis=1)
    bound = np.abs(layer.bias.astype(np.int64)) + spread * weights
    bad = np.flatnonzero(bound > INT32_MAX)
    if bad.size:
        c = int(bad[0])
        raise fail(f"bias[{c}]", int(layer.bias[c]), f"a bias that keeps the int32 accumulator in range (with "
                   f"these weights it can reach {int(bound[c]):,}, more than 2^31-1)")
    if tflite:
        left = np.maximum(shift, 0)
        bad = np.flatnonzero(bound * (np.int64(1) << left) > INT32_MAX)
        if bad.size:
            c = int(bad[0])
            most = int(math.floor(math.log2(INT32_MAX / max(int(bound[c]), 1))))
            raise fail(f"shift[{c}]", int(shift[c]), f"at most {most} (the accumulator, up to {int(bound[c]):,}, "
                       "shifted left must stay in int32)")
