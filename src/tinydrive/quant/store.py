"""Quantized runs on disk: ``tinydrive quantize RUN --calib PATH --scheme S --out Q``.

The output directory::

    Q/
      quant.json                 model, scheme, calibration (data, sha256, split, rows,
                                 method), the float run it came from, seeds
      seed-0.int8.safetensors    one int8 model per seed of the run (QuantModel.save)
      ...

Calibration always uses the *training* split of the given data: a test split
never tunes the quantizer. ``Q`` must be new (or an empty folder): the run is
built in a hidden sibling ``.Q.partial`` and renamed into place when every
file is written, so ``Q`` is either complete or absent.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from tinydrive import __version__
from tinydrive.data.dataset import Dataset
from tinydrive.errors import DatasetError, ModelError, RunError, printable
from tinydrive.nets.models import MODEL_NAMES, LineNet
from tinydrive.quant.model import SCHEMES, QuantModel
from tinydrive.quant.quantize import QuantConfig, quantize
from tinydrive.states import STATES
from tinydrive.storage import read_bounded, require_new_output, staged_directory, write_json
from tinydrive.train.run import Run, RunRecord, load_run
from tinydrive.validate import Fields, parse_json

QUANT_FORMAT_RUN = "tinydrive-quantized-run/1"

QUANT_JSON = "quant.json"
#: quant.json is a few kilobytes; anything near this is not one.
MAX_QUANT_JSON_BYTES = 16 << 20
CALIBRATION_SPLIT = "training"


def quantize_run(run: Run, calibration: Dataset, config: QuantConfig, out: str | Path) -> dict[str, Any]:
    """Quantize every seed of ``run`` with ranges from ``calibration``'s training split; write ``out``.

    Raises:
        RunError: ``out`` already holds anything (a training run, a quantized run, files), or
            the run is incomplete.
        StorageError: ``out`` is a file or under one, another command is writing it, or the
            disk refuses the files (nothing is left behind).
        DatasetError: the calibration data has no training split.
        ModelError: see :func:`tinydrive.quant.quantize.quantize`.
    """
    out = require_new_output(out)
    split = calibration.split(CALIBRATION_SPLIT)
    sources = [{"path": s.get("path"), "name": s.get("name"), "sha256": s.get("sha256")}
               for s in calibration.sources]
    info = {"split": CALIBRATION_SPLIT, "data": sources}
    models = run.load_models()
    with staged_directory(out) as partial:  # claimed from here on: a second writer of ``out`` fails at once
        written, weight_bytes = {}, 0
        for seed, net in models.items():
            qm = quantize(net, split.lines, config, calibration_info=info)
            qm.seed = int(seed)
            qm.source = {"run": str(run.path), "seed": int(seed)}
            written[str(seed)] = qm.save(partial / f"seed-{seed}.int8.safetensors").name
            weight_bytes = qm.weight_bytes()
        meta = {"format": QUANT_FORMAT_RUN, "tinydrive": __version__, "model": run.model,
                "classes": list(STATES), "scheme": config.scheme,
                "calibration": {"method": config.calibration, "percentile": config.percentile, "rows": len(split),
                                **info},
                "run": str(run.path), "seeds": [int(s) for s in models], "files": written,
                "weight_bytes": weight_bytes}
        write_json(partial / QUANT_JSON, meta)  # last: its presence says the run is complete
    return meta


def is_quantized_run(path: str | Path) -> bool:
    """True when ``path`` is a quantized run directory (holds quant.json), False for a training run.

    Raises:
        RunError: the directory holds both a training run and a quantized run
            (which one to use is ambiguous).
    """
    path = Path(path)
    quant = (path / QUANT_JSON).is_file()
    if quant and (path / "run.json").is_file():
        raise RunError(f"{printable(str(path))}: holds both a training run (run.json) and a quantized run "
                       f"({QUANT_JSON}); move one of them to a folder of its own")
    return quant


def read_quant_meta(path: str | Path) -> dict[str, Any]:
    """Return the checked ``quant.json`` of a quantized run directory.

    Raises:
        RunError: missing, not JSON, or a field missing or invalid (named).
    """
    path = Path(path)
    meta_file = path / QUANT_JSON
    where = printable(str(meta_file))
    if not meta_file.is_file():
        raise RunError(f"{printable(str(path))}: no {QUANT_JSON}; not a directory written by `tinydrive quantize`")
    meta = parse_json(read_bounded(meta_file, MAX_QUANT_JSON_BYTES, QUANT_JSON, RunError), where, RunError)
    fields = Fields(meta, where, RunError)
    if meta.get("format") != QUANT_FORMAT_RUN:
        raise fields.fail("format", meta.get("format"), repr(QUANT_FORMAT_RUN))
    fields.text("model", MODEL_NAMES)
    fields.text("scheme", SCHEMES)
    if "classes" in meta:
        fields.classes("classes")
    if not fields.text("run"):  # the float run (``eval --dedupe`` reads its training rows)
        raise fields.fail("run", "", "the path of the training run the models were quantized from")
    seeds = fields.seeds("seeds")
    files = fields.mapping("files")
    for seed in seeds:
        name = files.text(str(seed))
        if "/" in name or name.startswith("."):
            raise files.fail(str(seed), name, "a file name inside the run directory")
    calibration = fields.mapping("calibration")
    for i, source in enumerate(calibration.items("data")):
        Fields(source, where, RunError, f"calibration.data[{i}]")
    return meta


@dataclass
class QuantRun(RunRecord):
    """A quantized run directory read back (the int8 twin of :class:`tinydrive.train.Run`)."""

    @property
    def scheme(self) -> str:
        """The quantization scheme (``tflite`` or ``pow2``)."""
        return self.meta["scheme"]

    def float_run(self) -> Run:
        """Return the training run the int8 models came from.

        Raises:
            RunError: it is gone or damaged.
        """
        return load_run(self.meta["run"])

    def load_models(self) -> dict[int, QuantModel]:
        """Return each seed's int8 model, checked against ``quant.json``.

        Raises:
            ModelError: a model file is bad or is not the model quant.json names.
        """
        out = {}
        for seed in self.seeds:
            name = self.meta["files"][str(seed)]
            model = QuantModel.load(self.path / name)
            if model.model != self.model or model.scheme != self.scheme:
                raise ModelError(f"{printable(str(self.path / name))}: holds a {model.model} {model.scheme} model, "
                                 f"but {QUANT_JSON} says {self.model} {self.scheme}")
            out[seed] = model
        return out

    def train_row_hashes(self) -> np.ndarray:
        """Return the training-row hashes of the float run (for ``--dedupe``)."""
        return self.float_run().train_row_hashes()

    def default_data(self, split: str) -> list[Path]:
        """Return the calibration sources (what ``eval`` uses without ``--data``).

        Raises:
            DatasetError: quant.json records no source path.
        """
        paths = [Path(s["path"]) for s in self.meta["calibration"]["data"] if s.get("path")]
        if not paths:
            raise DatasetError(f"{printable(str(self.path))}: records no calibration data path; pass --data")
        return paths

    def describe(self) -> dict[str, Any]:
        """Return what an evaluation report says beyond model and seeds: the int8 scheme, and the seeds whose
        float training ended at chance (:meth:`Run.seeds_at_chance`) when the training run is still there
        and has any."""
        out: dict[str, Any] = {"int8": {"scheme": self.scheme}}
        try:
            chance = self.float_run().seeds_at_chance()
        except RunError:  # the training run moved or gone: the int8 models are evaluated all the same
            chance = {}
        if mine := {str(seed): entry for seed, entry in chance.items() if seed in self.seeds}:
            out["seeds_at_chance"] = mine
        return out


def load_quant_run(path: str | Path) -> QuantRun:
    """Return the quantized run in directory ``path``.

    Raises:
        RunError: not a quantized run directory, or its quant.json is invalid (the field named).
    """
    path = Path(path)
    return QuantRun(path, read_quant_meta(path))


def load_any_run(path: str | Path) -> Run | QuantRun:
    """Return the training run or the quantized run in ``path`` (what ``eval RUN`` takes).

    Raises:
        RunError: neither, both, or invalid.
    """
    return load_quant_run(path) if is_quantized_run(path) else load_run(path)


def load_quantized(path: str | Path) -> dict[int, QuantModel]:
    """The int8 models of a quantized run directory (seed -> model), or of one ``.safetensors`` file.

    Raises:
        RunError: not a quantized run directory; ModelError: a bad model file.
    """
    path = Path(path)
    if not path.exists():
        raise RunError(f"{printable(str(path))}: no such file or folder (expected a quantized run or an "
                       ".int8.safetensors file)")
    if path.is_file():
        model = QuantModel.load(path)
        return {model.seed if model.seed is not None else 0: model}
    return load_quant_run(path).load_models()


def pick_seed(path: str | Path, seed: int | None = None) -> tuple[int, QuantModel]:
    """The int8 model of one seed of a quantized run (or ``.safetensors`` file): ``(seed, model)``.

    ``seed`` None picks the run's first (lowest) seed: the one every single-model step
    (export, firmware, estimates, Fig. 4, the deployed student) uses.

    Raises:
        ModelError: the run has no seed ``seed`` (the message lists the seeds it has).
        RunError, ModelError: as :func:`load_quantized`.
    """
    models = load_quantized(path)
    chosen = min(models) if seed is None else seed
    if chosen not in models:
        raise ModelError(f"{printable(str(path))}: no seed {chosen}; it has seeds {sorted(models)}")
    return chosen, models[chosen]


def float_model_of(model: QuantModel, where: str | Path) -> LineNet:
    """Return the float network an int8 model was quantized from (its run and seed are recorded in it).

    Raises:
        ModelError: the model does not record its float run (``where`` names the file).
        RunError: the run is gone, incomplete or lacks that seed.
    """
    source = model.source or {}
    if not source.get("run"):
        raise ModelError(f"{printable(str(where))}: does not record the float run it came from")
    run = load_run(source["run"])
    seed = int(source.get("seed", model.seed or 0))
    models = run.load_models()
    if seed not in models:
        raise RunError(f"{printable(str(run.path))}: has no seed {seed} (it has {run.seeds})")
    return models[seed]
