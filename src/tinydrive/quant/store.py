"""Quantized runs on disk: ``tinydrive quantize RUN --calib PATH --scheme S --out Q``.

The output directory::

    Q/
      quant.json                 model, scheme, calibration (data, sha256, split, rows,
                                 method), the float run it came from, seeds
      seed-0.int8.safetensors    one int8 model per seed of the run (QuantModel.save)
      ...

Calibration always uses the *training* split of the given data: a test split
never tunes the quantizer.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from tinydrive import __version__
from tinydrive.data.dataset import Dataset
from tinydrive.errors import ModelError, RunError
from tinydrive.quant.model import QuantModel
from tinydrive.quant.quantize import QuantConfig, quantize

QUANT_JSON = "quant.json"
CALIBRATION_SPLIT = "training"


def quantize_run(run, calibration: Dataset, config: QuantConfig, out: str | Path) -> dict[str, Any]:
    """Quantize every seed of ``run`` with ranges from ``calibration``'s training split; write ``out``.

    Raises:
        RunError: ``out`` already holds a quantized run, or the run is incomplete.
        DatasetError: the calibration data has no training split.
        ModelError: see :func:`tinydrive.quant.quantize.quantize`.
    """
    out = Path(out)
    if (out / QUANT_JSON).exists():
        raise RunError(f"{out}: already holds a quantized run ({QUANT_JSON}); choose a new --out")
    split = calibration.split(CALIBRATION_SPLIT)
    sources = [{"path": s.get("path"), "name": s.get("name"), "sha256": s.get("sha256")}
               for s in calibration.sources]
    info = {"split": CALIBRATION_SPLIT, "data": sources}
    models = run.load_models()
    written = {}
    for seed, net in models.items():
        qm = quantize(net, split.lines, config, calibration_info=info)
        qm.seed = int(seed)
        qm.source = {"run": str(run.path), "seed": int(seed)}
        written[str(seed)] = qm.save(out / f"seed-{seed}.int8.safetensors").name
    meta = {"format": "tinydrive-quantized-run/1", "tinydrive": __version__, "model": run.model,
            "scheme": config.scheme, "calibration": {"method": config.calibration, "percentile": config.percentile,
                                                     "rows": len(split), **info},
            "run": str(run.path), "seeds": [int(s) for s in models], "files": written,
            "weight_bytes": QuantModel.load(out / next(iter(written.values()))).weight_bytes()}
    (out / QUANT_JSON).write_text(json.dumps(meta, indent=1) + "\n")
    return meta


def load_quantized(path: str | Path) -> dict[int, QuantModel]:
    """The int8 models of a quantized run directory (seed -> model), or of one ``.safetensors`` file.

    Raises:
        RunError: not a quantized run directory; ModelError: a bad model file.
    """
    path = Path(path)
    if path.is_file():
        model = QuantModel.load(path)
        return {model.seed if model.seed is not None else 0: model}
    meta_file = path / QUANT_JSON
    if not meta_file.is_file():
        raise RunError(f"{path}: no {QUANT_JSON}; not a directory written by `tinydrive quantize`")
    meta = json.loads(meta_file.read_text())
    out = {}
    for seed, name in meta["files"].items():
        if not (path / name).is_file():
            raise ModelError(f"{path / name}: listed in {meta_file} but missing")
        out[int(seed)] = QuantModel.load(path / name)
    return out
