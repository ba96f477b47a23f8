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
#: A seed "ends at chance" when its last epoch's training loss is at or above this share of the loss of a
#: guess by the states' shares in its training split (their entropy: ln K for K balanced states, ln 7 =
#: 1.946 on the published sets). A seed that learned, even poorly, ends far below it (LeNet5 at 79 % training
#: accuracy under the camera preset: 0.60). The seed this catches (run of docs/robustness.md, LeNet5 seed 2
#: under the camera preset) reached 67 % by epoch 5, then collapsed at epoch 6 to 1.963 and stayed at
#: 1.946 = ln 7 to epoch 40.
CHANCE_LOSS_SHARE = 0.9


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
        """Return what an evaluation report says about the models beyond model and seeds: the seeds whose
        training ended at chance (:meth:`seeds_at_chance`), when there are any."""
        chance = self.seeds_at_chance()
        return {"seeds_at_chance": {str(k): v for k, v in chance.items()}} if chance else {}

    def seeds_at_chance(self) -> dict[int, dict[str, float]]:
        """The seeds whose training ended at chance, from the stored history: ``{seed: {"final_loss",
        "chance_loss", "best_epoch", "best_loss", "best_accuracy"}}`` for each seed whose last epoch's
        training loss is at or above :data:`CHANCE_LOSS_SHARE` x the loss of a guess by the states' shares
        in the training split (``chance_loss``, their entropy; ln K when K states are balanced): it never
        learned, or it learned and collapsed (``best_*``: its best epoch). Such a seed predicts next
        to nothing; it pulls a mean over seeds down and its std up. Empty when every seed learned, or
        before any epoch."""
        history = [h for h in self.meta.get("history") or [] if len(h.get("loss", [])) == len(self.seeds)]
        chance = _guess_loss(self.meta)
        out = {}
        for i, seed in enumerate(self.seeds):
            if not history or history[-1]["loss"][i] < CHANCE_LOSS_SHARE * chance:
                continue
            best = min(range(len(history)), key=lambda e: history[e]["loss"][i])
            out[seed] = {"final_loss": float(history[-1]["loss"][i]), "chance_loss": chance,
                         "best_epoch": int(history[best].get("epoch", best + 1)),
                         "best_loss": float(history[best]["loss"][i]),
                         "best_accuracy": float(history[best]["accuracy"][i])}
        return out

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


def _guess_loss(meta: dict[str, Any]) -> float:
    """The training loss of a guess by the states' shares in a run's training split: their entropy (ln K
    when the K states are balanced; ln 7 when run.json holds no counts)."""
    counts = np.array([c for c in (meta.get("data", {}).get("states") or {}).values()
                       if isinstance(c, (int, float)) and c > 0], dtype=float)
    if len(counts) < 2:
        return float(np.log(len(meta.get("classes") or ()) or 7))
    shares = counts / counts.sum()
    return float(-(shares * np.log(shares)).sum())


def chance_story(at_chance: dict[str, float]) -> str:
    """How one seed of :meth:`Run.seeds_at_chance` ended at chance, in words: its final loss against a guess's,
    and whether it never learned or learned and collapsed (its best epoch)."""
    s = at_chance
    learned = s["best_loss"] < CHANCE_LOSS_SHARE * s["chance_loss"]
    how = (f"it had reached {100 * s['best_accuracy']:.1f} % (loss {s['best_loss']:.3f}) at epoch "
           f"{s['best_epoch']} and collapsed" if learned else "it never learned")
    return f"training loss {s['final_loss']:.3f}, a guess by the states' shares {s['chance_loss']:.3f}: {how}"


def chance_notes(seeds_at_chance: dict[Any, dict[str, float]]) -> list[str]:
    """One warning line per seed of :meth:`Run.seeds_at_chance` (keys int or str), naming its final and
    best training loss and what to do."""
    lines = []
    for seed, s in seeds_at_chance.items():
        lines.append(f"warning: seed {seed} ended its training at chance ({chance_story(s)}). Its figures are a guess's, and a "
                     "mean over seeds that holds them is not the network's; train it again with another seed or a "
                     "lower learning rate")
    return lines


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
