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
from safetensors import SafetensorError, safe_open
from safetensors.numpy import save_file

from tinydrive.errors import ModelError
from tinydrive.nets.io import write_atomically

QUANT_FORMAT = "tinydrive-int8/1"
SCHEMES = ("pow2", "tflite")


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
                "structure": json.dumps({"layers": [l.header() for l in self.layers],
                                         "input_scale": self.input_scale, "input_zero": self.input_zero,
                                         "seed": self.seed, "calibration": self.calibration,
                                         "source": self.source})}
        return write_atomically(path, lambda tmp: save_file(tensors, tmp, metadata=meta))

    @classmethod
    def load(cls, path: str | Path) -> "QuantModel":
        """Read a model written by :meth:`save`.

        Raises:
            ModelError: missing file, not safetensors, or not a tinydrive int8 model.
        """
        path = Path(path)
        if not path.is_file():
            raise ModelError(f"{path}: no such quantized model file")
        try:
            with safe_open(str(path), framework="numpy") as fh:
                meta = dict(fh.metadata() or {})
                tensors = {k: fh.get_tensor(k) for k in fh.keys()}
        except (SafetensorError, OSError, ValueError) as exc:
            raise ModelError(f"{path}: not a safetensors file ({exc})") from exc
        if meta.get("format") != QUANT_FORMAT:
            raise ModelError(f"{path}: format {meta.get('format')!r}, expected {QUANT_FORMAT!r} (a file written "
                             f"by `tinydrive quantize`)")
        structure = json.loads(meta["structure"])
        layers = []
        for i, header in enumerate(structure["layers"]):
            header = dict(header)
            header["in_shape"] = tuple(header["in_shape"])
            header["out_shape"] = tuple(header["out_shape"])
            arrays = {name: tensors.get(f"layers.{i}.{name}") for name in QLayer._ARRAYS}
            layers.append(QLayer(**header, **arrays))
        return cls(model=meta["model"], scheme=meta["scheme"], layers=layers,
                   input_scale=structure["input_scale"], input_zero=structure["input_zero"],
                   seed=structure.get("seed"), calibration=structure.get("calibration", {}),
                   source=structure.get("source", {}))
