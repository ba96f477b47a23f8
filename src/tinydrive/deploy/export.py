"""One entry point for every deployment format of an int8 model (``tinydrive export``)."""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import Enum
from pathlib import Path
from typing import Any

from tinydrive.quant.model import QuantModel
from tinydrive.quant.store import float_model_of


class ExportFormat(str, Enum):
    """What ``tinydrive export --format`` writes."""

    C = "c"  #: a C99 module (header + source) computing the integer engine's result bit for bit
    TFLITE = "tflite"  #: an int8 TFLite flatbuffer (tflite scheme)
    ONNX = "onnx"  #: the float model the int8 one was quantized from
    ONNX_QDQ = "onnx-qdq"  #: the int8 model as QuantizeLinear/DequantizeLinear ONNX (tflite scheme)


@dataclass
class Exported:
    """What an export wrote: its files, a JSON-ready description, and a sentence for the terminal."""

    files: list[Path]
    info: dict[str, Any] = field(default_factory=dict)
    summary: str | None = None


def export_model(model: QuantModel, fmt: ExportFormat | str, out: str | Path, where: str | Path = "") -> Exported:
    """Write ``model`` in format ``fmt`` into the folder ``out``.

    ``where`` names the model's file in errors. For ``onnx`` the float model
    is found through the run the int8 model records (:func:`float_model_of`).

    Raises:
        ConfigError: unknown format; ModelError: the scheme does not fit the
        format, or (onnx) no float run is recorded; RunError: that run is gone.
    """
    from tinydrive.errors import ConfigError

    try:
        fmt = ExportFormat(fmt)
    except ValueError:
        raise ConfigError(f"--format {fmt!r}: expected one of {', '.join(f.value for f in ExportFormat)}") from None
    base = {"seed": model.seed, "scheme": model.scheme}
    if fmt is ExportFormat.TFLITE:
        from tinydrive.deploy.tflite_export import export_tflite

        path = export_tflite(model, out)
        return Exported([path], {**base, "tflite": str(path), "bytes": path.stat().st_size})
    if fmt is ExportFormat.ONNX:
        from tinydrive.deploy.onnx_export import export_onnx

        path = export_onnx(float_model_of(model, where), out)
        return Exported([path], {**base, "onnx": str(path), "bytes": path.stat().st_size,
                                 "float_run": model.source["run"]})
    if fmt is ExportFormat.ONNX_QDQ:
        from tinydrive.deploy.onnx_export import export_qdq_onnx

        path = export_qdq_onnx(model, out)
        return Exported([path], {**base, "onnx_qdq": str(path), "bytes": path.stat().st_size})
    from tinydrive.deploy.c_export import export_c

    module = export_c(model, out)
    summary = (f"{model.model} seed {model.seed} ({model.scheme}): flash {module.flash_bytes} bytes (weights, "
               f"biases, requantization tables), RAM {module.ram_bytes} bytes (activation arena); entry point "
               f"{module.function}()")
    return Exported([module.source, module.header], {**base, **module.to_json()}, summary)
