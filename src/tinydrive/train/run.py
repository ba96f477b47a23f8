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
      checkpoint-E.safetensors the state of every seed at the end of epoch E (weights,
                               momentum, random-generator state): what --resume
                               continues from; run.json names it ("checkpoint")
      train-rows.safetensors   a 64-bit hash of every training row, so evaluation can
                               drop test rows that were seen in training (--dedupe)

Nothing here is pickled: tensors are safetensors, everything else JSON.

What ``run.json`` says always matches the files: after each epoch the new
checkpoint is written first, then ``run.json`` naming it (and the history up
to it), and only then is the previous checkpoint removed. A command killed
at any moment leaves a run that ``--resume`` finishes to exactly the weights
of an uninterrupted run. A training holds the run's lock file
(``.tinydrive.lock``) while it runs: a second command writing the same run
fails at once.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from tinydrive.data.dataset import SPLIT_ALIASES
from tinydrive.errors import DatasetError, ModelError, RunError, printable
from tinydrive.nets.io import load_weights
from tinydrive.nets.models import MODEL_NAMES, LineNet
from tinydrive.storage import read_bounded, read_safetensors
from tinydrive.validate import Fields, parse_json

RUN_FORMAT = "tinydrive-run/1"
RUN_JSON = "run.json"
#: The checkpoint of runs made before checkpoints were numbered (still resumed).
LEGACY_CHECKPOINT = "checkpoint.safetensors"
TRAIN_ROWS = "train-rows.safetensors"
RUN_STATUSES = ("running", "complete")
#: run.json is a few kilobytes per hundred epochs; anything near this is not one.
MAX_RUN_JSON_BYTES = 64 << 20


def checkpoint_name(epoch: int) -> str:
    """Return the file name of the checkpoint taken at the end of ``epoch``."""
    return f"checkpoint-{epoch}.safetensors"


def weights_name(seed: int) -> str:
    """Return the file name of a seed's final weights."""
    return f"seed-{seed}.safetensors"


@dataclass
class RunRecord:
    """A directory a command wrote (a training run, a quantized run), read back: its path and its
    checked JSON record, which names the network and the seeds."""

    path: Path
    meta: dict[str, Any]

    @property
    def model(self) -> str:
        """The network's name."""
        return self.meta["model"]

    @property
    def seeds(self) -> list[int]:
        """The seeds it holds a model of."""
        return [int(s) for s in self.meta["seeds"]]


@dataclass
class Run(RunRecord):
    """A training run directory read back."""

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

    def default_data(self, split: str) -> list[Path]:
        """Return the run's own training sources that have ``split`` (what ``eval`` uses without ``--data``).

        Raises:
            DatasetError: none of them has that split.
        """
        want = SPLIT_ALIASES.get(split, split)
        sources = self.meta["data"]["sources"]
        paths = [Path(s["path"]) for s in sources if want in s.get("rows", {})]
        if not paths:
            raise DatasetError(f"{printable(str(self.path))}: none of the run's training sources has a {split!r} "
                               "split; pass --data")
        return paths

    def describe(self) -> dict[str, Any]:
        """Return what an evaluation report says about the models beyond model and seeds (nothing: float)."""
        return {}

    def train_row_hashes(self) -> np.ndarray:
        """Return the hashes of the training rows (for ``--dedupe``).

        Raises:
            RunError: if the file is missing or unreadable.
        """
        file = self.path / TRAIN_ROWS
        if not file.is_file():
            raise RunError(f"{file}: missing; cannot drop test rows seen in training")
        tensors, _ = read_safetensors(file, RunError)
        if "row_hashes" not in tensors:
            raise RunError(f"{printable(str(file))}: holds no tensor 'row_hashes'")
        return tensors["row_hashes"]


def load_run(path: str | Path) -> Run:
    """Read and check a run directory's ``run.json``.

    Raises:
        RunError: if ``path`` is not a tinydrive run directory, or a field of
            its ``run.json`` is missing or invalid (named with its value).
    """
    path = Path(path)
    file = path / RUN_JSON
    if not path.is_dir():
        raise RunError(f"{printable(str(path))}: no such run directory")
    if not file.is_file():
        raise RunError(f"{printable(str(path))}: no {RUN_JSON}; not a tinydrive run directory")
    meta = parse_json(read_bounded(file, MAX_RUN_JSON_BYTES, RUN_JSON, RunError), printable(str(file)), RunError)
    check_run_meta(meta, printable(str(file)))
    return Run(path=path, meta=meta)


def check_run_meta(meta: Any, where: str) -> None:
    """Check every field of a run.json that tinydrive relies on.

    Raises:
        RunError: naming ``where``, the field, its value and what was expected.
    """
    fields = Fields(meta, where, RunError)
    if fields.get("format", None) != RUN_FORMAT:
        raise fields.fail("format", fields.get("format", None), repr(RUN_FORMAT))
    fields.text("model", MODEL_NAMES)
    seeds = fields.seeds("seeds")
    fields.classes("classes")
    status = fields.text("status", RUN_STATUSES)
    done = fields.integer("epochs_done", low=0)
    history = fields.items("history")
    if len(history) != done:
        raise fields.fail("history", f"{len(history)} entries", f"one entry per epoch done ({done})")
    config = fields.mapping("config")
    if config.get("model") != meta["model"]:
        raise config.fail("model", config.get("model"), f"the run's model {meta['model']!r}")
    if config.get("seeds") != seeds:
        raise config.fail("seeds", config.get("seeds"), f"the run's seeds {seeds}")
    epochs = config.mapping("schedule").integer("epochs", low=1)
    if done > epochs:
        raise fields.fail("epochs_done", done, f"at most the schedule's {epochs} epochs")
    checkpoint = meta.get("checkpoint")
    if checkpoint is not None:
        ck = fields.mapping("checkpoint")
        epoch = ck.integer("epoch", low=0, high=epochs)
        if epoch != done:
            raise ck.fail("epoch", epoch, f"the epochs done ({done})")
        if ck.text("file") != checkpoint_name(epoch):
            raise ck.fail("file", ck.get("file"), repr(checkpoint_name(epoch)))
    data = fields.mapping("data")
    for i, source in enumerate(data.items("sources")):
        src = Fields(source, where, RunError, f"data.sources[{i}]")
        src.text("path")
        src.text("sha256")
    if status == "complete":
        weights = fields.mapping("weights")
        for seed in seeds:
            weights.text(str(seed))
