"""Latency, cycles, MAC/cycle, energy, ROM and RAM of an int8 model on each target and backend.

Cortex-M4 rows (STM32L476, NXP K64F; backends ``tinydrive``, ``cmsis-nn``,
``reference``) are **measured**: the firmware is built and run in unicorn
(:mod:`tinydrive.targets.cycles`), its logits compared with the host engine's,
and the board's flash wait states added as a separate term:
``latency = (core cycles + wait states x flash-cache misses) / clock``.
X-CUBE-AI (closed) is CMSIS-NN's measured latency times a factor
**calibrated** on the paper; GAP8 (PULP-NN, 8 cores or 1) is a **model** from
published MAC/cycle per layer type with per-layer and per-inference
overheads (:func:`gap8_layers`). Energy is power x latency; no board power
was found for the K64F and GAP8 at 50 MHz, so the powers are calibrated on
the paper's energy figures (:func:`calibrate`). Every constant is in
:mod:`tinydrive.targets.constants`.
"""

from __future__ import annotations

import math
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from tinydrive.errors import ConfigError, TargetError, TinydriveError
from tinydrive.nets.models import Conv, Pool, layer_shapes
from tinydrive.quant.model import QuantModel
from tinydrive.states import LINE_WIDTH
from tinydrive.targets.constants import (MCU_BACKENDS, MCUS, MEASURED_BACKENDS, Constant, check_backend, check_mcu,
                                         value)
from tinydrive.targets.cycles import CycleCount, count_cycles
from tinydrive.targets.firmware import FirmwareConfig, build_firmware
from tinydrive.targets.memory import BOARDS, firmware_memory

#: Lines each measured firmware runs in unicorn (the cycles are their mean).
ESTIMATE_LINES = 2
#: The paper's energy figures the calibrated powers are fitted to (uJ).
PAPER_VNN4_GAP8_UJ = 18.9
PAPER_VNN4_GAP8_LESS_THAN_VNN2_K64F = 0.652


@dataclass
class Measurement:
    """One firmware measured in unicorn: cycles per stage, memory, and whether its logits equal the host's."""

    model: str
    scheme: str
    backend: str
    count: CycleCount
    rom_bytes: int
    ram_bytes: int
    stack_bytes: int
    equal_to_host: bool
    stage_layers: dict[str, list[int]] = field(default_factory=dict)


def estimate_lines(data: str | Path | None = None, n: int = ESTIMATE_LINES) -> tuple[np.ndarray, str]:
    """The lines a measurement runs: the first ``n`` of the Dset-1.0 test split (``data`` or the published
    copy), else ``n`` seeded random lines; and where they came from."""
    from tinydrive.data import load_dataset
    from tinydrive.data.published import published_path

    path = Path(data) if data is not None else published_path("Dset-1.0")
    if path.exists():
        return load_dataset(path).split("test").lines[:n], str(path)
    if data is not None:
        raise ConfigError(f"{path}: no such dataset")
    rng = np.random.default_rng(0)
    return rng.integers(0, 256, size=(n, LINE_WIDTH), dtype=np.uint8), "random lines (seed 0)"


def _stage_layers(stages: list[str], n_layers: int) -> dict[str, list[int]]:
    """Which layers each ``L<i>`` stage covers: from its first layer to the next stage's."""
    starts = sorted(int(s[1:]) for s in stages if s.startswith("L") and s[1:].isdigit())
    return {f"L{a}": list(range(a, b)) for a, b in zip(starts, [*starts[1:], n_layers])}


def measure(model: QuantModel, backend: str, lines: np.ndarray, opt: str = "-O2",
            cmsis_nn: str | None = None) -> Measurement:
    """Build ``model``'s firmware for ``backend``, run it in unicorn on ``lines``, and return what it measured.

    Raises:
        TargetError: the toolchain or CMSIS-NN is missing, the build or the run failed.
    """
    from tinydrive.quant.engine import run as run_engine

    if backend not in MEASURED_BACKENDS:
        raise ConfigError(f"backend {backend!r} is not measured: expected one of {', '.join(MEASURED_BACKENDS)}")
    with tempfile.TemporaryDirectory(prefix="tinydrive-estimate-") as tmp:
        firmware = build_firmware(model, tmp, FirmwareConfig(backend=backend, opt=opt, cmsis_nn=cmsis_nn))
        count = count_cycles(firmware, lines)
        memory = firmware_memory(firmware, count.stack_bytes)
    equal = bool(np.array_equal(count.logits, run_engine(model, lines)))
    return Measurement(model=model.model, scheme=model.scheme, backend=backend, count=count,
                       rom_bytes=memory.rom_bytes, ram_bytes=memory.ram_bytes, stack_bytes=memory.stack_bytes,
                       equal_to_host=equal, stage_layers=_stage_layers(list(count.stages), len(model.layers)))


def measure_all(jobs: list[tuple[int, str]], models: list[QuantModel], lines: np.ndarray,
                cmsis_nn: str | None = None, on_progress=None) -> dict[tuple[int, str], Measurement]:
    """:func:`measure` for every ``(model index, backend)`` of ``jobs``: two at a time on a machine of two
    cores or more (each firmware is built and emulated on one core, independently of the others).
    ``on_progress()`` is called once per measurement done.

    Raises:
        As :func:`measure` (the first failure).
    """
    from tinydrive.native import run_parallel

    results = run_parallel([(measure, (models[i], backend, lines), {"cmsis_nn": cmsis_nn}) for i, backend in jobs],
                           workers=2 if len(jobs) > 2 else 1,
                           on_done=None if on_progress is None else lambda _index: on_progress())
    return dict(zip(jobs, results))


# ---- GAP8 / PULP-NN model -----------------------------------------------------------------------------------

def gap8_layers(name: str, cores: int = 8) -> list[dict]:
    """Modelled GAP8 cluster cycles of each layer of network ``name`` on ``cores`` cores (8 or 1).

    A conv or dense layer takes ``MACs / (rate x utilisation)`` cycles, the rate
    being PULP-NN's published MAC/cycle for the layer type and core count, the
    utilisation that of the 4-lane SIMD dot product over ``C_in x K`` values and
    (8 cores) of the split of output positions (convs) or output features
    (dense) across the cores; a pool one compare per cycle per core. Each layer
    adds the per-layer overhead. Rows: ``stage``, ``kind``, ``macs``, ``cycles``.
    """
    if cores not in (1, 8):
        raise ConfigError(f"cores {cores}: the PULP-NN rates are published for 1 and 8 cores")
    lanes = value("pulp-nn.simd_width")
    overhead = value("pulp-nn.layer_overhead_cycles")
    rows = []
    for i, shape in enumerate(layer_shapes(name)):
        layer = shape.layer
        if isinstance(layer, Pool):
            work = shape.out_size * layer.kernel
            split = shape.out_length / (cores * math.ceil(shape.out_length / cores))
            cycles = work / (value("pulp-nn.pool_ops_per_cycle_per_core") * cores * split)
            kind = "pool"
        else:
            if isinstance(layer, Conv):
                inner, outputs, rate_key, kind = shape.in_channels * layer.kernel, shape.out_length, "conv", "conv"
            else:
                inner, outputs, rate_key, kind = shape.in_size, shape.out_channels, "linear", "dense"
            simd = inner / (lanes * math.ceil(inner / lanes))
            split = outputs / (cores * math.ceil(outputs / cores)) if cores > 1 else 1.0
            rate = value(f"pulp-nn.{rate_key}_macs_per_cycle_{cores}")
            cycles = shape.macs / (rate * simd * split)
        rows.append({"stage": f"L{i}", "kind": kind, "macs": shape.macs, "cycles": cycles + overhead})
    return rows


def gap8_cycles(name: str, cores: int = 8) -> float:
    """Modelled GAP8 cycles of one inference: the layers plus the per-inference overhead."""
    return sum(r["cycles"] for r in gap8_layers(name, cores)) + value("pulp-nn.inference_overhead_cycles")


# ---- calibration --------------------------------------------------------------------------------------------

_CALIBRATION: dict[str, Constant] = {}


def reference_model(name: str) -> QuantModel:
    """Network ``name`` (tflite scheme) with seeded initial weights, quantized on seeded random lines: what the
    calibration and ``check-paper`` measure, since the backends' cycles depend on the layer shapes, not on
    trained weights."""
    from tinydrive.nets.models import build
    from tinydrive.quant import QuantConfig, quantize

    rng = np.random.default_rng(0)
    return quantize(build(name, seed=0), rng.integers(0, 256, size=(64, LINE_WIDTH), dtype=np.uint8),
                    QuantConfig(scheme="tflite"))


def board_latency_s(count: CycleCount, mcu: str) -> float:
    """Seconds of one inference on a Cortex-M4 board: (core cycles + the wait-state term) / clock."""
    return (count.cycles + count.wait_cycles(int(value(f"{mcu}.flash_wait_states")))) / value(f"{mcu}.clock_hz")


#: VNN2's CMSIS-NN latencies on the two Cortex-M4 boards that calibrate their powers, as last measured here
#: (``python benchmarks/calibration.py --write``; a test checks them against a live measurement): the
#: calibration uses them when CMSIS-NN is not on this machine, so that energies stay comparable without it.
STORED_CALIBRATION = Path(__file__).with_name("calibration.json")
CALIBRATION_FORMAT = "tinydrive-power-calibration/1"


def calibration_latencies(cmsis_nn: str | None = None) -> dict[str, float]:
    """Measure VNN2's CMSIS-NN latency (s) on the K64F and the STM32L476: what :func:`calibrate` fits to.

    Raises:
        TargetError: the toolchain or CMSIS-NN is missing, or the measurement failed.
    """
    lines, _ = estimate_lines(n=ESTIMATE_LINES)
    vnn2 = measure(reference_model("vnn2"), "cmsis-nn", lines, cmsis_nn=cmsis_nn)
    return {"k64f": board_latency_s(vnn2.count, "k64f"), "stm32l476": board_latency_s(vnn2.count, "stm32l476")}


def stored_calibration_latencies() -> dict[str, float]:
    """The latencies of :func:`calibration_latencies` as stored with the package (:data:`STORED_CALIBRATION`).

    Raises:
        TargetError: the file is missing or malformed (named).
    """
    from tinydrive.storage import read_format_json

    try:
        data = read_format_json(STORED_CALIBRATION, CALIBRATION_FORMAT, "tinydrive's stored power calibration")
        return {mcu: float(data["vnn2_cmsis_nn_latency_s"][mcu]) for mcu in ("k64f", "stm32l476")}
    except (TinydriveError, KeyError, TypeError, ValueError) as exc:
        raise TargetError(f"{STORED_CALIBRATION}: not a stored power calibration ({exc})") from exc


def calibrate(cmsis_nn: str | None = None) -> dict[str, Constant]:
    """The calibrated powers (W) of GAP8, the K64F and the STM32L476, each fitted to one paper figure.

    GAP8: VNN4's 18.9 uJ over its modelled latency. K64F: 54.3 uJ for VNN2
    (18.9 uJ is 65.2 % less) over VNN2's measured CMSIS-NN latency. STM32L476:
    18.9 uJ for VNN2 (the paper: the same energy as VNN4 on GAP8) over VNN2's
    measured CMSIS-NN latency. Measured once per process; without CMSIS-NN
    (none given and none found), the latencies stored with the package
    (:func:`stored_calibration_latencies`), and the constants' sources say so.

    Raises:
        TargetError: the toolchain is missing, or ``cmsis_nn`` was given and is not CMSIS-NN.
    """
    from tinydrive.targets.cmsis import cmsis_nn_dir

    if _CALIBRATION:
        return dict(_CALIBRATION)
    try:
        cmsis_nn_dir(cmsis_nn)
        found = True
    except TargetError:
        if cmsis_nn is not None:
            raise
        found = False
    if found:
        latency, how = calibration_latencies(cmsis_nn), "measured"
    else:
        latency, how = stored_calibration_latencies(), "stored (CMSIS-NN not found here)"
    t_gap = gap8_cycles("vnn4") / value("gap8.cluster_clock_hz")
    t_k64f, t_stm = latency["k64f"], latency["stm32l476"]
    e_k64f = PAPER_VNN4_GAP8_UJ / (1 - PAPER_VNN4_GAP8_LESS_THAN_VNN2_K64F)
    current = value("stm32l476.run_current_per_mhz") * value("stm32l476.clock_hz") / 1e6
    stm_power = PAPER_VNN4_GAP8_UJ * 1e-6 / t_stm
    _CALIBRATION.update({
        "gap8.power_w": Constant("gap8.power_w", PAPER_VNN4_GAP8_UJ * 1e-6 / t_gap, "W", "calibrated",
                                 f"VNN4 on GAP8 18.9 uJ (paper) over its modelled {1e3 * t_gap:.3f} ms"),
        "k64f.power_w": Constant("k64f.power_w", e_k64f * 1e-6 / t_k64f, "W", "calibrated",
                                 f"VNN2 on the K64F {e_k64f:.1f} uJ (paper: VNN4 on GAP8 uses 65.2 % less) over its "
                                 f"{how} CMSIS-NN {1e3 * t_k64f:.3f} ms; no K64F run current was found"),
        "stm32l476.power_w": Constant("stm32l476.power_w", stm_power, "W", "calibrated",
                                      f"VNN2 on the STM32L476 18.9 uJ (paper: as VNN4 on GAP8) over its {how} "
                                      f"CMSIS-NN {1e3 * t_stm:.3f} ms; at the datasheet's {1e3 * current:.0f} mA "
                                      f"that is a {stm_power / current:.2f} V supply"),
    })
    return dict(_CALIBRATION)


# ---- rows ---------------------------------------------------------------------------------------------------

def _model_macs(name: str) -> int:
    return sum(s.macs for s in layer_shapes(name))


def _row(model: QuantModel, mcu: str, backend: str, measured: bool, cycles: float, latency_s: float,
         power_w: float, rom: int | None, ram: int | None, **extra) -> dict:
    macs = _model_macs(model.model)
    row = {"model": model.model, "scheme": model.scheme, "mcu": mcu, "backend": backend, "measured": measured,
           "cycles": round(cycles), "latency_ms": 1e3 * latency_s, "energy_uj": 1e6 * power_w * latency_s,
           "macs": macs, "macs_per_cycle": macs / cycles if cycles else 0.0, "rom_bytes": rom, "ram_bytes": ram}
    if rom is not None and ram is not None and mcu in BOARDS:
        spec = BOARDS[mcu]
        row["fits"] = rom <= spec["flash_bytes"] and ram <= spec["sram_bytes"]
    row.update(extra)
    return row


def _with_throughput(row: dict, cva_ms: float | None) -> dict:
    """Add the pipeline's frames per second, 1 / (acquisition + processing): the network at its 1.0 ms
    exposure, the CVA (measured on the same MCU, None without the published data) at 2.0 ms, and their ratio."""
    from tinydrive.targets.cva_c import CVA_EXPOSURE_MS, VNN_EXPOSURE_MS

    row["pipeline_fps"] = 1e3 / (VNN_EXPOSURE_MS + row["latency_ms"])
    row["cva_ms"] = cva_ms
    row["cva_pipeline_fps"] = None if cva_ms is None else 1e3 / (CVA_EXPOSURE_MS + cva_ms)
    row["throughput_vs_cva"] = None if cva_ms is None else row["pipeline_fps"] / row["cva_pipeline_fps"]
    return row


def _layer_rows(base: dict, stages: list[tuple[str, list[int], float, float]], model: QuantModel) -> list[dict]:
    shapes = layer_shapes(model.model)
    out = []
    for stage, layers, core, wait in stages:
        macs = sum(shapes[i].macs for i in layers)
        kinds = "+".join(model.layers[i].kind for i in layers) if layers else stage
        out.append({**{k: base[k] for k in ("model", "scheme", "mcu", "backend", "measured")}, "stage": stage,
                    "layers": layers, "kind": kinds, "core_cycles": round(core), "wait_cycles": round(wait),
                    "macs": macs, "macs_per_cycle": macs / core if core else 0.0})
    return out


#: The backends whose rows need CMSIS-NN's sources (X-CUBE-AI is modelled from CMSIS-NN's measurement).
CMSIS_NN_BACKENDS = ("cmsis-nn", "x-cube-ai")


def backends_without_cmsis_nn(mcus: tuple[str, ...] = MCUS) -> tuple[str, ...]:
    """Every backend of ``mcus`` but those that need CMSIS-NN (:data:`CMSIS_NN_BACKENDS`), in table order."""
    return tuple(dict.fromkeys(b for mcu in mcus for b in MCU_BACKENDS[mcu] if b not in CMSIS_NN_BACKENDS))


def wanted_pairs(model: QuantModel, mcus: tuple[str, ...] = MCUS,
                 backends: tuple[str, ...] | None = None) -> set[tuple[str, str]]:
    """The (MCU, backend) rows :func:`estimate` gives ``model``: every backend of each MCU (or those asked for)
    that its scheme allows (CMSIS-NN and X-CUBE-AI need the ``tflite`` scheme)."""
    wanted = {(mcu, b) for mcu in mcus for b in MCU_BACKENDS[mcu] if backends is None or b in backends}
    if model.scheme != "tflite":
        wanted = {(m, b) for m, b in wanted if b not in ("cmsis-nn", "x-cube-ai")}
    return wanted


def measured_backends(model: QuantModel, mcus: tuple[str, ...] = MCUS,
                      backends: tuple[str, ...] | None = None) -> list[str]:
    """The firmwares :func:`estimate` builds and runs for ``model`` (X-CUBE-AI's rows need CMSIS-NN's)."""
    wanted = wanted_pairs(model, mcus, backends)
    return sorted({b for _m, b in wanted if b in MEASURED_BACKENDS} |
                  ({"cmsis-nn"} if any(b == "x-cube-ai" for _m, b in wanted) else set()))


def estimate(models: list[QuantModel], mcus: tuple[str, ...] = MCUS, backends: tuple[str, ...] | None = None,
             lines: np.ndarray | None = None, layers: bool = False, cmsis_nn: str | None = None,
             on_progress: Callable[[], None] | None = None, require_fit: bool = False) -> list[dict]:
    """One row per model, MCU and backend (see the module docstring); with ``layers``, per-stage rows too
    (``"stage"`` set). ``backends`` None: every backend of each MCU that the model's scheme allows
    (CMSIS-NN and X-CUBE-AI need the ``tflite`` scheme). ``require_fit``: a measured firmware that does not
    fit its board's flash or SRAM is an error instead of a row with ``fits`` false.

    Raises:
        ConfigError: an unknown MCU or backend (the known ones listed).
        TargetError: a measurement failed (toolchain, CMSIS-NN, build, run); CMSIS-NN or X-CUBE-AI asked for a
            pow2 model; with ``require_fit``, a model too big for a board (its needs and the board's named).
    """
    for mcu in mcus:
        check_mcu(mcu)
    for backend in backends or ():
        check_backend(backend)
    if lines is None:
        lines, _ = estimate_lines()
    power = {k.split(".")[0]: c.value for k, c in calibrate(cmsis_nn).items()}
    from tinydrive.targets.cva_c import cva_latency_ms

    # the CVA on each Cortex-M4 (GAP8 sits beside the K64F, which runs the CVA in the paper's car)
    cva_ms = {mcu: cva_latency_ms("k64f" if mcu == "gap8" else mcu) for mcu in mcus}
    rows: list[dict] = []
    asked = sorted({"cmsis-nn", "x-cube-ai"} & set(backends or ()))
    for model in models:
        if model.scheme != "tflite" and asked:
            raise TargetError(f"{model.model}: {' and '.join(asked)} {'need' if len(asked) > 1 else 'needs'} a model "
                              f"of the tflite scheme (the TFLite int8 specification); this one is {model.scheme!r}: "
                              "quantize with --scheme tflite, or use --backend tinydrive")
    every = measure_all([(i, backend) for i, model in enumerate(models)
                         for backend in measured_backends(model, mcus, backends)], models, lines, cmsis_nn,
                        on_progress)
    for i, model in enumerate(models):
        wanted = wanted_pairs(model, mcus, backends)
        measured = {backend: m for (j, backend), m in every.items() if j == i}
        for mcu, backend in sorted(wanted, key=lambda mb: (MCUS.index(mb[0]), MCU_BACKENDS[mb[0]].index(mb[1]))):
            if mcu == "gap8":
                cores = 1 if backend == "pulp-nn-1core" else 8
                cycles = gap8_cycles(model.model, cores)
                t = cycles / value("gap8.cluster_clock_hz")
                rom = model.weight_bytes()
                ram = max(int(np.prod(l.in_shape)) + int(np.prod(l.out_shape)) for l in model.layers)
                row = _row(model, mcu, backend, False, cycles, t, power["gap8"], rom, ram, modelled="pulp-nn",
                           calibrated=["gap8.power_w"])
                rows.append(_with_throughput(row, cva_ms[mcu]))
                if layers:
                    stages = [(r["stage"], [int(r["stage"][1:])], r["cycles"], 0.0)
                              for r in gap8_layers(model.model, cores)]
                    stages.append(("overhead", [], value("pulp-nn.inference_overhead_cycles"), 0.0))
                    rows += _layer_rows(row, stages, model)
                continue
            ws = int(value(f"{mcu}.flash_wait_states"))
            source = measured["cmsis-nn" if backend == "x-cube-ai" else backend]
            count = source.count
            core, wait = count.cycles, count.wait_cycles(ws)
            t = board_latency_s(count, mcu)
            extra = {"core_cycles": round(core), "wait_cycles": round(wait), "stack_bytes": source.stack_bytes}
            if backend == "x-cube-ai":
                factor = value("x-cube-ai.slowdown_vs_cmsis_nn")
                row = _row(model, mcu, backend, False, (core + wait) * factor, t * factor, power[mcu], None, None,
                           modelled="cmsis-nn x calibrated factor", calibrated=["x-cube-ai.slowdown_vs_cmsis_nn",
                                                                                f"{mcu}.power_w"])
            else:
                row = _row(model, mcu, backend, True, core + wait, t, power[mcu], source.rom_bytes,
                           source.ram_bytes, equal_to_host=source.equal_to_host, calibrated=[f"{mcu}.power_w"],
                           **extra)
            if require_fit and row.get("fits") is False:
                spec = BOARDS[mcu]
                raise TargetError(f"{model.model} ({backend}) needs {row['rom_bytes']:,} B of flash and "
                                  f"{row['ram_bytes']:,} B of RAM; the {mcu} has {spec['flash_bytes']:,} B and "
                                  f"{spec['sram_bytes']:,} B: choose a smaller network, another --backend or "
                                  "another --mcu")
            rows.append(_with_throughput(row, cva_ms[mcu]))
            if layers and backend != "x-cube-ai":
                stages = [(stage, source.stage_layers.get(stage, []), cyc, count.stage_wait_cycles(stage, ws))
                          for stage, cyc in count.stages.items()]
                rows += _layer_rows(row, stages, model)
    return rows


def estimate_shown(models: list[QuantModel], show: bool, label: str = "estimating", mcus: tuple[str, ...] = MCUS,
                   backends: tuple[str, ...] | None = None, **kwargs) -> list[dict]:
    """:func:`estimate` with a progress bar (``show``) advancing once per firmware built and run.

    Raises:
        As :func:`estimate`.
    """
    from tinydrive.progress import epoch_progress

    total = sum(len(measured_backends(m, mcus, backends)) for m in models)
    with epoch_progress(show, label, total=total) as bar:
        return estimate(models, mcus=mcus, backends=backends, on_progress=bar.advance, **kwargs)


def estimate_on(models: list[QuantModel], show: bool, label: str = "estimating", data: str | Path | None = None,
                cmsis_nn: str | Path | None = None, **kwargs) -> list[dict]:
    """:func:`estimate_shown` on the lines of :func:`estimate_lines` (``data``'s first test lines, else
    the published Dset-1.0's, else seeded random lines): what ``targets estimate`` and ``targets pareto`` show.

    Raises:
        ConfigError: ``data`` is given but not there; else as :func:`estimate`.
    """
    lines, _source = estimate_lines(data)
    return estimate_shown(models, show, label, lines=lines, cmsis_nn=str(cmsis_nn) if cmsis_nn else None, **kwargs)


def fused_stages(rows: list[dict]) -> dict[tuple, dict[str, float]]:
    """Per-layer rows summed into the same stages for every backend (a conv with the pool after it, a dense
    layer, and the rest as ``other``): {(model, scheme, mcu, backend): {stage name: core cycles}}."""
    out: dict[tuple, dict[str, float]] = {}
    for row in rows:
        if "stage" not in row:
            continue
        key = (row["model"], row["scheme"], row["mcu"], row["backend"])
        stages = out.setdefault(key, {})
        layers = row["layers"]
        if not layers:
            name = "other"
        else:
            first = layers[0]
            shapes = layer_shapes(row["model"])
            if isinstance(shapes[first].layer, Pool) and first > 0:
                first -= 1  # a pool run on its own belongs with the conv before it
            name = f"{'conv' if isinstance(shapes[first].layer, Conv) else 'dense'}@{first}"
        stages[name] = stages.get(name, 0.0) + row["core_cycles"]
    return out


__all__ = ["ESTIMATE_LINES", "Measurement", "board_latency_s", "calibrate", "estimate", "estimate_lines",
           "estimate_shown", "fused_stages", "gap8_cycles", "gap8_layers", "measure", "measured_backends",
           "reference_model", "wanted_pairs"]
