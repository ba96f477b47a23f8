"""Train the paper's networks from scratch: several seeds at once, resumably.

The whole training split is held in memory as uint8 (no per-epoch
decoding). Every seed has its own random generator (shuffling,
augmentation, dropout) and its own weights; all seeds advance together one
step at a time, so they share the work of one loop. Two engines run the
same algorithm (cross-entropy, SGD with momentum, dropout 0.5):

- ``fused`` (default where a C compiler works): the C kernels of
  :mod:`tinydrive.train.kernels`, many samples per thread in cache;
- ``torch``: PyTorch, the seeds' parameters stacked and ``torch.func.vmap``
  over their gradients (see :mod:`tinydrive.train.engines`).

Both draw the same dropout masks and take the same steps up to float
rounding; pin ``backend`` for weights reproducible across machines.

See :mod:`tinydrive.train.run` for the run directory this writes.
"""

from __future__ import annotations

import json
import logging
import math
import os
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np
import torch

from tinydrive import __version__
from tinydrive.data.dataset import Dataset, Split, row_hashes
from tinydrive.errors import ConfigError, RunError, TinydriveError, printable
from tinydrive.nets.io import save_weights
from tinydrive.nets.models import LineNet, architecture, build
from tinydrive.progress import epoch_progress
from tinydrive.states import STATES
from tinydrive.train import kernels
from tinydrive.train.engines import ENGINES
from tinydrive.train.augment import (LEGACY_OFF, RANGE_FIELDS, AugmentConfig, augment_identity, camera_augment,
                                     draw_augment)
from tinydrive.train.init import INIT_POLICIES, revive_dead_units
from tinydrive.storage import (RunFolder, claim_folder, open_run_folder, read_safetensors, save_safetensors,
                               write_json)
from tinydrive.train.run import (
    LEGACY_CHECKPOINT,
    RUN_FORMAT,
    RUN_JSON,
    TRAIN_ROWS,
    Run,
    checkpoint_name,
    load_run,
    weights_name,
)
from tinydrive.train.schedule import Schedule
from tinydrive.validate import Fields, check_seeds, parse_json

log = logging.getLogger("tinydrive")

#: The training engines a TrainConfig's ``backend`` may name (not the firmware's kernel backends).
ENGINE_CHOICES = ("auto", "fused", "torch")
#: A training's run folder (:mod:`tinydrive.train.run`), as :func:`tinydrive.storage.open_run_folder` opens it.
TRAINING_RUN = RunFolder(RUN_JSON, RUN_FORMAT, "training run")


@dataclass
class TrainConfig:
    """What to train and how.

    Attributes:
        model: vnn1..vnn4 or lenet5.
        seeds: one network per seed, trained together.
        schedule: optimiser and learning-rate schedule (default ``fast``).
        augment: line-scan augmentation.
        backend: ``auto`` (fused kernels if they compile, else torch),
            ``fused`` or ``torch``.
        threads: worker threads of the fused engine (0 = one per core).
        init: ``revive`` (PyTorch's default initialisation, then ReLU units
            that are dead on the training data re-drawn, see
            :mod:`tinydrive.train.init`) or ``torch`` (the default alone).
        allow_missing_states: train on a training split that lacks some of
            the seven states (recorded in run.json) instead of refusing it.
    """

    model: str = "vnn4"
    seeds: tuple[int, ...] = (0, 1, 2)
    schedule: Schedule = field(default_factory=Schedule)
    augment: AugmentConfig = field(default_factory=AugmentConfig)
    backend: str = "auto"
    threads: int = 0
    init: str = "revive"
    allow_missing_states: bool = False

    def __post_init__(self) -> None:
        architecture(self.model)  # raises ModelError for an unknown name
        self.model = self.model.strip().lower()
        self.seeds = check_seeds(self.seeds)
        if self.backend not in ENGINE_CHOICES:
            raise ConfigError(f"backend {self.backend!r}: expected one of {', '.join(ENGINE_CHOICES)}")
        if self.init not in INIT_POLICIES:
            raise ConfigError(f"init {self.init!r}: expected one of {', '.join(INIT_POLICIES)}")
        if self.threads < 0:
            raise ConfigError(f"threads = {self.threads}: expected 0 (one per core) or more")

    def to_json(self) -> dict[str, Any]:
        """Return the configuration as a JSON-ready dict."""
        return {
            "model": self.model,
            "seeds": list(self.seeds),
            "schedule": self.schedule.to_json(),
            "augment": asdict(self.augment),
            "backend": self.backend,
            "threads": self.threads,
            "init": self.init,
            "allow_missing_states": self.allow_missing_states,
        }

    @classmethod
    def from_json(cls, data: dict[str, Any], where: str = "config") -> "TrainConfig":
        """Return the configuration stored by :meth:`to_json`.

        Raises:
            RunError: a field is missing, unknown or invalid; the message names
                ``where`` (the run.json it came from) and the field.
        """
        fields = Fields(data, where, RunError, "config")
        try:
            augment = dict(fields.mapping("augment", {}).data)
            unknown = set(augment) - set(AugmentConfig.__dataclass_fields__)
            if unknown:
                raise RunError(f"unknown augment field(s) {', '.join(sorted(unknown))}")
            for key in RANGE_FIELDS:
                if key in augment:
                    augment[key] = tuple(augment[key])
            augment = {**LEGACY_OFF, **augment}
            return cls(
                model=fields.text("model"),
                seeds=tuple(fields.seeds("seeds")),
                schedule=Schedule.from_json(fields.mapping("schedule", {}).data),
                augment=AugmentConfig(**augment),
                backend=fields.text("backend", ENGINE_CHOICES, "auto"),
                threads=fields.integer("threads", low=0, default=0),
                init=fields.text("init", INIT_POLICIES, cls.init),
                allow_missing_states=bool(data.get("allow_missing_states", False)),
            )
        except RunError as exc:
            if str(exc).startswith(where):
                raise
            raise RunError(f"{where}: {exc}") from None
        except (TinydriveError, TypeError, ValueError) as exc:
            raise RunError(f"{where}: field 'config': {exc}") from None


def resolve_backend(backend: str) -> str:
    """Return the engine ``backend`` stands for on this machine.

    Raises:
        ConfigError: if ``fused`` is asked for but the kernels do not compile.
    """
    if backend == "torch":
        return "torch"
    if kernels.available():
        return "fused"
    if backend == "fused":
        raise ConfigError(f"backend 'fused' is unavailable here: {kernels.unavailable_reason()}")
    return "torch"


def backend_reason(engine: str, asked: str) -> str:
    """Say why ``engine`` runs when ``asked`` was requested (for run.json and the terminal)."""
    if asked == engine:
        return f"{engine}: asked for"
    if engine == "fused":
        return "fused: auto, the C kernels compiled and loaded"
    return f"torch: auto, the fused C kernels are unavailable ({kernels.unavailable_reason()})"


# --------------------------------------------------------------------------
# the trainer


@dataclass
class EpochRecord:
    """What one epoch did (per seed, on its augmented training batches)."""

    epoch: int
    lr: float
    seconds: float
    loss: list[float]
    accuracy: list[float]
    eval: dict[str, Any] = field(default_factory=dict)


#: A callback sees the trainer and the finished epoch; returning True stops training.
EpochCallback = Callable[["Trainer", EpochRecord], "bool | None"]


def _data_record(dataset: Dataset, split: Split) -> dict[str, Any]:
    have = split.counts()
    return {
        "name": dataset.name,
        "split": "training",
        "rows": len(split),
        "states": have,
        "missing_states": [s for s in STATES if s not in have],
        "sources": [
            {k: src[k] for k in ("path", "name", "kind", "sha256", "rows", "missing_states") if k in src}
            | {k: v for k, v in src.items() if k in ("acquisition_ms", "imitation_phase", "sim_mix")}
            for src in dataset.sources
        ],
        "skipped_files": [p.to_json() for p in dataset.skipped],
    }


def _resume_configuration(config: dict[str, Any], data: dict[str, Any]) -> dict[str, Any]:
    """What a resumed training must share with the stored one: the configuration's fields that decide the
    weights (``init`` as its default in runs from before it was recorded) and the data (SHA-256 per source)."""
    return {**{key: config.get(key) for key in ("model", "seeds", "schedule")},
            "augment": augment_identity(config.get("augment") or {}),
            "init": config.get("init", TrainConfig.init),
            "data": [source.get("sha256") for source in data.get("sources", [])]}


class Trainer:
    """Trains ``config.seeds`` copies of ``config.model`` on a dataset's training split.

    The trainer claims its run directory (``.tinydrive.lock``) from
    construction until :meth:`fit` returns or fails; a second trainer (or
    any command) writing the same directory meanwhile fails at once.

    Example::

        from tinydrive.data import load_datasets
        from tinydrive.train import TrainConfig, Trainer
        data = load_datasets(["Dset-2.0.tar.gz", "Dset-1.5.tar.gz", "Dset-1.0.tar.gz"])
        run = Trainer(TrainConfig(model="vnn4"), data, "runs/vnn4").fit()
    """

    def __init__(self, config: TrainConfig, dataset: Dataset, out: str | Path, resume: bool = False,
                 progress: bool = True, callbacks: list[EpochCallback] | None = None):
        self.config = config
        self.out = Path(out)
        self.progress = progress
        self.callbacks = list(callbacks or [])
        self.split = dataset.split("training")
        if len(self.split) == 0:
            raise ConfigError(f"{dataset.name}: the training split is empty")
        self.data = _data_record(dataset, self.split)
        if self.data["missing_states"] and not config.allow_missing_states:
            raise ConfigError(f"{dataset.name}: the training split has no images of "
                              f"{', '.join(self.data['missing_states'])}; a network trained on it never predicts "
                              "them (pass --allow-missing-states to train anyway)")
        self.backend = resolve_backend(config.backend)
        self.backend_reason = backend_reason(self.backend, config.backend)
        if self.backend != config.backend and self.backend == "torch":
            log.warning("training with the slower torch engine: the fused C kernels are unavailable (%s)",
                        kernels.unavailable_reason())
        else:
            log.info("engine %s", self.backend_reason)
        self.threads = config.threads or os.cpu_count() or 1
        self.history: list[dict[str, Any]] = []
        self.start_epoch = 0
        self.already_complete = False
        self.revived: dict[str, dict[str, int]] = {}
        created = not self.out.exists()
        self._claim = claim_folder(self.out)
        try:
            self._setup(resume)
        except BaseException:
            self.close()
            if created:
                try:
                    self.out.rmdir()  # only if still empty: a refused start leaves nothing behind
                except OSError:
                    pass
            raise

    def close(self) -> None:
        """Release the run directory's claim (:meth:`fit` does it when it ends)."""
        self._claim.release()

    def _setup(self, resume: bool) -> None:
        config = self.config
        # what a run's weights depend on: its engine and threads only change the rounding, so a resume may
        # change them; a training killed before its first run.json leaves only its training-row hashes
        meta, resumed = open_run_folder(self.out, TRAINING_RUN, _resume_configuration(config.to_json(), self.data),
                                        resume=resume, read=lambda folder: load_run(folder).meta,
                                        stored=lambda meta: _resume_configuration(meta["config"], meta["data"]),
                                        leftovers=(TRAIN_ROWS,))
        stored = Run(path=self.out, meta=meta) if resumed else None
        initial = [build(config.model, seed) for seed in config.seeds]
        if config.init == "revive" and not (stored and stored.meta.get("epochs_done", 0) > 0):
            for seed, net in zip(config.seeds, initial):
                self.revived[str(seed)] = revive_dead_units(net, self.split.lines, seed)
        self.engine = ENGINES[self.backend](config.model, initial, config.schedule, self.threads)
        self.rngs = [np.random.Generator(np.random.PCG64(seed)) for seed in config.seeds]
        if stored is not None:
            self._resume(stored)
            return
        save_safetensors(self.out / TRAIN_ROWS, {"row_hashes": row_hashes(self.split.lines)},
                         {"rows": str(len(self.split))})
        write_json(self.out / RUN_JSON, self._meta("running"))

    # -- run directory -------------------------------------------------------

    def _meta(self, status: str, extra: dict[str, Any] | None = None) -> dict[str, Any]:
        done = len(self.history)
        meta = {
            "format": RUN_FORMAT,
            "tinydrive_version": __version__,
            "torch_version": torch.__version__,
            "model": self.config.model,
            "seeds": list(self.config.seeds),
            "classes": list(STATES),
            "config": self.config.to_json(),
            "engine": self.backend,
            "engine_reason": self.backend_reason,
            "threads": self.threads,
            "init_revived_units": self.revived,
            "data": self.data,
            "status": status,
            "epochs_done": done,
            "history": self.history,
            "checkpoint": {"file": checkpoint_name(done), "epoch": done} if done else None,
            "weights": {str(s): weights_name(s) for s in self.config.seeds} if status == "complete" else {},
        }
        meta.update(extra or {})
        return meta

    def _resume(self, run: Run) -> None:
        stored = run.meta
        where = printable(str(self.out / RUN_JSON))
        self.revived = stored.get("init_revived_units", self.revived)
        self.history = list(stored["history"])
        if stored["status"] == "complete":
            self.start_epoch = self.config.schedule.epochs
            self.already_complete = True
            return
        done = stored["epochs_done"]
        named = stored.get("checkpoint")
        file = self.out / (named["file"] if named else LEGACY_CHECKPOINT)
        if done == 0 or not file.is_file():
            if done and named:
                raise RunError(f"{where}: names the checkpoint {named['file']} of epoch {done}, which is missing; "
                               "the run cannot be continued (train into a new --out)")
            self.history = []  # interrupted before the first checkpoint: start over
            self._remove_checkpoints(keep=None)
            return
        self._load_checkpoint(file, limit=done if named else None)
        if not named:  # a run from before numbered checkpoints: its file takes the name the epoch loop expects
            file = file.rename(self.out / checkpoint_name(self.start_epoch))
        self._remove_checkpoints(keep=file.name)

    def _load_checkpoint(self, file: Path, limit: int | None) -> None:
        where = printable(str(file))
        stored, meta = read_safetensors(file, RunError)
        state = []
        for seed in self.config.seeds:
            parts = {}
            for kind in ("w", "m"):
                prefix = f"seed{seed}/{kind}/"
                parts[kind] = {k[len(prefix):]: torch.from_numpy(v.copy()) for k, v in stored.items()
                               if k.startswith(prefix)}
            state.append((parts["w"], parts["m"]))
        fields = Fields(meta, where, RunError, "metadata")
        epoch = parse_json(fields.text("epoch"), f"{where}: metadata 'epoch'", RunError)
        epoch = Fields({"epoch": epoch}, where, RunError, "metadata").integer(
            "epoch", low=1, high=self.config.schedule.epochs)
        if limit is not None and epoch != limit:
            raise fields.fail("epoch", epoch, f"the epoch run.json names ({limit})")
        if epoch > len(self.history):
            raise fields.fail("epoch", epoch, f"at most the {len(self.history)} epochs run.json records")
        rng_states = parse_json(fields.text("rng_states"), f"{where}: metadata 'rng_states'", RunError)
        if not isinstance(rng_states, list) or len(rng_states) != len(self.config.seeds):
            raise fields.fail("rng_states", "...", f"one generator state per seed ({len(self.config.seeds)})")
        expected = {k for k, _ in build(self.config.model).named_parameters()}
        for seed, (weights, momentum) in zip(self.config.seeds, state):
            if not expected <= set(weights) or not expected <= set(momentum):
                raise RunError(f"{where}: seed {seed}'s weights or momentum are missing tensors of "
                               f"{self.config.model}")
        try:
            self.engine.load_state(state)
            for rng, st in zip(self.rngs, rng_states):
                rng.bit_generator.state = st
        except (RuntimeError, ValueError, TypeError, KeyError) as exc:
            raise RunError(f"{where}: does not fit {self.config.model} with seeds {list(self.config.seeds)} "
                           f"({str(exc).splitlines()[0]})") from None
        self.start_epoch = epoch
        self.history = self.history[:epoch]

    def _remove_checkpoints(self, keep: str | None) -> None:
        """Delete every checkpoint but ``keep`` (the one run.json names); call only under the claim."""
        for path in self.out.glob("checkpoint*.safetensors"):
            if path.name != keep:
                try:
                    path.unlink()
                except OSError:
                    pass

    def _checkpoint(self, epoch: int) -> None:
        tensors: dict[str, np.ndarray] = {}
        for seed, (weights, momentum) in zip(self.config.seeds, self.engine.state()):
            tensors.update({f"seed{seed}/w/{k}": v.numpy() for k, v in weights.items()})
            tensors.update({f"seed{seed}/m/{k}": v.numpy() for k, v in momentum.items()})
        meta = {"epoch": str(epoch), "rng_states": json.dumps([r.bit_generator.state for r in self.rngs])}
        save_safetensors(self.out / checkpoint_name(epoch), tensors, meta)

    # -- training ------------------------------------------------------------

    def logits(self, lines: np.ndarray) -> list[np.ndarray]:
        """Return each seed's ``(N, 7)`` logits for uint8 lines, with the current weights."""
        return self.engine.logits(np.ascontiguousarray(lines))

    def modules(self) -> list[LineNet]:
        """Return each seed's network with the current weights (eval mode)."""
        return self.engine.modules()

    def fit(self) -> Run:
        """Train until the schedule ends (or a callback stops it); return the run.

        Writes a checkpoint and ``run.json`` after every epoch, and the
        final weights of every seed at the end.
        """
        try:
            return self._fit()
        finally:
            self.close()

    def _fit(self) -> Run:
        if self.already_complete:
            return load_run(self.out)
        sch = self.config.schedule
        n = len(self.split)
        steps = math.ceil(n / sch.batch_size)
        lines, states = self.split.lines, self.split.states
        n_seeds = len(self.config.seeds)
        train_seconds = sum(h["seconds"] for h in self.history)
        stopped_early = False
        with epoch_progress(self.progress, f"{self.config.model} x{n_seeds} seeds ({self.backend})",
                            sch.epochs, self.start_epoch) as bar:
            for epoch in range(self.start_epoch, sch.epochs):
                start = time.perf_counter()
                # Everything random of the epoch is drawn here, per seed, vectorized: the
                # order of the lines, their augmentation, the noise and dropout seeds of
                # every step. A step then only slices (cheap Python per step matters:
                # the main thread shares the cores with the kernel threads).
                plans = []
                for rng in self.rngs:
                    perm = rng.permutation(n)
                    epoch_lines = camera_augment(lines[perm], rng, self.config.augment)
                    aug, y = draw_augment(states[perm], rng, self.config.augment)
                    noise_seeds = rng.integers(0, 2**63, size=steps)
                    dropout_seeds = rng.integers(0, 2**62, size=steps)
                    plans.append((np.ascontiguousarray(epoch_lines), aug, y, noise_seeds, dropout_seeds))
                loss_sum = np.zeros(n_seeds)
                correct = np.zeros(n_seeds)
                lr = sch.lr

                def batches_of(step: int) -> tuple[list, list[int]]:
                    a, b = step * sch.batch_size, min(n, (step + 1) * sch.batch_size)
                    batches = [(ln[a:b], aug.rows(a, b, int(ns[step])), y[a:b]) for ln, aug, y, ns, _ in plans]
                    return batches, [int(p[4][step]) for p in plans]

                upcoming = batches_of(0)
                for step in range(steps):
                    lr = sch.lr_at(epoch * steps + step, steps)
                    pending = self.engine.start(upcoming[0], lr, upcoming[1])
                    # Slice the next batch while the kernels run.
                    if step + 1 < steps:
                        upcoming = batches_of(step + 1)
                    losses, right = pending.result()
                    loss_sum += losses
                    correct += right
                seconds = time.perf_counter() - start
                train_seconds += seconds
                record = EpochRecord(epoch=epoch + 1, lr=lr, seconds=seconds,
                                     loss=list(loss_sum / n), accuracy=list(correct / n))
                stop = False
                for callback in self.callbacks:
                    stop = bool(callback(self, record)) or stop
                self.history.append(asdict(record))
                # The new checkpoint first, then run.json naming it, then the old one goes: whenever
                # the process dies, run.json names a checkpoint on disk that matches its history.
                self._checkpoint(epoch + 1)
                write_json(self.out / RUN_JSON, self._meta("running"))
                (self.out / checkpoint_name(epoch)).unlink(missing_ok=True)  # orphans are cleared on resume
                bar.advance(loss=float(np.mean(record.loss)), accuracy=float(np.mean(record.accuracy)))
                if stop:
                    stopped_early = epoch + 1 < sch.epochs
                    break

        for seed, module in zip(self.config.seeds, self.engine.modules()):
            save_weights(module, self.out / weights_name(seed),
                         {"seed": seed, "tinydrive_version": __version__, "run": str(self.out.name)})
        epochs_done = len(self.history)
        metrics = {
            "train_seconds": train_seconds,
            "samples_per_second": n * n_seeds * epochs_done / train_seconds if train_seconds else None,
            "final_train_loss": self.history[-1]["loss"] if self.history else None,
            "final_train_accuracy": self.history[-1]["accuracy"] if self.history else None,
            "stopped_early": stopped_early,
        }
        write_json(self.out / RUN_JSON, self._meta("complete", {"metrics": metrics}))
        return load_run(self.out)


def train(config: TrainConfig, dataset: Dataset, out: str | Path, resume: bool = False,
          progress: bool = True, callbacks: list[EpochCallback] | None = None) -> Run:
    """Train and return the run (see :class:`Trainer`).

    Raises:
        RunError: if ``out`` already holds a run and ``resume`` is False, or
            the run to resume was made with another configuration or data.
        ConfigError, ModelError: for invalid configuration.
    """
    return Trainer(config, dataset, out, resume=resume, progress=progress, callbacks=callbacks).fit()


def same_training(run_dir: str | Path, config: TrainConfig, dataset: Dataset) -> bool:
    """Whether ``run_dir`` holds a complete run of ``config`` on ``dataset``'s training split, the data compared by
    content (each source's name, SHA-256 and rows; the rows and states trained on), not by where it was read.

    Training is deterministic in its configuration and data (the fused engine's sums do not depend on the
    threads' split of a batch), so such a run's weights are the ones training again would give: a job that
    would repeat a training may copy that run instead. Anything unreadable is simply not the same training.
    """
    from tinydrive.train.run import load_run

    run_dir = Path(run_dir)
    if not (run_dir / RUN_JSON).is_file():
        return False
    try:
        run = load_run(run_dir)
    except TinydriveError:
        return False
    def identity(stored: Any) -> Any:
        if not isinstance(stored, dict):
            return stored
        return {**stored, "augment": augment_identity(stored.get("augment") or {})}

    if not run.complete or identity(run.meta.get("config")) != identity(json.loads(json.dumps(config.to_json()))):
        return False

    def content(record: dict[str, Any]) -> list[Any]:
        return [record.get("rows"), record.get("states"),
                *[(s.get("name"), s.get("sha256"), s.get("rows")) for s in record.get("sources", [])]]

    return content(run.meta.get("data", {})) == content(_data_record(dataset, dataset.split("training")))
