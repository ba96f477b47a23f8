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
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from tinydrive.errors import ModelError, printable
from tinydrive.nets.models import MODEL_NAMES
from tinydrive.states import STATES
from tinydrive.storage import read_safetensors, save_safetensors
from tinydrive.validate import MAX_SEED, Fields, parse_json

QUANT_FORMAT = "tinydrive-int8/1"
SCHEMES = ("pow2", "tflite")
LAYER_KINDS = ("conv", "pool", "dense")
#: dtype of each integer array of a conv or dense layer.
ARRAY_DTYPES = {"weight": np.int8, "bias": np.int32, "multiplier": np.int32, "shift": np.int32}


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
        from tinydrive.quant.engine import predict

        return predict(self, lines)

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

        Raises:
            ModelError: missing file, not safetensors, or not a tinydrive int8 model.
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
        seed = structure.get("seed", None)
        if seed is not None:
            seed = structure.integer("seed", low=0, high=MAX_SEED)
        return cls(model=model, scheme=scheme, layers=layers,
                   input_scale=structure.number("input_scale", low=0.0),
                   input_zero=structure.integer("input_zero", low=-128, high=127),
                   seed=seed, calibration=structure.get("calibration", {}),
                   source=structure.get("source", {}))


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
        values["relu"] = bool(header.get("relu"))
    if "weight_scale" in header.data:
        values["weight_scale"] = header.items("weight_scale")
    needed = () if kind == "pool" else ("weight", "bias", "shift") + (("multiplier",) if scheme == "tflite" else ())
    for name in QLayer._ARRAYS:
        array = tensors.get(f"layers.{index}.{name}")
        if array is None:
            if name in needed:
                raise ModelError(f"{header.where}: tensor layers.{index}.{name} of the {kind} layer is missing")
            continue
        if array.dtype != ARRAY_DTYPES[name]:
            raise ModelError(f"{header.where}: tensor layers.{index}.{name} has dtype {array.dtype}, expected "
                             f"{np.dtype(ARRAY_DTYPES[name])}")
        values[name] = array
    return QLayer(**values)
