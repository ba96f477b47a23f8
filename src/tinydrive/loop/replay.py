"""The closed loop replayed on the published recordings (the paper's Fig. 3A on real data).

The authors published the sets their loop grew: Dset-2.0, then Dset-2.0+I1,
+I2 and +I3 (the samples collected in the +25 %, +50 % and +100 % phases
added). Replaying trains every network from scratch on each of the four, with
the same trainer and defaults as everywhere else, and evaluates on the
published Dset-2.0, 1.5 and 1.0 test splits, twice: on the whole split, and
deduplicated (the test rows whose exact line occurs in that training set
dropped: the I-sets hold 1065 Dset-2.0 test rows, see the data README).

``base="Dset-1.0"`` follows the paper's text instead of the published files:
the samples collected in each phase (an I-set's rows that are not Dset-2.0
training rows: 1756 / 3468 / 6934) are merged into the Dset-1.0 training set
("Dset-1.0+I1", ...), and the first point is Dset-1.0 alone.

The run directory::

    OUT/
      replay.json               configuration, per training set and network the
                                accuracies (all rows and deduplicated), seconds
      runs/TRAIN-SET/MODEL/     an ordinary training run (``tinydrive eval`` reads it)

Training resumes: a finished run is loaded, an interrupted one continues from
its checkpoint.
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Callable

import numpy as np

from tinydrive.data import load_dataset
from tinydrive.data.dataset import Dataset, combine, row_hashes
from tinydrive.data.published import published_set
from tinydrive.errors import ConfigError, RunError, printable
from tinydrive.nets.models import MODEL_NAMES, architecture
from tinydrive.storage import RunFolder, claim_folder, open_run_folder, read_format_json, write_json
from tinydrive.train import AugmentConfig, Schedule, TrainConfig, Trainer, load_run
from tinydrive.train.evaluate import evaluate_split, seed_summary
from tinydrive.validate import check_int, check_seeds

REPLAY_FORMAT = "tinydrive-replay/1"
REPLAY_JSON = "replay.json"
#: A replay's run folder, as :func:`tinydrive.storage.open_run_folder` opens it.
REPLAY_RUN = RunFolder(REPLAY_JSON, REPLAY_FORMAT, "replay")
#: The published training sets of the loop, in phase order (the data README).
REPLAY_TRAIN_SETS = ("Dset-2.0", "Dset-2.0+I1", "Dset-2.0+I2", "Dset-2.0+I3")
#: The published test splits every run is evaluated on.
REPLAY_TEST_SETS = ("Dset-2.0", "Dset-1.5", "Dset-1.0")
#: What the phase sets are built on: the published files as they are, or the paper's text (merged into Dset-1.0).
REPLAY_BASES = ("Dset-2.0", "Dset-1.0")
#: The paper's point names for the four training sets (Fig. 3A's x-axis).
PHASE_OF = {"Dset-2.0": "Dset-2.0", "Dset-2.0+I1": "+25%", "Dset-2.0+I2": "+50%", "Dset-2.0+I3": "+100%"}


@dataclass(frozen=True)
class ReplayConfig:
    """What the replay trains.

    Attributes:
        models: the networks trained on every set.
        seeds: one student per seed.
        augment: line-scan augmentation (the default training's).
        epochs: override the default schedule's epochs (None keeps it).
        train_sets, test_sets: published set names.
        base: ``"Dset-2.0"`` (train on the published sets as they are) or ``"Dset-1.0"``
            (each phase's collected rows merged into Dset-1.0's training set, as the paper says).
    """

    models: tuple[str, ...] = MODEL_NAMES
    seeds: tuple[int, ...] = (0, 1, 2)
    augment: bool = True
    epochs: int | None = None
    train_sets: tuple[str, ...] = REPLAY_TRAIN_SETS
    test_sets: tuple[str, ...] = REPLAY_TEST_SETS
    base: str = "Dset-2.0"

    def __post_init__(self) -> None:
        if self.base not in REPLAY_BASES:
            raise ConfigError(f"base {self.base!r}: expected one of {', '.join(REPLAY_BASES)}")
        for name in self.models:
            architecture(name)
        if not self.models:
            raise ConfigError("models: expected at least one network")
        check_seeds(self.seeds)
        if self.epochs is not None:
            check_int(self.epochs, "epochs", 1, 100_000)
        if not self.train_sets or not self.test_sets:
            raise ConfigError("train_sets and test_sets: expected at least one set each")

    def to_json(self) -> dict[str, Any]:
        """Return the configuration as JSON-ready data."""
        return json.loads(json.dumps(asdict(self)))


def _training_set(name: str, base: str, paths: dict[str, Path]) -> tuple[str, Dataset]:
    """Return the label and the data of one replay training set (see the module docstring)."""
    if base == "Dset-2.0":
        return name, load_dataset(paths[name])
    label = name.replace("Dset-2.0", "Dset-1.0", 1)
    initial = load_dataset(paths["Dset-1.0"])
    if name == "Dset-2.0":
        return label, initial
    grown = load_dataset(paths[name])
    rows = grown.split("training")
    collected = ~np.isin(row_hashes(rows.lines), row_hashes(load_dataset(paths["Dset-2.0"]).split("training").lines))
    part = Dataset(f"{name} collected", {"training": rows.select(collected)},
                   [{**source, "collected_rows": int(collected.sum())} for source in grown.sources])
    return label, combine([initial, part], label)


def replay(data: str | Path, out: str | Path, config: ReplayConfig | None = None, progress: bool = True,
           on_stage: Callable[[str], None] | None = None) -> dict[str, Any]:
    """Train on each published phase set and evaluate on the published tests; return (and write) ``replay.json``.

    Args:
        data: the folder holding the published sets (folders or ``.tar.gz``).
        out: the replay's run directory (new, or one this function wrote with the same configuration).

    Raises:
        DatasetError: a published set is missing or damaged (named).
        RunError: ``out`` holds something else, or a replay with another configuration.
    """
    config = config or ReplayConfig()
    on_stage = on_stage or (lambda text: None)
    out = Path(out)
    # every set found before anything is written
    needed = (*config.train_sets, *config.test_sets) + (("Dset-1.0", "Dset-2.0") if config.base == "Dset-1.0" else ())
    paths = {name: published_set(name, data) for name in needed}
    with claim_folder(out):
        manifest_path = out / REPLAY_JSON
        # the folder of the published sets may move: the sets' names and the configuration decide the results
        manifest, _resumed = open_run_folder(out, REPLAY_RUN, {"config": config.to_json()}, read=read_replay,
                                             initial={"data": str(data), "runs": {}, "tests": {}})
        tests: dict[str, Dataset] = {name: load_dataset(paths[name]) for name in config.test_sets}
        manifest["tests"] = {name: len(ds.split("test")) for name, ds in tests.items()}
        schedule = Schedule() if config.epochs is None else Schedule(epochs=config.epochs)
        for published_name in config.train_sets:
            train_name, dataset = _training_set(published_name, config.base, paths)
            for model in config.models:
                key = f"{train_name}/{model}"
                if manifest["runs"].get(key, {}).get("status") == "complete":
                    continue
                run_dir = out / "runs" / train_name / model
                on_stage(f"{train_name}: training {model} x {len(config.seeds)} seeds on "
                         f"{len(dataset.split('training'))} lines")
                start = time.perf_counter()
                if (run_dir / "run.json").is_file() and load_run(run_dir).complete:
                    run = load_run(run_dir)
                else:
                    train_config = TrainConfig(model=model, seeds=config.seeds, schedule=schedule,
                                               augment=AugmentConfig.preset("line" if config.augment else "none"))
                    run = Trainer(train_config, dataset, run_dir, resume=(run_dir / "run.json").is_file(),
                                  progress=progress).fit()
                seconds = time.perf_counter() - start
                models = run.load_models()
                hashes = run.train_row_hashes()
                accuracy: dict[str, Any] = {}
                for test_name, test in tests.items():
                    split = test.split("test")
                    whole = evaluate_split(models, split, test_name, test_name, "test")
                    deduped = evaluate_split(models, split, test_name, test_name, "test", hashes)
                    accuracy[test_name] = {"all": {**seed_summary(whole.accuracy), "n": whole.n},
                                           "dedupe": {**seed_summary(deduped.accuracy), "n": deduped.n,
                                                      "dropped": deduped.dropped}}
                manifest["runs"][key] = {"train_set": train_name,
                                         "phase": config.base if published_name == "Dset-2.0"
                                         else PHASE_OF.get(published_name, published_name),
                                         "model": model, "run": str(run_dir.relative_to(out)),
                                         "training_rows": len(dataset.split("training")),
                                         "seconds": seconds, "accuracy": accuracy, "status": "complete"}
                write_json(manifest_path, manifest)
                line = ", ".join(f"{t} {100 * a['all']['mean']:.1f} (dedupe {100 * a['dedupe']['mean']:.1f})"
                                 for t, a in accuracy.items())
                on_stage(f"{train_name}: {model} in {seconds:.0f} s: {line}")
        return manifest


def read_replay(out: str | Path) -> dict[str, Any]:
    """Return the checked ``replay.json`` of a replay directory.

    Raises:
        RunError: missing, not JSON, or not a replay (named).
    """
    path = Path(out) / REPLAY_JSON
    where = printable(str(path))
    manifest = read_format_json(path, REPLAY_FORMAT, f"{printable(str(out))}: no {REPLAY_JSON}; not a directory "
                                "written by `tinydrive loop replay`")
    for field in ("config", "runs"):
        if not isinstance(manifest.get(field), dict):
            raise RunError(f"{where}: field {field!r} missing or not an object")
    return manifest


def replay_table(manifest: dict[str, Any]) -> str:
    """Return the replay as a Markdown table: a row per network and training set, a column per test (all / dedupe)."""
    tests = list(manifest["config"]["test_sets"])
    head = ["network", "trained on", "rows"] + [f"{t} test" for t in tests] + [f"{t} dedupe" for t in tests]
    rows = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for model in manifest["config"]["models"]:
        for published_name in manifest["config"]["train_sets"]:
            train_name = published_name
            if manifest["config"].get("base") == "Dset-1.0":
                train_name = published_name.replace("Dset-2.0", "Dset-1.0", 1)
            rec = manifest["runs"].get(f"{train_name}/{model}")
            if rec is None:
                continue
            acc = rec["accuracy"]
            cells = [model, f"{train_name} ({rec['phase']})", str(rec["training_rows"])]
            cells += [f"{100 * acc[t]['all']['mean']:.1f} ± {100 * acc[t]['all']['std']:.1f}" for t in tests]
            cells += [f"{100 * acc[t]['dedupe']['mean']:.1f} ± {100 * acc[t]['dedupe']['std']:.1f} "
                      f"(n={acc[t]['dedupe']['n']})" for t in tests]
            rows.append("| " + " | ".join(cells) + " |")
    return "\n".join(rows)


__all__ = ["PHASE_OF", "REPLAY_BASES", "REPLAY_TEST_SETS", "REPLAY_TRAIN_SETS", "ReplayConfig", "read_replay", "replay",
           "replay_table"]
