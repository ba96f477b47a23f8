"""Evaluate trained networks: accuracy per set, per state, confusion, over seeds.

Accuracies are fractions. Over several seeds a figure is given as the mean
and the sample standard deviation (ddof = 1; 0 for a single seed).
``dedupe`` drops the evaluated rows whose exact line occurs in the run's
training data (the published Dset-2.0 test set shares 1129 of its 2567 rows
with Dset-2.0 training), and the result says how many it dropped.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping, Protocol

import numpy as np

from tinydrive.data.dataset import Dataset, Split, row_hashes
from tinydrive.errors import RunError
from tinydrive.states import STATES, confusion_matrix, recall
from tinydrive.train.run import chance_notes


def mean_std(values: list[float]) -> tuple[float, float]:
    """Return the mean and the sample standard deviation (0 for one value) of per-seed figures."""
    arr = np.asarray(values, dtype=np.float64)
    return float(arr.mean()), float(arr.std(ddof=1)) if len(arr) > 1 else 0.0


def seed_summary(values: list[float]) -> dict[str, Any]:
    """Return ``{"mean", "std", "per_seed"}`` of per-seed figures (as :func:`mean_std`)."""
    mean, std = mean_std(values)
    return {"mean": mean, "std": std, "per_seed": [float(v) for v in values]}


class Predictor(Protocol):
    """A trained model that names a state for every line: a float network (:class:`LineNet`) or an
    int8 model (:class:`tinydrive.quant.QuantModel`, through the integer engine)."""

    def predict(self, lines: np.ndarray) -> np.ndarray:
        """Return the state index of every ``(N, 143)`` uint8 line."""


class EvaluatedRun(Protocol):
    """What :func:`evaluate_run` needs of a run: :class:`tinydrive.train.Run` or :class:`tinydrive.quant.QuantRun`."""

    path: Path
    model: str
    seeds: list[int]

    def load_models(self) -> Mapping[int, Predictor]:
        """Return each seed's model."""

    def train_row_hashes(self) -> np.ndarray:
        """Return the hashes of the rows its float models were trained on."""

    def describe(self) -> dict[str, Any]:
        """Return what a report says about its models beyond model and seeds."""


@dataclass
class SetResult:
    """One model family (all seeds) on one dataset split."""

    data: str
    name: str
    split: str
    n: int
    seeds: list[int]
    accuracy: list[float]
    confusion: list[np.ndarray]
    dedupe: bool = False
    dropped: int = 0
    state_counts: dict[str, int] = field(default_factory=dict)

    def per_state(self) -> dict[str, dict[str, Any]]:
        """Return per state: rows, and mean / std / per-seed accuracy (recall)."""
        out = {}
        per_seed = [recall(c) for c in self.confusion]
        for i, state in enumerate(STATES):
            n = int(self.confusion[0][i].sum())
            if n == 0:
                continue
            accs = [r[state] for r in per_seed]
            mean, std = mean_std(accs)
            out[state] = {"n": n, "accuracy_mean": mean, "accuracy_std": std, "accuracy_per_seed": accs}
        return out

    def to_json(self) -> dict[str, Any]:
        """Return the JSON-ready form (the stable shape of ``eval --json`` results)."""
        mean, std = mean_std(self.accuracy)
        return {
            "data": self.data,
            "name": self.name,
            "split": self.split,
            "n": self.n,
            "dedupe": {"used": self.dedupe, "dropped": self.dropped},
            "accuracy_mean": mean,
            "accuracy_std": std,
            "accuracy_per_seed": dict(zip(map(str, self.seeds), self.accuracy)),
            "per_state": self.per_state(),
            "confusion": np.sum(self.confusion, axis=0).astype(int).tolist(),
            "confusion_per_seed": [c.astype(int).tolist() for c in self.confusion],
            "confusion_axes": {"rows": "true state", "columns": "predicted state", "order": list(STATES)},
        }


def evaluate_split(models: Mapping[int, Predictor], split: Split, data: str, name: str, split_name: str,
                   train_hashes: np.ndarray | None = None) -> SetResult:
    """Evaluate every seed's model on one split (deduplicated against ``train_hashes`` if given).

    Raises:
        RunError: if nothing is left to evaluate.
    """
    dropped = 0
    if train_hashes is not None:
        keep = ~np.isin(row_hashes(split.lines), train_hashes)
        dropped = int((~keep).sum())
        split = split.select(keep)
    if len(split) == 0:
        raise RunError(f"{data}: no {split_name} rows left to evaluate (dropped {dropped} seen in training)")
    accuracy, confusion = [], []
    for seed, model in models.items():
        predicted = model.predict(split.lines)
        accuracy.append(float((predicted == split.states).mean()))
        confusion.append(confusion_matrix(split.states, predicted))
    return SetResult(data=data, name=name, split=split_name, n=len(split), seeds=list(models),
                     accuracy=accuracy, confusion=confusion, dedupe=train_hashes is not None, dropped=dropped,
                     state_counts=split.counts())


def evaluate_run(run: EvaluatedRun, datasets: list[tuple[str, Dataset]], split: str = "test",
                 dedupe: bool = False) -> dict[str, Any]:
    """Evaluate a run's seeds (float or int8) on the ``split`` of each dataset.

    Args:
        datasets: (the path as the user gave it, the loaded dataset).

    Returns:
        ``{"model", "seeds", "split", "dedupe", "results": [SetResult.to_json(), ...]}``.

    Raises:
        RunError: for an incomplete run, missing weights, or (with
            ``dedupe``) missing training-row hashes.
        DatasetError: if a dataset lacks ``split``.
    """
    models = run.load_models()
    hashes = run.train_row_hashes() if dedupe else None
    results = [
        evaluate_split(models, ds.split(split), path, ds.name, split, hashes).to_json() for path, ds in datasets
    ]
    return {"model": run.model, "seeds": list(run.seeds), "run": str(run.path), "split": split, "dedupe": dedupe,
            **run.describe(), "results": results}


def render_eval(report: dict[str, Any]) -> str:
    """Return an evaluation report as text: accuracy, per state, confusion matrix."""
    lines = [f"{report['model']}  seeds {report['seeds']}  run {report['run']}"]
    lines += chance_notes(report.get("seeds_at_chance", {}))
    for res in report["results"]:
        pct = f"{100 * res['accuracy_mean']:.2f} % +- {100 * res['accuracy_std']:.2f}"
        dd = res["dedupe"]
        note = f", dedupe dropped {dd['dropped']} rows seen in training" if dd["used"] else ", no dedupe"
        lines.append("")
        lines.append(f"{res['data']} ({res['name']}/{res['split']}, n={res['n']}{note}): accuracy {pct}")
        for state, st in res["per_state"].items():
            lines.append(f"  {state:<16} n={st['n']:<5} {100 * st['accuracy_mean']:6.2f} % +- "
                         f"{100 * st['accuracy_std']:.2f}")
        lines.append("  confusion (rows true, columns predicted; summed over seeds):")
        short = [s[:6] for s in STATES]
        lines.append("  " + " " * 16 + "".join(f"{s:>8}" for s in short))
        for state, row in zip(STATES, res["confusion"]):
            lines.append(f"  {state:<16}" + "".join(f"{v:>8}" for v in row))
    return "\n".join(lines)
