"""The car's processors' work per line on the real MCUs, counted in unicorn (``docs/car.md``, "Timing").

The controller's work per line (:func:`controller_cycles`): ``td_controller.c`` built with
``TD_CAR_TIMING`` into the firmware harness of :mod:`tinydrive.targets.firmware`, which calls it once per
line: the accelerator's PREDICTION and both cameras' LINEs decoded from their frames, the expert, the
exposure, the driver, the keep rule, a SAMPLE when kept and the COMMAND encoded, everything the car's
controller does for a frame, on the Cortex-M4 cycle model of :mod:`tinydrive.targets.cycles` (the frames
themselves are made in a stage of their own, ``world``, left out). The accelerator's work
(:func:`accelerator_cycles`): each network's inference with our DSP kernels (the count of
:mod:`tinydrive.targets`) plus the link's, decoding a LINE and encoding its PREDICTION (the decoder and
encoder counted the same way). :func:`timing_rows` puts both against the cameras' frame periods on the
K64F (120 MHz) and the STM32L476 (80 MHz), with the flash wait states of each.
"""

from __future__ import annotations

import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from tinydrive.car.firmware import ControllerSettings, car_header
from tinydrive.deploy.csource import copy_c_sources
from tinydrive.expert.cva import CVA
from tinydrive.link.native import C_DIR as LINK_C_DIR
from tinydrive.targets.cva_c import CVA_HEADER, CVA_SOURCE, cva_header
from tinydrive.targets.firmware import C_DIR, link_firmware

#: The cameras' frame periods of the paper's car (Sec. III): the CVA's exposure 2.0 ms, the student's 1.0 ms.
CVA_FRAME_MS = 2.0
STUDENT_FRAME_MS = 1.0
#: The boards of the timing table: the paper's controller (K64F) and the STM32L476 (Sec. IV-C).
MCUS = ("k64f", "stm32l476")
#: The timing builds' own sources in ``targets/c``.
TIMING_SOURCES = ("td_hal_timing.h", "td_accel_timing.c")


def build_timing_firmware(settings: ControllerSettings, out: str | Path, opt: str = "-O2"):
    """The controller's per-line work as a harness firmware (``out/fw.elf``), for :func:`count_cycles`."""
    out = Path(out)
    src = out / "src"
    src.mkdir(parents=True, exist_ok=True)
    (source,) = copy_c_sources(C_DIR, ["td_controller.c"], src)
    copy_c_sources(C_DIR, [CVA_SOURCE, "td_hal_timing.h"], src)
    (src / CVA_HEADER).write_text(cva_header(CVA(1, settings.drive.cva), flat_field=False))
    (src / "td_car_config.h").write_text(car_header(settings))
    return link_firmware(out, "tinydrive_car_line", [str(source), str(LINK_C_DIR / "td_link.c")], opt=opt,
                         model="controller", scheme="car", fpu=True,
                         extra=["-DTD_CAR_TIMING", '-DTD_HAL="td_hal_timing.h"', f"-I{src}", f"-I{LINK_C_DIR}"])


def drive_lines(frames: int = 64, seed: int = 0) -> np.ndarray:
    """Cam-CVA lines of a simulated drive by the expert (the first ``frames`` after its calibration)."""
    from tinydrive.car.drive import ExpertDrive
    from tinydrive.sim.world import VectorWorld

    drive = ExpertDrive(VectorWorld(1, seed=seed))
    step = drive.reset()
    lines = []
    for _ in range(frames):
        lines.append(step.frame.expert[0].copy())
        step = drive.step()
    return np.stack(lines)


def controller_cycles(driver: str = "student", lines: np.ndarray | None = None, opt: str = "-O2"):
    """The controller's core cycles per line (:class:`~tinydrive.targets.cycles.CycleCount`, the ``world``
    and ``harness`` stages excluded from :func:`controller_core_cycles`), ``driver`` at the wheel."""
    from tinydrive.targets.cycles import count_cycles

    lines = drive_lines() if lines is None else lines
    with tempfile.TemporaryDirectory(prefix="tinydrive-car-timing-") as tmp:
        firmware = build_timing_firmware(ControllerSettings(driver=driver, stride=1), tmp, opt)
        return count_cycles(firmware, lines)


def controller_core_cycles(count) -> float:
    """The controller's own cycles of a count: every stage but the frames' making and the harness loop."""
    return float(sum(v for k, v in count.stages.items() if k not in ("world", "harness")))


def accelerator_model_cycles(model, lines: np.ndarray, opt: str = "-O2"):
    """The accelerator's inference of ``model`` as it runs in the car: our DSP kernels with their tables
    prepared from the model's image (:func:`tinydrive.targets.accelerator.build_runtime_dsp_firmware`; the
    ``prepare`` stage, once after an update, is left out of the rows)."""
    from tinydrive.targets.cycles import count_cycles
    from tinydrive.targets.accelerator import build_runtime_dsp_firmware

    with tempfile.TemporaryDirectory(prefix="tinydrive-accel-dsp-") as tmp:
        return count_cycles(build_runtime_dsp_firmware(model, tmp, opt), lines)


def accelerator_link_cycles(lines: np.ndarray | None = None, opt: str = "-O2"):
    """The accelerator's link work per line: a LINE decoded and its PREDICTION encoded (``link`` stage)."""
    from tinydrive.targets.cycles import count_cycles

    lines = drive_lines() if lines is None else lines
    with tempfile.TemporaryDirectory(prefix="tinydrive-accel-timing-") as tmp:
        src = Path(tmp) / "src"
        src.mkdir(parents=True)
        (source,) = copy_c_sources(C_DIR, ["td_accel_timing.c"], src)
        firmware = link_firmware(tmp, "td_accel_link_line", [str(source), str(LINK_C_DIR / "td_link.c")], opt=opt,
                                 model="accelerator-link", scheme="car", extra=[f"-I{LINK_C_DIR}"])
        return count_cycles(firmware, lines)


def timing_rows(networks: tuple[str, ...] = ("vnn1", "vnn2", "vnn3", "vnn4", "lenet5"),
                mcus: tuple[str, ...] = MCUS) -> list[dict[str, Any]]:
    """Per MCU: the controller's processing per line (student and expert at the wheel) against the CVA
    camera's 2.0 ms frame, each network's accelerator work (our DSP kernels, tflite scheme, plus the link)
    against the student camera's 1.0 ms frame: milliseconds (wait states included), whether it keeps up
    (processing within the frame period, so that it runs while the next frame is exposed), and the frames
    per second, ``1 / max(period, processing)``."""
    from tinydrive.targets.constants import value
    from tinydrive.targets.estimate import reference_model

    lines = drive_lines()
    rows: list[dict[str, Any]] = []
    counts = {driver: controller_cycles(driver, lines) for driver in ("student", "expert")}
    link = accelerator_link_cycles(lines)
    nets = {name: accelerator_model_cycles(reference_model(name), lines) for name in networks}
    for mcu in mcus:
        waits = int(value(f"{mcu}.flash_wait_states"))
        hz = value(f"{mcu}.clock_hz")

        def row(processor: str, job: str, core: float, count, period_ms: float, extra_ms: float = 0.0):
            share = core / max(count.cycles, 1.0)  # the stages' share of the count's wait-state term
            ms = 1e3 * (core + share * count.wait_cycles(waits)) / hz + extra_ms
            rows.append({"mcu": mcu, "clock_mhz": hz / 1e6, "processor": processor, "job": job,
                         "cycles": core, "ms": ms, "period_ms": period_ms, "keeps_up": ms <= period_ms,
                         "fps": 1e3 / max(period_ms, ms)})

        for driver, count in counts.items():
            row("controller", f"CVA + exposure + {driver} at the wheel + link", controller_core_cycles(count),
                count, CVA_FRAME_MS)
        link_core = float(link.stages.get("link", 0.0))
        link_ms = 1e3 * (link_core + link_core / max(link.cycles, 1.0) * link.wait_cycles(waits)) / hz
        for name, count in nets.items():
            core = float(count.cycles) - float(count.stages.get("prepare", 0.0))
            row("accelerator", f"{name} (our DSP kernels, tables from the slot) + link", core, count,
                STUDENT_FRAME_MS, link_ms)
            rows[-1]["cycles"] += link_core
    return rows


__all__ = ["CVA_FRAME_MS", "MCUS", "STUDENT_FRAME_MS", "TIMING_SOURCES", "accelerator_link_cycles", "build_timing_firmware",
           "accelerator_model_cycles", "controller_core_cycles", "controller_cycles", "drive_lines", "timing_rows"]
