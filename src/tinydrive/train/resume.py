"""The configuration ``tinydrive train`` trains with: a new one from the options, or the one a run stored.

On ``--resume`` the run's ``run.json`` fixes the network, seeds, schedule, augmentation and
initialisation; an option that would change them is refused by name rather than ignored.
Only the engine (how, not what, is computed) may be chosen again.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Callable

from tinydrive.errors import ConfigError, printable
from tinydrive.train.augment import AugmentConfig
from tinydrive.train.run import load_run
from tinydrive.train.schedule import preset
from tinydrive.train.trainer import TrainConfig
from tinydrive.validate import refuse_on_resume

if TYPE_CHECKING:
    from tinydrive.data import Dataset, LoadConfig

#: The option that sets each field a resumed run takes from its run.json.
STORED_OPTIONS = {"model": "--model", "seeds": "--seeds", "schedule": "--schedule", "epochs": "--epochs",
                  "lr": "--lr", "batch_size": "--batch-size", "no_augment": "--no-augment", "init": "--init",
                  "augment_preset": "--augment-preset", "augment": "--augment"}


@dataclass(frozen=True)
class TrainOptions:
    """What the command line asked of a training; None (or False) where it asked nothing."""

    model: str | None = None
    seeds: tuple[int, ...] | None = None
    schedule: str | None = None
    epochs: int | None = None
    lr: float | None = None
    batch_size: int | None = None
    no_augment: bool = False
    #: An :meth:`AugmentConfig.preset` name, then ``FIELD=VALUE`` changes (:meth:`AugmentConfig.with_changes`).
    augment_preset: str | None = None
    augment: tuple[str, ...] | None = None
    init: str | None = None
    engine: str = "auto"
    threads: int = 0
    allow_missing_states: bool = False

    def new_config(self) -> TrainConfig:
        """The configuration of a new run: the options over the defaults (vnn4, seeds 0,1,2, fast, revive)."""
        return TrainConfig(model=self.model or "vnn4", seeds=self.seeds or (0, 1, 2),
                           schedule=preset(self.schedule or "fast", epochs=self.epochs, lr=self.lr,
                                           batch_size=self.batch_size),
                           augment=self.augment_config(), backend=self.engine,
                           threads=self.threads, init=self.init or "revive",
                           allow_missing_states=self.allow_missing_states)

    def augment_config(self) -> AugmentConfig:
        """The augmentation asked for: the preset (default ``default``), the changes, off with ``no_augment``.

        Raises:
            ConfigError: an unknown preset or a bad change (named).
        """
        config = AugmentConfig.preset(self.augment_preset or "default").with_changes(list(self.augment or ()))
        if self.no_augment:
            from dataclasses import replace

            config = replace(config, enabled=False)
        return config


@dataclass(frozen=True)
class TrainSetup:
    """What a training starts from: its configuration and, for a resumed run, its stored data."""

    config: TrainConfig
    #: The resumed run's data sources (None for a new run: the caller gives the data).
    stored_data: list[Path] | None = None
    #: Whether sets lacking states are let through (asked now, or stored in the resumed run).
    allow_missing_states: bool = False
    #: The resumed run's simulated sources and how they were mixed in (``{"paths", "fraction", "seed"}``),
    #: None for a run without ``--sim-mix``.
    stored_sim_mix: dict | None = None


def train_setup(options: TrainOptions, out: str | Path | None = None, resume: bool = False) -> TrainSetup:
    """The configuration to train into ``out`` with: :meth:`TrainOptions.new_config`, or with ``resume``
    the one stored in ``out/run.json`` (the engine replaced when one is asked for).

    A ``resume`` into a folder without a run.json starts a new run from the options.

    Raises:
        ConfigError: ``resume`` without ``out``, or with options the stored run fixes (named).
        RunError: ``out/run.json`` is unreadable or its configuration invalid (file and field named).
    """
    if resume and out is None:
        raise ConfigError("--resume needs --out RUN")
    if not (resume and (Path(out) / "run.json").is_file()):
        return TrainSetup(options.new_config(), None, options.allow_missing_states)
    given = {name: getattr(options, name) for name in STORED_OPTIONS}
    refuse_on_resume({**given, "no_augment": options.no_augment or None}, STORED_OPTIONS, out,
                     "train into a new --out")
    stored = load_run(out).meta
    config = TrainConfig.from_json(stored["config"], printable(str(Path(out) / "run.json")))
    if options.engine != "auto":
        config.backend = options.engine
    sources = stored["data"]["sources"]
    return TrainSetup(config, [Path(s["path"]) for s in sources if "sim_mix" not in s],
                      options.allow_missing_states or config.allow_missing_states, stored_sim_mix(stored))


def stored_sim_mix(meta: dict) -> dict | None:
    """How a run's training data had simulated rows mixed in: ``{"paths", "fraction", "seed"}`` from its
    run.json ``meta`` (the sources :func:`tinydrive.data.mix` marked), None for a run without ``--sim-mix``."""
    mixed = [s for s in meta["data"]["sources"] if "sim_mix" in s]
    if not mixed:
        return None
    return {"paths": [Path(s["path"]) for s in mixed], "fraction": mixed[0]["sim_mix"]["fraction"],
            "seed": mixed[0]["sim_mix"]["seed"]}


def training_data(setup: TrainSetup, data: list[Path], load: "LoadConfig",
                  default_sets: Callable[[bool], list[Path]], sim: bool = False, sim_mix: float | None = None,
                  resume: bool = False) -> "Dataset":
    """The dataset a training reads: ``data``, else the resumed run's sources, else ``default_sets(sim)``;
    with ``sim_mix`` (or a resumed run that had it) simulated rows from ``default_sets(True)`` mixed in
    (:func:`tinydrive.data.mix`, the same rows again on resume).

    Raises:
        ConfigError: ``sim_mix`` with ``sim``, or on a resume whose run was mixed otherwise (or not at all).
        DatasetError: as :func:`tinydrive.data.load_combined`.
    """
    from tinydrive.data import load_combined, mix

    dataset = load_combined(data or setup.stored_data or default_sets(sim), load)
    stored = setup.stored_sim_mix
    if stored is not None:
        if sim_mix is not None and sim_mix != stored["fraction"]:
            raise ConfigError(f"--sim-mix {sim_mix}: the run was trained with --sim-mix {stored['fraction']}; "
                              "train into a new --out")
        return mix(dataset, load_combined(stored["paths"], load), stored["fraction"], stored["seed"])
    if sim_mix is None:
        return dataset
    if sim:
        raise ConfigError("--sim-mix mixes simulated rows into real data: use it with --data, not --sim")
    if resume and setup.stored_data:
        raise ConfigError(f"--sim-mix {sim_mix}: the run was trained without it; train into a new --out")
    return mix(dataset, load_combined(default_sets(True), load), sim_mix)


def default_run_dir(model: str) -> Path:
    """Where a training without ``--out`` goes: ``runs/<model>-<date>-<time>`` (local time, to the second)."""
    import time

    return Path("runs") / f"{model}-{time.strftime('%Y%m%d-%H%M%S')}"


__all__ = ["STORED_OPTIONS", "TrainOptions", "TrainSetup", "default_run_dir", "stored_sim_mix", "train_setup",
           "training_data"]
