"""Train the paper's networks from scratch: several seeds at once, resumably.

The whole training split is held in memory as uint8 (no per-epoch
decoding). Every seed has its own random generator (shuffling,
augmentation, dropout) and its own weights; all seeds advance together one
step at a time, so they share the work of one loop. Two engines run the
same algorithm (cross-entropy, SGD with momentum, dropout 0.5):

- ``fused`` (default where a C compiler works): the C kernels of
  :mod:`tinydrive.train.kernels`, many samples per thread in cache;
- ``torch``: plain PyTorch modules and ``torch.optim.SGD``.

See :mod:`tinydrive.train.run` for the run directory this writes.
"""

from __future__ import annotations

import json
import math
import os
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np
import torch
import torch.nn.functional as F
from safetensors import safe_open

from tinydrive import __version__
from tinydrive.data.dataset import Dataset, Split, row_hashes
from tinydrive.errors import ConfigError, RunError
from tinydrive.nets.io import save_weights
from tinydrive.nets.models import LineNet, architecture, build
from tinydrive.progress import epoch_progress
from tinydrive.states import STATES
from tinydrive.train import kernels
from tinydrive.train.augment import AugmentConfig, AugmentParams, apply_augment, draw_augment
from tinydrive.train.init import INIT_POLICIES, revive_dead_units
from tinydrive.train.run import (
    CHECKPOINT,
    RUN_FORMAT,
    RUN_JSON,
    TRAIN_ROWS,
    Run,
    load_run,
    save_numpy_atomic,
    weights_name,
    write_json_atomic,
)
from tinydrive.train.schedule import Schedule

BACKENDS = ("auto", "fused", "torch")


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
    """

    model: str = "vnn4"
    seeds: tuple[int, ...] = (0, 1, 2)
    schedule: Schedule = field(default_factory=Schedule)
    augment: AugmentConfig = field(default_factory=AugmentConfig)
    backend: str = "auto"
    threads: int = 0
    init: str = "revive"

    def __post_init__(self) -> None:
        architecture(self.model)  # raises ModelError for an unknown name
        self.model = self.model.strip().lower()
        self.seeds = tuple(int(s) for s in self.seeds)
        if not self.seeds:
            raise ConfigError("seeds: expected at least one seed")
        if len(set(self.seeds)) != len(self.seeds):
            raise ConfigError(f"seeds {list(self.seeds)}: expected distinct seeds")
        if self.backend not in BACKENDS:
            raise ConfigError(f"backend {self.backend!r}: expected one of {', '.join(BACKENDS)}")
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
        }

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> "TrainConfig":
        """Return the configuration stored by :meth:`to_json`."""
        augment = dict(data.get("augment", {}))
        for key in ("exposure_ratio", "gain", "offset", "noise_sigma"):
            if key in augment:
                augment[key] = tuple(augment[key])
        return cls(
            model=data["model"],
            seeds=tuple(data["seeds"]),
            schedule=Schedule.from_json(data.get("schedule", {})),
            augment=AugmentConfig(**augment),
            backend=data.get("backend", "auto"),
            threads=data.get("threads", 0),
            init=data.get("init", "torch"),
        )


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


# --------------------------------------------------------------------------
# engines: one step of SGD for every seed


class _FusedEngine:
    def __init__(self, model: str, initial: list[LineNet], schedule: Schedule, threads: int):
        self.model, self.schedule, self.threads = model, schedule, threads
        self.net = kernels.FusedNet(model)
        self.params = [self.net.from_module(net) for net in initial]
        self.velocity = [np.zeros_like(p) for p in self.params]
        self.transposed = [self.net.transpose(p) for p in self.params]

    def start(self, batches: list[tuple[np.ndarray, AugmentParams, np.ndarray]], lr: float,
              dropout_seeds: list[int]) -> kernels.PendingStep:
        sch = self.schedule
        # Augmentation runs inside the kernel threads, from the uint8 lines.
        work = [kernels.Batch(labels=y, lines=lines, aug=aug.packed(), noise_seed=aug.noise_seed)
                for lines, aug, y in batches]
        return self.net.sgd_step(self.params, self.velocity, self.transposed, work, sch.dropout, dropout_seeds, lr,
                                 sch.momentum, sch.weight_decay, sch.nesterov, self.threads)

    def modules(self) -> list[LineNet]:
        return [self.net.to_module(p, build(self.model)).eval() for p in self.params]

    def logits(self, lines: np.ndarray) -> list[np.ndarray]:
        x = lines.astype(np.float32) / 255.0
        return [self.net.forward(p, x, self.threads) for p in self.params]

    def state(self) -> list[tuple[dict[str, torch.Tensor], dict[str, torch.Tensor]]]:
        out = []
        for p, v in zip(self.params, self.velocity):
            weights = self.net.to_module(p, build(self.model)).state_dict()
            momentum = self.net.to_module(v, build(self.model)).state_dict()
            out.append((weights, momentum))
        return out

    def load_state(self, state: list[tuple[dict[str, torch.Tensor], dict[str, torch.Tensor]]]) -> None:
        for i, (weights, momentum) in enumerate(state):
            module = build(self.model)
            module.load_state_dict(weights)
            self.params[i] = self.net.from_module(module)
            module.load_state_dict(momentum)
            self.velocity[i] = self.net.from_module(module)
            self.transposed[i] = self.net.transpose(self.params[i])


class _Done:
    """A step that has already finished (the torch engine runs synchronously)."""

    def __init__(self, value: tuple[list[float], list[int]]):
        self._value = value

    def result(self) -> tuple[list[float], list[int]]:
        return self._value


class _TorchEngine:
    def __init__(self, model: str, initial: list[LineNet], schedule: Schedule, threads: int):
        self.model, self.schedule = model, schedule
        self.nets = initial
        for net in self.nets:
            for module in net.classifier:
                if isinstance(module, torch.nn.Dropout):
                    module.p = schedule.dropout
        self.optimizers = [
            torch.optim.SGD(net.parameters(), lr=schedule.lr, momentum=schedule.momentum,
                            nesterov=schedule.nesterov, weight_decay=schedule.weight_decay)
            for net in self.nets
        ]

    def start(self, batches: list[tuple[np.ndarray, AugmentParams, np.ndarray]], lr: float,
              dropout_seeds: list[int]) -> "_Done":
        losses, correct = [], []
        for net, opt, (lines, aug, y), dseed in zip(self.nets, self.optimizers, batches, dropout_seeds):
            x = apply_augment(lines, aug)
            net.train()
            target = torch.from_numpy(y.astype(np.int64))
            with torch.random.fork_rng(devices=[]):
                torch.manual_seed(dseed)
                logits = net(torch.from_numpy(x).unsqueeze(1))
            loss = F.cross_entropy(logits, target)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            for group in opt.param_groups:
                group["lr"] = lr
            opt.step()
            losses.append(loss.item() * len(y))
            correct.append(int((logits.argmax(1) == target).sum()))
        return _Done((losses, correct))

    def modules(self) -> list[LineNet]:
        out = []
        for net in self.nets:
            copy = build(self.model)
            copy.load_state_dict(net.state_dict())
            out.append(copy.eval())
        return out

    @torch.no_grad()
    def logits(self, lines: np.ndarray) -> list[np.ndarray]:
        x = torch.from_numpy(lines.astype(np.float32) / 255.0).unsqueeze(1)
        out = []
        for net in self.nets:
            net.eval()
            out.append(net(x).numpy())
        return out

    def state(self) -> list[tuple[dict[str, torch.Tensor], dict[str, torch.Tensor]]]:
        out = []
        for net, opt in zip(self.nets, self.optimizers):
            names = dict(net.named_parameters())
            momentum = {}
            for key, param in names.items():
                buf = opt.state.get(param, {}).get("momentum_buffer")
                momentum[key] = buf.clone() if buf is not None else torch.zeros_like(param)
            out.append(({k: v.clone() for k, v in net.state_dict().items()}, momentum))
        return out

    def load_state(self, state: list[tuple[dict[str, torch.Tensor], dict[str, torch.Tensor]]]) -> None:
        for net, opt, (weights, momentum) in zip(self.nets, self.optimizers, state):
            net.load_state_dict(weights)
            for key, param in net.named_parameters():
                opt.state[param]["momentum_buffer"] = momentum[key].clone()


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
    return {
        "name": dataset.name,
        "split": "training",
        "rows": len(split),
        "states": split.counts(),
        "sources": [
            {k: src[k] for k in ("path", "name", "kind", "sha256", "rows") if k in src}
            | {k: v for k, v in src.items() if k in ("acquisition_ms", "imitation_phase")}
            for src in dataset.sources
        ],
        "skipped_files": [p.to_json() for p in dataset.skipped],
    }


class Trainer:
    """Trains ``config.seeds`` copies of ``config.model`` on a dataset's training split.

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
        self.backend = resolve_backend(config.backend)
        self.threads = config.threads or os.cpu_count() or 1
        initial = [build(config.model, seed) for seed in config.seeds]
        self.revived: dict[str, dict[str, int]] = {}
        if config.init == "revive" and not (resume and (self.out / CHECKPOINT).is_file()):
            for seed, net in zip(config.seeds, initial):
                self.revived[str(seed)] = revive_dead_units(net, self.split.lines, seed)
        engine_cls = _FusedEngine if self.backend == "fused" else _TorchEngine
        self.engine = engine_cls(config.model, initial, config.schedule, self.threads)
        self.rngs = [np.random.Generator(np.random.PCG64(seed)) for seed in config.seeds]
        self.history: list[dict[str, Any]] = []
        self.start_epoch = 0
        self.already_complete = False
        self._prepare_directory(resume)

    # -- run directory -------------------------------------------------------

    def _meta(self, status: str, extra: dict[str, Any] | None = None) -> dict[str, Any]:
        meta = {
            "format": RUN_FORMAT,
            "tinydrive_version": __version__,
            "torch_version": torch.__version__,
            "model": self.config.model,
            "seeds": list(self.config.seeds),
            "classes": list(STATES),
            "config": self.config.to_json(),
            "engine": self.backend,
            "threads": self.threads,
            "init_revived_units": self.revived,
            "data": self.data,
            "status": status,
            "epochs_done": len(self.history),
            "history": self.history,
            "weights": {str(s): weights_name(s) for s in self.config.seeds} if status == "complete" else {},
        }
        meta.update(extra or {})
        return meta

    def _prepare_directory(self, resume: bool) -> None:
        run_json = self.out / RUN_JSON
        if run_json.exists():
            if not resume:
                status = json.loads(run_json.read_text()).get("status", "?")
                raise RunError(f"{self.out}: already holds a run (status {status!r}); pass --resume to continue "
                               "it, or choose another --out")
            self._resume(load_run(self.out))
            return
        if resume:
            raise RunError(f"{self.out}: no run to resume (no {RUN_JSON})")
        self.out.mkdir(parents=True, exist_ok=True)
        save_numpy_atomic(self.out / TRAIN_ROWS, {"row_hashes": row_hashes(self.split.lines)},
                          {"rows": str(len(self.split))})
        write_json_atomic(run_json, self._meta("running"))

    def _resume(self, run: Run) -> None:
        stored = run.meta
        mine = json.loads(json.dumps(self.config.to_json()))  # tuples as JSON lists, like the stored run
        for key in ("model", "seeds", "schedule", "augment", "init"):
            if stored["config"].get(key, "torch" if key == "init" else None) != mine[key]:
                raise RunError(f"{self.out}: cannot resume: {key} differs from the stored run "
                               f"({stored['config'].get(key)} vs {mine[key]})")
        old = [s["sha256"] for s in stored["data"]["sources"]]
        new = [s["sha256"] for s in self.data["sources"]]
        if old != new:
            raise RunError(f"{self.out}: cannot resume: the data differs from the stored run's "
                           f"({', '.join(s['path'] for s in stored['data']['sources'])})")
        self.history = list(stored.get("history", []))
        if stored.get("status") == "complete":
            self.start_epoch = self.config.schedule.epochs
            self.already_complete = True
            return
        checkpoint = self.out / CHECKPOINT
        if not checkpoint.is_file():
            self.history = []  # interrupted before the first epoch ended: start over
            return
        with safe_open(str(checkpoint), framework="pt") as fh:
            meta = fh.metadata()
            state = []
            for seed in self.config.seeds:
                weights = {k.split("/", 2)[2]: fh.get_tensor(k) for k in fh.keys() if k.startswith(f"seed{seed}/w/")}
                momentum = {k.split("/", 2)[2]: fh.get_tensor(k) for k in fh.keys()
                            if k.startswith(f"seed{seed}/m/")}
                state.append((weights, momentum))
        self.engine.load_state(state)
        self.revived = stored.get("init_revived_units", {})
        rng_states = json.loads(meta["rng_states"])
        for rng, st in zip(self.rngs, rng_states):
            rng.bit_generator.state = st
        self.start_epoch = int(meta["epoch"])
        self.history = self.history[: self.start_epoch]

    def _checkpoint(self, epoch: int) -> None:
        tensors: dict[str, np.ndarray] = {}
        for seed, (weights, momentum) in zip(self.config.seeds, self.engine.state()):
            tensors.update({f"seed{seed}/w/{k}": v.numpy() for k, v in weights.items()})
            tensors.update({f"seed{seed}/m/{k}": v.numpy() for k, v in momentum.items()})
        meta = {"epoch": str(epoch), "rng_states": json.dumps([r.bit_generator.state for r in self.rngs])}
        save_numpy_atomic(self.out / CHECKPOINT, tensors, meta)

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
                    aug, y = draw_augment(states[perm], rng, self.config.augment)
                    noise_seeds = rng.integers(0, 2**63, size=steps)
                    dropout_seeds = rng.integers(0, 2**62, size=steps)
                    plans.append((np.ascontiguousarray(lines[perm]), aug, y, noise_seeds, dropout_seeds))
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
                self._checkpoint(epoch + 1)
                write_json_atomic(self.out / RUN_JSON, self._meta("running"))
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
        write_json_atomic(self.out / RUN_JSON, self._meta("complete", {"metrics": metrics}))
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
