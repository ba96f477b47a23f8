"""The run directory: what a training leaves behind, and how to read it back.

::

    RUN/
      run.json                 what was trained: model, seeds, schedule, augmentation,
                               data sources (path, SHA-256, rows), package version,
                               status ("running" / "complete"), per-epoch history,
                               final metrics
      seed-0.safetensors       final weights of each seed (safetensors + metadata)
      seed-1.safetensors
      ...
      checkpoint.safetensors   the latest end-of-epoch state of every seed (weights,
                               momentum, random-generator state): what --resume
                               continues from
      train-rows.safetensors   a 64-bit hash of every training row, so evaluation can
                               drop test rows that were seen in training (--dedupe)

Nothing here is pickled: tensors are safetensors, everything else JSON.
"""

from __future__ import annotations

import json
import os
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from safetensors.numpy import load_file as load_numpy
from safetensors.numpy import save_file as save_numpy

from tinydrive.errors import ModelError, RunError
from tinydrive.nets.io import load_weights
from tinydrive.nets.models import LineNet

RUN_FORMAT = "tinydrive-run/1"
RUN_JSON = "run.json"
CHECKPOINT = "checkpoint.safetensors"
TRAIN_ROWS = "train-rows.safetensors"


def weights_name(seed: int) -> str:
    """Return the file name of a seed's final weights."""
    return f"seed-{seed}.safetensors"


def write_json_atomic(path: Path, data: Any) -> None:
    """Write JSON to ``path`` via a temporary file and a rename (never half-written)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, suffix=".tmp")
    with os.fdopen(fd, "w") as fh:
        json.dump(data, fh, indent=1)
        fh.write("\n")
    os.replace(tmp, path)


def save_numpy_atomic(path: Path, tensors: dict[str, np.ndarray], metadata: dict[str, str]) -> None:
    """Write numpy arrays as safetensors via a temporary file and a rename."""
    fd, tmp = tempfile.mkstemp(dir=path.parent, suffix=".tmp")
    os.close(fd)
    try:
        save_numpy({k: np.ascontiguousarray(v) for k, v in tensors.items()}, tmp, metadata=metadata)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


@dataclass
class Run:
    """A run directory read back."""

    path: Path
    meta: dict[str, Any]

    @property
    def model(self) -> str:
        """The network's name."""
        return self.meta["model"]

    @property
    def seeds(self) -> list[int]:
        """The seeds trained."""
        return list(self.meta["seeds"])

    @property
    def complete(self) -> bool:
        """True when training finished and every seed's weights were written."""
        return self.meta.get("status") == "complete"

    def load_models(self) -> dict[int, LineNet]:
        """Return each seed's network (eval mode).

        Raises:
            RunError: if the run is incomplete or a weights file is missing or
                does not fit the model.
        """
        if not self.complete:
            raise RunError(f"{self.path}: training has not finished (status {self.meta.get('status')!r}); "
                           "continue it with `tinydrive train ... --resume`")
        models = {}
        for seed in self.seeds:
            file = self.path / weights_name(seed)
            try:
                models[seed] = load_weights(file, self.model)
            except ModelError as exc:
                raise RunError(str(exc)) from None
        return models

    def train_row_hashes(self) -> np.ndarray:
        """Return the hashes of the training rows (for ``--dedupe``).

        Raises:
            RunError: if the file is missing or unreadable.
        """
        file = self.path / TRAIN_ROWS
        if not file.is_file():
            raise RunError(f"{file}: missing; cannot drop test rows seen in training")
        try:
            return load_numpy(str(file))["row_hashes"]
        except Exception as exc:  # safetensors raises several types
            raise RunError(f"{file}: unreadable ({exc})") from None


def load_run(path: str | Path) -> Run:
    """Read a run directory's ``run.json``.

    Raises:
        RunError: if ``path`` is not a tinydrive run directory.
    """
    path = Path(path)
    file = path / RUN_JSON
    if not path.is_dir():
        raise RunError(f"{path}: no such run directory")
    if not file.is_file():
        raise RunError(f"{path}: no {RUN_JSON}; not a tinydrive run directory")
    try:
        meta = json.loads(file.read_text())
    except json.JSONDecodeError as exc:
        raise RunError(f"{file}: not valid JSON ({exc})") from None
    if meta.get("format") != RUN_FORMAT:
        raise RunError(f"{file}: format {meta.get('format')!r}, expected {RUN_FORMAT!r}")
    for key in ("model", "seeds"):
        if key not in meta:
            raise RunError(f"{file}: missing field {key!r}")
    return Run(path=path, meta=meta)
