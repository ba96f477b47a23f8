"""``tinydrive targets check-paper``: every deployment figure the paper states, ours beside it.

The paper's Section IV-C compares backends, not trained weights: CMSIS-NN's
and PULP-NN's cycles depend on the layer shapes. So the check builds each
network with seeded initial weights, quantizes it (``tflite`` scheme) on
seeded random lines, measures the Cortex-M4 firmwares in unicorn and models
GAP8 and X-CUBE-AI (:mod:`tinydrive.targets.estimate`). Each row gives the
paper's figure, ours, the ratio ours / paper and whether it is within the
tolerance; rows whose figure was used to calibrate a constant are marked and
do not count as checks.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Callable

from tinydrive.nets import MODEL_NAMES
from tinydrive.targets.estimate import CMSIS_NN_BACKENDS, estimate, reference_model

#: A modelled or measured figure is "within" when ours / paper lies in [1 - TOLERANCE, 1 + TOLERANCE].
TOLERANCE = 0.25
VNNS = ("vnn1", "vnn2", "vnn3", "vnn4")


@dataclass
class PaperRow:
    """One figure of the paper and ours."""

    figure: str
    paper: float
    ours: float
    unit: str
    calibration: bool  # the figure was used to fit a constant: not a check
    measured: bool  # ours comes from emulated firmware (else from a model)
    how: str
    bound: str = "value"  # "value": ours within the tolerance of paper; "upper": ours <= paper
    skipped: str = ""  # why there is no figure of ours (its rows were not measured: CMSIS-NN missing)

    @property
    def ratio(self) -> float:
        """ours / paper."""
        return self.ours / self.paper if self.paper else float("nan")

    @property
    def within(self) -> bool:
        """Whether ours is within :data:`TOLERANCE` of the paper's figure (an upper bound: at most it)."""
        if self.skipped:
            return False
        if self.bound == "upper":
            return self.ours <= self.paper
        return abs(self.ratio - 1) <= TOLERANCE

    def to_json(self) -> dict:
        """The row with its ratio and verdict (ours and the ratio None when the row is skipped)."""
        if self.skipped:
            return {**asdict(self), "ours": None, "ratio": None, "within": False}
        return {**asdict(self), "ratio": self.ratio, "within": self.within}


def reference_models() -> list:
    """The five networks with seeded initial weights, quantized (tflite) on seeded random lines
    (:func:`tinydrive.targets.estimate.reference_model`)."""
    return [reference_model(name) for name in MODEL_NAMES]


def check_paper(rows: list[dict] | None = None, cva_ms: float | None = None,
                on_progress: Callable[[], None] | None = None) -> list[PaperRow]:
    """Compare our figures with the paper's (see the module docstring).

    ``rows``: estimate rows of the five networks (default: measured now on :func:`reference_models`);
    ``cva_ms``: the CVA's measured processing time on the K64F (a row when given). A figure that needs
    CMSIS-NN's or X-CUBE-AI's rows when ``rows`` has none (CMSIS-NN was not found) is a row marked ``skipped``.
    """
    if rows is None:
        rows = estimate(reference_models(), on_progress=on_progress)

    def get(model: str, mcu: str, backend: str, key: str) -> float:
        for row in rows:
            if (row["model"], row["mcu"], row["backend"]) == (model, mcu, backend) and "stage" not in row:
                return float(row[key])
        if backend in CMSIS_NN_BACKENDS:
            return math.nan  # not measured here: the row says it is skipped
        raise KeyError((model, mcu, backend))

    def largest(values) -> float:
        values = list(values)
        return math.nan if any(math.isnan(v) for v in values) else max(values)

    gap = {m: get(m, "gap8", "pulp-nn", "latency_ms") for m in VNNS}
    k64f = {m: get(m, "k64f", "cmsis-nn", "latency_ms") for m in VNNS}
    gap_e = {m: get(m, "gap8", "pulp-nn", "energy_uj") for m in VNNS}
    reduction = largest(k64f[m] / gap[m] for m in VNNS)
    out = [
        PaperRow("LeNet5 on NXP K64F (CMSIS-NN)", 5.4, get("lenet5", "k64f", "cmsis-nn", "latency_ms"), "ms", False,
                 True, "measured: CMSIS-NN firmware in unicorn, K64F flash wait states, 120 MHz"),
        PaperRow("VNN2 on NXP K64F (CMSIS-NN)", 0.97, k64f["vnn2"], "ms", False, True,
                 "measured: CMSIS-NN firmware in unicorn, K64F flash wait states, 120 MHz"),
        PaperRow("slowest VNN on GAP8 (all under 1 ms)", 1.0, max(gap.values()), "ms", False, False,
                 "modelled: PULP-NN, 8 cores, 50 MHz; the paper's figure is a bound (under 1 ms)", "upper"),
        PaperRow("VNN4 on GAP8 energy", 18.9, gap_e["vnn4"], "uJ", True, False,
                 "calibrates gap8.power_w"),
        PaperRow("VNN2 on GAP8 energy", 3.9, gap_e["vnn2"], "uJ", False, False,
                 "modelled: PULP-NN latency x the GAP8 power calibrated on VNN4"),
        PaperRow("GAP8 latency reduction (over 13x)", 13.0, reduction, "x", False, False,
                 "largest over the VNNs of K64F CMSIS-NN (measured) / GAP8 (modelled)"),
        PaperRow("GAP8 energy reduction, VNN2 vs K64F (92.8 %)", 92.8,
                 100 * (1 - gap_e["vnn2"] / get("vnn2", "k64f", "cmsis-nn", "energy_uj")), "%", False, False,
                 "modelled GAP8 energy vs the K64F's, whose power is calibrated on VNN4 GAP8 / VNN2 K64F"),
        PaperRow("VNN4 on GAP8 vs VNN2 on K64F energy (-65.2 %)", 65.2,
                 100 * (1 - gap_e["vnn4"] / get("vnn2", "k64f", "cmsis-nn", "energy_uj")), "%", True, False,
                 "calibrates k64f.power_w"),
        PaperRow("VNN2 on STM32L476 (about 1.5 ms, X-CUBE-AI)", 1.5, get("vnn2", "stm32l476", "x-cube-ai",
                                                                          "latency_ms"), "ms", False, True,
                 "CMSIS-NN measured in unicorn x the X-CUBE-AI factor, STM32L476 wait states, 80 MHz"),
        PaperRow("VNN2 on STM32L476 energy = VNN4 on GAP8 (18.9 uJ)", 18.9,
                 get("vnn2", "stm32l476", "cmsis-nn", "energy_uj"), "uJ", True, True,
                 "calibrates stm32l476.power_w"),
        PaperRow("VNN4 on GAP8 latency vs VNN2 on STM32L476 (-13.5 %)", 13.5,
                 100 * (1 - gap["vnn4"] / get("vnn2", "stm32l476", "x-cube-ai", "latency_ms")), "%", False, False,
                 "the paper's own figures disagree here: -13.5 % of about 1.5 ms is 1.3 ms, above the 1 ms that "
                 "'all VNNs on GAP8' meet"),
        PaperRow("X-CUBE-AI vs CMSIS-NN on STM32L476 (up to 27.8 % slower)", 27.8,
                 100 * largest(get(m, "stm32l476", "x-cube-ai", "latency_ms") /
                           get(m, "stm32l476", "cmsis-nn", "latency_ms") - 1 for m in MODEL_NAMES), "%", True, False,
                 "calibrates x-cube-ai.slowdown_vs_cmsis_nn"),
    ]
    if cva_ms is not None:
        out.insert(1, PaperRow("CVA on NXP K64F (about 2 ms)", 2.0, cva_ms, "ms", False, True,
                               "measured: the CVA's C port's processing in unicorn, K64F flash wait states, 120 MHz; if the paper's "
                               "'about 2 ms' is the CVA's whole frame period, add its 2.0 ms exposure"))
    for row in out:
        if math.isnan(row.ours):
            row.skipped = "needs the CMSIS-NN rows, not measured here: CMSIS-NN was not found"
    return out


__all__ = ["PaperRow", "TOLERANCE", "check_paper", "reference_models"]
