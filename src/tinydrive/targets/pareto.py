"""The paper's Fig. 4: accuracy on the Dset-1.0 test vs latency per inference, balloon area = energy.

``pareto_points(rows, accuracies)`` joins the estimate rows of every model on
every target/backend pair (:func:`tinydrive.targets.estimate.estimate`) with
the models' accuracies and marks the accuracy-latency Pareto front (no other
point is both faster and at least as accurate); ``write_pareto(points, out)``
writes ``pareto.csv`` and ``pareto.png`` (log latency axis, the 1 ms target as
a vertical line).
"""

from __future__ import annotations

import csv
from pathlib import Path
from typing import TYPE_CHECKING

from tinydrive.storage import write_atomic

if TYPE_CHECKING:
    from tinydrive.data.dataset import Dataset
    from tinydrive.quant.model import QuantModel

#: The paper's latency target (Sec. IV-C).
TARGET_MS = 1.0
CSV_FIELDS = ("model", "scheme", "mcu", "backend", "measured", "accuracy", "latency_ms", "energy_uj", "cycles",
              "macs_per_cycle", "rom_bytes", "ram_bytes", "on_front")


def pareto_front(points: list[dict]) -> list[bool]:
    """For each point (``latency_ms``, ``accuracy``), whether no other point is faster and at least as accurate
    (or as fast and more accurate)."""
    flags = []
    for p in points:
        dominated = any((q["latency_ms"] < p["latency_ms"] and q["accuracy"] >= p["accuracy"])
                        or (q["latency_ms"] <= p["latency_ms"] and q["accuracy"] > p["accuracy"]) for q in points)
        flags.append(not dominated)
    return flags


def pareto_points(rows: list[dict], accuracies: dict[tuple[str, str], float]) -> list[dict]:
    """Estimate rows (no per-layer rows) with their model's accuracy and the front flag."""
    points = [{**row, "accuracy": accuracies[(row["model"], row["scheme"])]} for row in rows if "stage" not in row]
    for point, flag in zip(points, pareto_front(points)):
        point["on_front"] = flag
    return points


def pareto_models(runs: list[str | Path], dset: Dataset) -> tuple[list[QuantModel], dict[tuple[str, str], float]]:
    """The first seed's int8 model of every run, and its accuracy on ``dset``'s test split by (model, scheme).

    A quantized run (or ``.int8.safetensors``) is taken as it is; a float run is quantized here
    (tflite scheme, ranges from ``dset``'s training split).

    Raises:
        RunError, ModelError: a run that is neither, or a bad model file; DatasetError: ``dset``
            lacks a split.
    """
    from tinydrive.quant import QuantConfig, quantize
    from tinydrive.quant.engine import predict
    from tinydrive.quant.store import is_quantized_run, pick_seed
    from tinydrive.train import load_run

    models = []
    for run in runs:
        if is_quantized_run(run) or str(run).endswith(".safetensors"):
            models.append(pick_seed(run)[1])
        else:
            nets = load_run(run).load_models()
            models.append(quantize(nets[min(nets)], dset.split("training").lines, QuantConfig(scheme="tflite")))
    test = dset.split("test")
    accuracies = {(m.model, m.scheme): float((predict(m, test.lines) == test.states).mean()) for m in models}
    return models, accuracies


def pareto_figure(runs: list[str | Path], out: str | Path, data: str | Path | None = None,
                  cmsis_nn: str | Path | None = None, progress: bool = True) -> tuple[list[dict], Path, Path]:
    """Fig. 4 of ``runs`` (see :func:`pareto_models`) on every MCU and backend into ``out``.

    ``data`` is Dset-1.0 (default: the published one): its test split gives the accuracies and its
    first test lines the measured cycles. Returns the points and the paths of ``pareto.csv`` and
    ``pareto.png``.

    Raises:
        DatasetError: ``data`` cannot be read; else as :func:`pareto_models` and
            :func:`tinydrive.targets.estimate.estimate`.
    """
    from tinydrive.data import load_dataset
    from tinydrive.data.published import published_set
    from tinydrive.targets.constants import MCUS
    from tinydrive.targets.estimate import estimate_on

    models, accuracies = pareto_models(runs, load_dataset(data if data is not None else published_set("Dset-1.0")))
    rows = estimate_on(models, progress, "estimating", data=data, cmsis_nn=cmsis_nn, mcus=MCUS)
    points = pareto_points(rows, accuracies)
    return (points, *write_pareto(points, out))


def write_pareto(points: list[dict], out: str | Path, title: str = "") -> tuple[Path, Path]:
    """Write ``out/pareto.csv`` and ``out/pareto.png``; return their paths."""
    import io

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    text = io.StringIO()
    writer = csv.DictWriter(text, fieldnames=CSV_FIELDS, extrasaction="ignore", lineterminator="\n")
    writer.writeheader()
    for p in points:
        writer.writerow(p)
    csv_path = write_atomic(out / "pareto.csv", text.getvalue().encode())

    fig, ax = plt.subplots(figsize=(12, 6.5))
    pairs = sorted({(p["mcu"], p["backend"]) for p in points})
    colours = plt.get_cmap("tab10")
    markers = {"tflite": "o", "pow2": "s"}
    largest = max(p["energy_uj"] for p in points) or 1.0
    for k, (mcu, backend) in enumerate(pairs):
        for scheme, marker in markers.items():
            sel = [p for p in points if (p["mcu"], p["backend"], p["scheme"]) == (mcu, backend, scheme)]
            if not sel:
                continue
            ax.scatter([p["latency_ms"] for p in sel], [100 * p["accuracy"] for p in sel],
                       s=[20 + 1500 * p["energy_uj"] / largest for p in sel], alpha=0.45, color=colours(k % 10),
                       marker=marker, edgecolors="black", linewidths=0.5,
                       label=f"{mcu} {backend} ({scheme})" + ("" if sel[0]["measured"] else ", modelled"))
    for p in points:
        ax.annotate(p["model"], (p["latency_ms"], 100 * p["accuracy"]), fontsize=6, alpha=0.7,
                    xytext=(2, 2), textcoords="offset points")
    front = sorted((p for p in points if p["on_front"]), key=lambda p: p["latency_ms"])
    ax.plot([p["latency_ms"] for p in front], [100 * p["accuracy"] for p in front], "k--", lw=1,
            label="Pareto front")
    ax.axvline(TARGET_MS, color="red", lw=1, label="1 ms target")
    ax.set_xscale("log")
    ax.set_xlabel("latency per inference (ms, log scale)")
    ax.set_ylabel("accuracy on the Dset-1.0 test (%)")
    ax.set_title(title or "Accuracy, latency and energy per inference (balloon area = energy)")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0), markerscale=0.5, labelspacing=1.2)
    fig.tight_layout()
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=130)
    plt.close(fig)
    png_path = write_atomic(out / "pareto.png", buffer.getvalue())
    return csv_path, png_path


__all__ = ["CSV_FIELDS", "TARGET_MS", "pareto_front", "pareto_points", "write_pareto"]
