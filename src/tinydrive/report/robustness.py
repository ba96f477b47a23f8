"""Robustness to another car: the cross-domain protocol of ``tinydrive robustness``.

A team's car sees the track through another camera; three measurements say how a training recipe
(a run's network, seeds, schedule and augmentation) will fare there, none of which trains or selects
on what it scores:

1. **Leave-one-set-out** on the published recordings (Dset-2.0, 1.5 and 1.0: three exposures, the
   closest thing to three cameras we have). The recipe is trained again on each pair, scored on the
   third, and on each set alone, scored on the other two; every fold also scores its own sets. A run
   trained with ``--sim-mix`` is part of its recipe: each fold mixes the same share of the same
   simulated sources into its real rows (:func:`tinydrive.data.mix`, the run's seed).
2. **Synthetic camera shifts** (:mod:`tinydrive.data.shifts`): the run's own models on shifted lines,
   one axis at a time over five severities, scored as the corruption benchmarks do (the mean over
   severities per axis), with the curves as PNG.
3. **Simulated cars** (:func:`tinydrive.car.generate.other_car_sets`, generated once and cached; left
   out with ``--no-sim-cars``): test sets from cars whose mounting, lens or sensor lie outside the
   simulator's training ranges.

Two modes (``RobustnessConfig.split``):

- ``test`` (report): folds train on the full training splits and score the test splits; the shifts
  and the in-domain figures use the test splits.
- ``validation`` (selection, how settings are chosen): each set's training split is cut in two, the
  last ``validation_fraction`` of every state's stream (by frame number: the streams are continuous, so
  the tail is the least like the rest) held out. Folds train on the first part; a fold's own sets are
  scored on their held-out part, the left-out sets on their whole training split. No published test
  row is read.

Layout of ``--out`` (when given)::

    robustness.json   the report (:func:`robustness`' return value)
    shifts.png        accuracy against severity, one panel per axis, one curve per run
    folds/            the folds' training runs (and their int8 twins for an int8 run), reused on rerun
"""

from __future__ import annotations

import functools
import json
import math
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np

from tinydrive.data.dataset import Dataset, Split, mix
from tinydrive.data.shifts import SEVERITIES, SHIFT_AXES, shift_lines
from tinydrive.errors import ConfigError, DatasetError
from tinydrive.progress import ProgressCallback
from tinydrive.train.evaluate import Predictor, seed_summary
from tinydrive.train.resume import stored_sim_mix
from tinydrive.train.run import chance_notes

#: The modes of :class:`RobustnessConfig`.
MODES = ("test", "validation")


@dataclass
class RobustnessConfig:
    """What ``tinydrive robustness`` measures.

    Attributes:
        split: ``test`` (report on the published test splits) or ``validation`` (selection: held-out
            tails of the training splits only; see the module docstring).
        validation_fraction: the share of each state's stream held out in ``validation`` mode.
        loso: train and score the leave-one-set-out folds.
        singles: also the one-set folds (each set alone, scored on the others).
        shifts: score the synthetic camera shifts.
        axes: which shift axes (default all of :data:`tinydrive.data.shifts.SHIFT_AXES`).
        sim_cars: score the simulated other cars.
        shift_seed: seed of the shifts' random parts (noise).
    """

    split: str = "test"
    validation_fraction: float = 0.2
    loso: bool = True
    singles: bool = True
    shifts: bool = True
    axes: tuple[str, ...] = tuple(SHIFT_AXES)
    sim_cars: bool = True
    shift_seed: int = 0

    def __post_init__(self) -> None:
        if self.split not in MODES:
            raise ConfigError(f"robustness split {self.split!r}: expected one of {', '.join(MODES)}")
        if not 0.05 <= self.validation_fraction <= 0.5:
            raise ConfigError(f"validation_fraction = {self.validation_fraction}: expected 0.05..0.5")
        self.axes = tuple(self.axes)
        unknown = [a for a in self.axes if a not in SHIFT_AXES]
        if unknown:
            raise ConfigError(f"shift axis {unknown[0]!r}: expected one of {', '.join(SHIFT_AXES)}")


def carve_validation(split: Split, fraction: float) -> tuple[Split, Split]:
    """Cut a training split in two: the last ``fraction`` of every state's frames (by frame number)
    held out. Returns (the rest, the held-out tail)."""
    held = np.zeros(len(split), dtype=bool)
    for state in np.unique(split.states):
        index = np.flatnonzero(split.states == state)
        index = index[np.argsort(split.frames[index], kind="stable")]
        held[index[int(math.floor(len(index) * (1.0 - fraction))):]] = True
    return split.select(~held), split.select(held)


@dataclass
class Sets:
    """The published sets as a fold sees them: what it may train on, and what scores each set."""

    names: list[str]
    train: dict[str, Split]
    own: dict[str, Split]  # scores a set the fold trained on
    other: dict[str, Split]  # scores a set the fold left out
    sources: dict[str, dict[str, Any]] = field(default_factory=dict)

    @classmethod
    def of(cls, datasets: list[Dataset], config: RobustnessConfig) -> "Sets":
        """Arrange loaded datasets for ``config``'s mode (names must differ)."""
        names = [d.name for d in datasets]
        if len(set(names)) != len(names):
            raise ConfigError(f"robustness: two datasets are named alike ({', '.join(names)}); pass each set once")
        train, own, other, sources = {}, {}, {}, {}
        for d in datasets:
            sources[d.name] = d.sources[0] if d.sources else {"name": d.name}
            whole = d.split("training")
            if config.split == "validation":
                train[d.name], own[d.name] = carve_validation(whole, config.validation_fraction)
                other[d.name] = whole
            else:
                train[d.name] = whole
                own[d.name] = other[d.name] = d.split("test")
        return cls(names, train, own, other, sources)

    def dataset(self, names: tuple[str, ...]) -> Dataset:
        """The training data of a fold: the named sets' training parts, combined."""
        part = Split.concatenate([self.train[n] for n in names])
        label = "+".join(names)
        sources = [{**self.sources[n], "name": n} for n in names]
        return Dataset(label, {"training": part}, sources=sources)


def folds(names: list[str], singles: bool = True) -> list[tuple[str, ...]]:
    """The leave-one-set-out folds: every set but one (scored on that one), then each set alone."""
    out = [tuple(n for n in names if n != left) for left in names] if len(names) > 2 else []
    if singles:
        out += [(n,) for n in names]
    return out


def _accuracy(models: dict[int, Predictor], lines: np.ndarray, states: np.ndarray) -> list[float]:
    return [float((model.predict(lines) == states).mean()) for model in models.values()]


def score_sets(models: dict[int, Predictor], sets: Sets, trained_on: tuple[str, ...]) -> dict[str, Any]:
    """Per set: the seeds' accuracy (mean, std, per seed) and whether the fold trained on it."""
    out = {}
    for name in sets.names:
        mine = name in trained_on
        split = sets.own[name] if mine else sets.other[name]
        out[name] = {"in_domain": mine, "n": len(split), **seed_summary(_accuracy(models, split.lines, split.states))}
    return out


def shift_curves(models: dict[int, Predictor], split: Split, axes: tuple[str, ...], seed: int = 0,
                 on_progress: ProgressCallback | None = None) -> dict[str, Any]:
    """The models on ``split`` shifted along each axis at every severity.

    Returns ``{"clean": summary, "axes": {axis: {"parameters", "severities": [summary x5], "mean":
    summary over the per-seed means over severities}}}`` (summaries as :func:`seed_summary`).
    """
    clean = _accuracy(models, split.lines, split.states)
    out: dict[str, Any] = {"n": len(split), "clean": seed_summary(clean), "axes": {}}
    total, done = len(axes) * len(SEVERITIES), 0
    for axis in axes:
        per_severity = []
        for severity in SEVERITIES:
            lines = shift_lines(split.lines, axis, severity, seed)
            per_severity.append(_accuracy(models, lines, split.states))
            done += 1
            if on_progress:
                on_progress("shifts", done, total)
        by_seed = np.mean(np.asarray(per_severity), axis=0)  # per seed, the mean over severities
        out["axes"][axis] = {"models": SHIFT_AXES[axis].models, "parameters": list(SHIFT_AXES[axis].parameters),
                             "severities": [seed_summary(v) for v in per_severity],
                             "mean": seed_summary(list(by_seed))}
    return out


def robustness(run_path: str | Path, datasets: list[Dataset], config: RobustnessConfig | None = None,
               out: str | Path | None = None, sim_cars: list[tuple[str, Dataset]] | None = None,
               on_progress: ProgressCallback | None = None) -> dict[str, Any]:
    """Measure a run (float or int8) and its training recipe across domains; see the module docstring.

    Args:
        run_path: a training run or a quantized run.
        datasets: the published sets (or any labelled sets in the layout), each with training and, in
            ``test`` mode, test splits.
        out: where the folds' runs, robustness.json and shifts.png go (None: a temporary folder, and
            nothing is kept).
        sim_cars: (name, dataset) test sets of simulated other cars, scored on their test split.

    Returns:
        ``{"run", "model", "seeds", "int8", "split", "recipe", "own": {set: ...}, "folds": [{"train",
        "scores"}], "shifts": ..., "sim_cars": {...}, "seeds_at_chance": {"this run" or a fold's folder:
        {seed: ...}}}`` (the last as :meth:`tinydrive.train.run.Run.seeds_at_chance`, empty when every seed
        of every run learned).

    Raises:
        RunError: the run is incomplete or damaged; ConfigError: bad configuration;
        DatasetError: a set lacks a split the mode needs.
    """
    import tempfile

    from tinydrive.quant.quantize import QuantConfig
    from tinydrive.quant.store import QuantRun, load_any_run, load_quant_run, quantize_run
    from tinydrive.train import load_run, train
    from tinydrive.train.trainer import TrainConfig

    config = config or RobustnessConfig()
    run = load_any_run(run_path)
    float_run = run.float_run() if isinstance(run, QuantRun) else run
    recipe = TrainConfig.from_json(float_run.meta["config"], where=f"{float_run.path}/run.json")
    quant = None
    if isinstance(run, QuantRun):
        cal = run.meta["calibration"]
        quant = QuantConfig(scheme=run.scheme, calibration=cal["method"], percentile=cal["percentile"])
    sim_mix = stored_sim_mix(float_run.meta)

    @functools.cache
    def simulated() -> Dataset:  # the run's simulated sources, loaded by the first fold that mixes them
        return _load_simulated(sim_mix, float_run.path)

    sets = Sets.of(datasets, config)
    temporary = tempfile.TemporaryDirectory(prefix="tinydrive-robustness-") if out is None else None
    base = Path(temporary.name if temporary else out)
    base.mkdir(parents=True, exist_ok=True)

    chance: dict[str, dict[str, Any]] = {}  # the runs (this one, the folds) with seeds that ended at chance

    def note_chance(label: str, of: Any) -> None:
        if found := of.seeds_at_chance():
            chance[label] = {str(seed): entry for seed, entry in found.items()}

    def trained(names: tuple[str, ...]) -> dict[int, Predictor]:
        data = sets.dataset(names)
        label = config.split + "-" + "+".join(names)
        if sim_mix is not None:
            data = mix(data, simulated(), sim_mix["fraction"], sim_mix["seed"])
            label += f"+sim{round(100 * sim_mix['fraction'])}%"
        folder = base / "folds" / label
        runs = folder / "float"
        if not (runs / "run.json").is_file() or load_run(runs).meta.get("status") != "complete":
            train(recipe, data, runs, resume=(runs / "run.json").is_file(), progress=on_progress is not None)
        fold_run = load_run(runs)
        note_chance(label, fold_run)
        if quant is None:
            return fold_run.load_models()
        int8 = folder / f"int8-{quant.scheme}"
        if not (int8 / "quant.json").is_file():
            quantize_run(fold_run, data, quant, int8)
        return load_quant_run(int8).load_models()

    try:
        report: dict[str, Any] = {
            "run": str(run.path), "model": run.model, "seeds": list(run.seeds),
            "int8": None if quant is None else asdict(quant), "split": config.split,
            "config": {**asdict(config), "axes": list(config.axes)}, "recipe": recipe.to_json(),
            "sim_mix": None if sim_mix is None else {**sim_mix, "paths": [str(p) for p in sim_mix["paths"]]},
            "sets": {n: {"training_rows": len(sets.train[n]), "own_rows": len(sets.own[n]),
                         "other_rows": len(sets.other[n])} for n in sets.names}}
        # The run itself: as trained, unless it saw the rows validation mode holds out (then its recipe
        # is trained again on the first part of the sets it trained on; its sources outside ``datasets``
        # are not part of that).
        hashes = {s.get("sha256") for s in float_run.meta["data"]["sources"]}
        trained_on = tuple(n for n in sets.names if sets.sources[n].get("sha256") in hashes)
        retrain = config.split == "validation" and bool(trained_on)
        models = trained(trained_on) if retrain else run.load_models()
        if not retrain:
            note_chance("this run", float_run)
        report["own"] = {"retrained": retrain, "trained_on": list(trained_on),
                         "scores": score_sets(models, sets, trained_on)}
        report["folds"] = []
        if config.loso:
            for fold in folds(sets.names, config.singles):
                report["folds"].append({"train": list(fold), "scores": score_sets(trained(fold), sets, fold)})
        if config.shifts:
            pool = Split.concatenate([sets.own[n] if n in trained_on else sets.other[n] for n in sets.names])
            report["shifts"] = shift_curves(models, pool, config.axes, config.shift_seed, on_progress)
        if sim_cars and config.sim_cars:
            tests = {name: d.split("test") for name, d in sim_cars}
            report["sim_cars"] = {name: {"n": len(t), **seed_summary(_accuracy(models, t.lines, t.states))}
                                  for name, t in tests.items()}
        report["seeds_at_chance"] = chance
        if out is not None:
            (base / "robustness.json").write_text(json.dumps(report, indent=1))
            if config.shifts:
                shift_figure({Path(str(run.path)).name: report}, base / "shifts.png")
        return report
    finally:
        if temporary is not None:
            temporary.cleanup()


def _load_simulated(sim_mix: dict[str, Any], run: Path) -> Dataset:
    """The simulated sources a mixed run was trained with, combined (its folds mix them in again)."""
    from tinydrive.data import load_combined

    try:
        return load_combined(sim_mix["paths"])
    except DatasetError as error:
        raise DatasetError(f"{run}/run.json: the run was trained with --sim-mix {sim_mix['fraction']}, and its "
                           f"folds mix in the same simulated sources, which do not load: {error.message}",
                           error.problems) from error


def robustness_of_runs(runs: list[Path], datasets: list[Dataset], config: RobustnessConfig,
                       out: Path | None = None, sim_cars: list[tuple[str, Dataset]] | None = None,
                       progress: bool = False) -> dict[str, dict[str, Any]]:
    """:func:`robustness` of several runs, labelled by their folder names (their paths where two share a
    name), each in ``out/<label>`` (``out`` itself for one run); with several, their shift curves overlaid in
    ``out/shifts.png``. ``progress``: a progress bar per run."""
    from tinydrive.progress import task_progress

    names = [Path(run).name for run in runs]
    labels = names if len(set(names)) == len(names) else [str(run).strip("/").replace("/", "_") for run in runs]
    reports = {}
    for run, label in zip(runs, labels):
        folder = None if out is None else (Path(out) if len(runs) == 1 else Path(out) / label)
        with task_progress(progress, label) as update:
            reports[label] = robustness(run, datasets, config, folder, sim_cars=sim_cars, on_progress=update)
    if out is not None and len(runs) > 1 and config.shifts:
        shift_figure(reports, Path(out) / "shifts.png")
    return reports


def shift_figure(reports: dict[str, dict[str, Any]], png: str | Path) -> Path:
    """Accuracy against severity (0 = clean), one panel per axis, one curve (mean +- std) per report."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    axes = list(next(iter(reports.values()))["shifts"]["axes"])
    cols = min(3, len(axes))
    rows = math.ceil(len(axes) / cols)
    fig, grid = plt.subplots(rows, cols, figsize=(4 * cols, 3 * rows), squeeze=False, sharey=True)
    for k, axis in enumerate(axes):
        ax = grid[k // cols][k % cols]
        for label, report in reports.items():
            shifts = report["shifts"]
            means = [shifts["clean"]["mean"]] + [s["mean"] for s in shifts["axes"][axis]["severities"]]
            stds = [shifts["clean"]["std"]] + [s["std"] for s in shifts["axes"][axis]["severities"]]
            x = np.arange(len(means))
            m, s = 100 * np.asarray(means), 100 * np.asarray(stds)
            ax.plot(x, m, marker="o", label=f"{label} ({100 * shifts['axes'][axis]['mean']['mean']:.1f} %)")
            ax.fill_between(x, m - s, m + s, alpha=0.2)
        ax.set_title(axis)
        ax.set_xlabel("severity")
        ax.set_xticks(range(len(SEVERITIES) + 1))
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    for k in range(len(axes), rows * cols):
        grid[k // cols][k % cols].axis("off")
    for r in range(rows):
        grid[r][0].set_ylabel("accuracy %")
    fig.tight_layout()
    png = Path(png)
    fig.savefig(png, dpi=110)
    plt.close(fig)
    return png


def _pct(summary: dict[str, Any] | None) -> str:
    if summary is None:
        return "-"
    return f"{100 * summary['mean']:.1f}" + (f" +- {100 * summary['std']:.1f}" if summary["std"] else "")


def render_robustness(report: dict[str, Any]) -> str:
    """The report as one text table per part (accuracy %, mean +- std over seeds; * = a set the fold
    trained on, scored on its held-out rows)."""
    names = list(report["sets"])
    kind = "int8 " + report["int8"]["scheme"] if report["int8"] else "float"
    where = ("published test splits" if report["split"] == "test"
             else "held-out tails of the training splits (selection mode: no test row read)")
    lines = [f"{report['model']} ({kind}) seeds {report['seeds']}  run {report['run']}", f"scored on: {where}"]
    if report.get("sim_mix"):
        lines.append(f"recipe mixes simulated rows: {round(100 * report['sim_mix']['fraction'])} % of every "
                     "fold's training rows")
    for label, seeds in report.get("seeds_at_chance", {}).items():
        lines += [f"{label}: {note}" for note in chance_notes(seeds)]
    lines.append("")
    width = max(16, *(len(n) + 4 for n in names))
    header = f"{'trained on':<28}" + "".join(f"{n:>{width}}" for n in names)
    lines.append(header)

    def row(label: str, scores: dict[str, Any]) -> str:
        cells = "".join(f"{_pct(scores[n]) + ('*' if scores[n]['in_domain'] else ' '):>{width}}" for n in names)
        return f"{label:<28}" + cells

    own = report["own"]
    lines.append(row("this run" + (" (recipe, retrained)" if own["retrained"] else ""), own["scores"]))
    for fold in report["folds"]:
        lines.append(row(" + ".join(fold["train"]), fold["scores"]))
    lines.append("* trained on this set (scored on its " + ("test split)" if report["split"] == "test"
                                                            else "held-out tail)"))
    if "shifts" in report:
        shifts = report["shifts"]
        lines += ["", f"synthetic camera shifts on {shifts['n']} lines (clean {_pct(shifts['clean'])} %): "
                  "mean over severities 1-5, then per severity"]
        for axis, entry in shifts["axes"].items():
            per = "  ".join(f"{100 * s['mean']:5.1f}" for s in entry["severities"])
            lines.append(f"  {axis:<12} {_pct(entry['mean']):>14}   {per}")
    if report.get("sim_cars"):
        lines += ["", "simulated other cars (test split)"]
        for name, entry in report["sim_cars"].items():
            lines.append(f"  {name:<20} {_pct(entry):>14}  (n={entry['n']})")
    return "\n".join(lines)


__all__ = ["MODES", "RobustnessConfig", "Sets", "carve_validation", "folds", "render_robustness", "robustness", "robustness_of_runs",
           "score_sets", "shift_curves", "shift_figure"]
