"""The car's controller as Cortex-M4 firmware (the paper's NXP K64F job), for QEMU's ``mps2-an386`` board.

``build_controller(settings, out)`` cross-compiles ``targets/c/td_controller.c`` (with the link's codec and
the expert's C, ``tinydrive_cva.c``, twice: the expert on Cam-CVA and the centre finder on Cam-VNN) into
``out/controller.elf``. Everything the firmware must do exactly as the in-process car
(:mod:`tinydrive.car.drive`) does is generated into ``td_car_config.h`` from the same dataclasses: the
driver, the keep rule and stride of the loop, the exposure controller's gains, the vehicle's and camera's
geometry, the published lookup table; float32 constants as exact hexadecimal literals::

    firmware = build_controller(ControllerSettings(driver="student"), "fw/")
    with Board(firmware, uarts=3, connect={1: accelerator.socket(1)}) as controller: ...

The arithmetic follows numpy's types (float32 where numpy computes in float32, double where in float64),
so that the firmware's commands and samples equal the in-process car's bit for bit (tests/test_car_qemu.py).
"""

from __future__ import annotations

import subprocess
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from tinydrive.car.drive import TURN_AIM_PX, DriveConfig
from tinydrive.data.lut import LUT_CONSTANT_COLUMNS, recorded_from_raw
from tinydrive.deploy.csource import copy_c_sources
from tinydrive.errors import ConfigError, TargetError
from tinydrive.expert.cva import CVA
from tinydrive.link.native import C_DIR as LINK_C_DIR
from tinydrive.sim.world import WorldConfig
from tinydrive.targets.cva_c import CVA_HEADER, CVA_SOURCE, cva_header
from tinydrive.targets.cva_c import _f32, _f64  # the CVA header's exact literals
from tinydrive.targets.firmware import C_DIR, FPU_CPU_FLAGS, cross_compiler

#: Who drives, as the firmware numbers them (``TD_CAR_DRIVER``).
DRIVERS = {"expert": 0, "student": 1}
#: The keep rules the device can apply: they need only its states and logits (``TD_CAR_RULE``).
RULES = {"disagreement": 0, "every": 1, "low-confidence": 2}
#: The controller's C and what it includes, in ``targets/c``.
CONTROLLER_SOURCES = ("td_controller.c", "td_uart.h", "td_hal_mps2.h", "td_semihost_exit.h", "startup.c", "link.ld",
                      CVA_SOURCE)
#: The generated header of the car's settings.
CAR_HEADER = "td_car_config.h"


@dataclass(frozen=True)
class ControllerSettings:
    """What the controller firmware is built for.

    Attributes:
        driver: ``"expert"`` (the CVA drives; the loop's collection, the paper) or ``"student"`` (the
            accelerator's states drive, the centre finder on Cam-VNN steers; the test drive).
        rule: the loop's keep rule on the device (:data:`RULES`; the random rule needs the PC's generator).
        margin_steps: the low-confidence rule's margin (:class:`tinydrive.loop.rules.LowConfidence`).
        stride: a sample is considered at every ``stride``-th frame (``LoopConfig.stride``).
        safety_px: when the student drives, the expert takes the wheel while it sees the centre further
            than this from the image centre (``LoopConfig.safety_px``); None never does (a test drive).
        watchdog_ms: how long the controller waits for the accelerator's PREDICTION of a frame before it
            drives on the expert's state and counts the frame lost.
        white_frames: the most lines of the white target it keeps per camera (``DriveConfig.calibration_frames``).
        drive: the expert's and the exposure controller's settings (:class:`tinydrive.car.drive.DriveConfig`).
        world: the vehicle's and camera's geometry and speeds (:class:`tinydrive.sim.world.WorldConfig`).

    Raises:
        ConfigError: an unknown driver or rule, or a setting out of range.
    """

    driver: str = "expert"
    rule: str = "disagreement"
    margin_steps: int = 8
    stride: int = 4
    safety_px: float | None = None
    watchdog_ms: int = 500
    white_frames: int = 200
    drive: DriveConfig = field(default_factory=DriveConfig)
    world: WorldConfig = field(default_factory=WorldConfig)

    def __post_init__(self) -> None:
        if self.driver not in DRIVERS:
            raise ConfigError(f"ControllerSettings.driver = {self.driver!r}: expected one of {', '.join(DRIVERS)}")
        if self.rule not in RULES:
            raise ConfigError(f"ControllerSettings.rule = {self.rule!r}: the controller applies "
                              f"{', '.join(RULES)} (the random rule needs the PC's generator)")
        if not 1 <= self.stride <= 1000:
            raise ConfigError(f"ControllerSettings.stride = {self.stride!r}: expected 1-1000")
        if not 1 <= self.watchdog_ms <= 60_000:
            raise ConfigError(f"ControllerSettings.watchdog_ms = {self.watchdog_ms!r}: expected 1-60000")
        if self.safety_px is not None and not self.safety_px > 0:
            raise ConfigError(f"ControllerSettings.safety_px = {self.safety_px!r}: expected > 0 or None")
        if not 1 <= self.white_frames <= 400:
            raise ConfigError(f"ControllerSettings.white_frames = {self.white_frames!r}: expected 1-400")
        if self.drive.cva.input != "raw" or not self.drive.auto_exposure or self.drive.steer_by != "expert":
            raise ConfigError("the controller runs the expert on raw lines under its auto-exposure, steering by "
                              "what it sees (DriveConfig defaults)")
        if self.drive.exposure.input != "raw":
            raise ConfigError("ExposureConfig.input must be 'raw' on the controller")
        if self.drive.calibration_frames > self.white_frames:
            raise ConfigError(f"DriveConfig.calibration_frames = {self.drive.calibration_frames}: more than the "
                              f"controller keeps (white_frames = {self.white_frames})")


@dataclass(frozen=True)
class ControllerFirmware:
    """A built controller: its ELF and the settings it was built for."""

    elf: Path
    settings: ControllerSettings


def car_header(settings: ControllerSettings) -> str:
    """The generated ``td_car_config.h``: every constant of the controller, each with where it comes from."""
    ex, vc, cam = settings.drive.exposure, settings.world.vehicle, settings.world.camera
    inner = ex.last_px - ex.first_px + 1
    table = [int(v) for v in recorded_from_raw(np.arange(256, dtype=np.float64))]  # raw -> published
    defines = [
        ("TD_DRIVER_EXPERT", DRIVERS["expert"], "who drives (tinydrive.car.firmware.DRIVERS)"),
        ("TD_DRIVER_STUDENT", DRIVERS["student"], ""),
        ("TD_CAR_DRIVER", DRIVERS[settings.driver], f"this controller: {settings.driver}"),
        ("TD_RULE_DISAGREEMENT", RULES["disagreement"], "the keep rules (tinydrive.loop.rules)"),
        ("TD_RULE_EVERY", RULES["every"], ""),
        ("TD_RULE_LOW_CONFIDENCE", RULES["low-confidence"], ""),
        ("TD_CAR_RULE", RULES[settings.rule], f"this controller: {settings.rule}"),
        ("TD_CAR_MARGIN_STEPS", settings.margin_steps, "LowConfidence.margin_steps"),
        ("TD_CAR_STRIDE", settings.stride, "LoopConfig.stride"),
        ("TD_CAR_SAFETY_PX", _f64(settings.safety_px if settings.safety_px is not None else -1.0),
         "LoopConfig.safety_px (negative: no override)"),
        ("TD_CAR_WATCHDOG_MS", f"{settings.watchdog_ms}u", "ControllerSettings.watchdog_ms"),
        ("TD_WHITE_FRAMES", settings.white_frames, "ControllerSettings.white_frames"),
        ("TD_EXPOSURE_TARGET_DN", _f32(ex.target_dn), "ExposureConfig.target_dn (float32: numpy's weak scalar)"),
        ("TD_EXPOSURE_KP_F", _f32(ex.kp_ms_per_dn), "ExposureConfig.kp_ms_per_dn, times a float32 error"),
        ("TD_EXPOSURE_KI", _f64(ex.ki_ms_per_dn), "ExposureConfig.ki_ms_per_dn, times the float64 integral"),
        ("TD_EXPOSURE_KD", _f64(ex.kd_ms_per_dn), "ExposureConfig.kd_ms_per_dn (the first update, float64)"),
        ("TD_EXPOSURE_KD_F", _f32(ex.kd_ms_per_dn), "ExposureConfig.kd_ms_per_dn (later updates, float32)"),
        ("TD_EXPOSURE_MIN_MS", _f64(ex.min_ms), "ExposureConfig.min_ms"),
        ("TD_EXPOSURE_MAX_MS", _f64(ex.max_ms), "ExposureConfig.max_ms"),
        ("TD_EXPOSURE_INITIAL_MS", _f32(ex.initial_ms), "ExposureConfig.initial_ms"),
        ("TD_EXPOSURE_INTEGRAL_LIMIT", _f64(ex.integral_limit_dn), "ExposureConfig.integral_limit_dn"),
        ("TD_EXPOSURE_FIRST_PX", ex.first_px, "ExposureConfig.first_px"),
        ("TD_EXPOSURE_LAST_PX", ex.last_px, "ExposureConfig.last_px"),
        ("TD_EXPOSURE_K", f"{round(0.9 * (inner - 1))}u", "the P90's index among them (np.partition's k)"),
        ("TD_CAM_CENTRE_PX", _f64(cam.centre_px), "CameraConfig.centre_px"),
        ("TD_TURN_AIM_PX", _f64(TURN_AIM_PX), "tinydrive.car.drive.TURN_AIM_PX"),
        ("TD_PIXEL_M", _f64(cam.pixel_m), "CameraConfig.pixel_m (lateral metres per pixel on the scan line)"),
        ("TD_LOOKAHEAD_M", _f64(cam.lookahead_m), "CameraConfig.lookahead_m"),
        ("TD_WHEELBASE_M", _f64(vc.wheelbase_m), "VehicleConfig.wheelbase_m"),
        ("TD_MAX_STEER_DEG", _f64(vc.max_steer_deg), "VehicleConfig.max_steer_deg"),
        ("TD_SPEED_M_S", _f32(vc.speed_m_s), "VehicleConfig.speed_m_s"),
        ("TD_LIMITED_SPEED_M_S", _f32(vc.limited_speed_m_s), "VehicleConfig.limited_speed_m_s"),
        ("TD_LUT_CONSTANT_COUNT", len(LUT_CONSTANT_COLUMNS), "tinydrive.data.lut.LUT_CONSTANT_COLUMNS"),
    ]
    lines = "\n".join(f"#define {name} {value}" + (f" /* {why} */" if why else "") for name, value, why in defines)
    rows = ",\n    ".join(", ".join(str(v) for v in table[i:i + 16]) for i in range(0, 256, 16))
    columns = ", ".join(str(c) for c in LUT_CONSTANT_COLUMNS)
    return (f"/* {CAR_HEADER}: the car's controller settings for td_controller.c, generated by tinydrive "
            "(tinydrive/car/firmware.py). */\n#ifndef TD_CAR_CONFIG_H\n#define TD_CAR_CONFIG_H\n"
            f"#include <stdint.h>\n{lines}\n\n"
            "/* the published recordings' lookup table (tinydrive.data.lut.apply_published_lut): a SAMPLE's line is "
            "the student's input */\n"
            f"static const uint8_t td_published_lut[256] = {{\n    {rows}\n}};\n"
            f"static const uint8_t td_lut_constant_columns[{len(LUT_CONSTANT_COLUMNS)}] = {{{columns}}};\n"
            "#endif\n")


def build_controller(settings: ControllerSettings, out: str | Path, opt: str = "-O2") -> ControllerFirmware:
    """Cross-compile the controller for ``settings`` into ``out/controller.elf`` (sources in ``out/src``).

    Raises:
        TargetError: no cross compiler, or the build failed (its first lines of error output quoted).
    """
    cc = cross_compiler()
    out = Path(out)
    src = out / "src"
    src.mkdir(parents=True, exist_ok=True)
    copy_c_sources(C_DIR, list(CONTROLLER_SOURCES), src)
    (src / CVA_HEADER).write_text(cva_header(CVA(1, settings.drive.cva), flat_field=False))
    (src / CAR_HEADER).write_text(car_header(settings))
    elf = compile_controller(cc, src, "link.ld", [], [], out / "controller.elf", opt, "the controller")
    return ControllerFirmware(elf=elf, settings=settings)


def compile_controller(cc: str, src: Path, linker: str, defines: list[str], sources: list[Path], elf: Path,
                       opt: str, what: str) -> Path:
    """Compile ``td_controller.c`` in ``src`` (with its headers there), the startup, the link's codec and
    ``sources`` for the Cortex-M4F with ``linker`` and ``defines``, into ``elf``.

    Raises:
        TargetError: the build failed (its first lines of error output quoted, ``what`` named).
    """
    command = [cc, *FPU_CPU_FLAGS, opt, "-std=c99", "-ffreestanding", "-nostdlib", "-Wall", "-Wextra",
               "-ffunction-sections", "-fdata-sections", "-Wl,--gc-sections", "-T", str(src / linker), f"-I{src}",
               f"-I{LINK_C_DIR}", *defines, str(src / "startup.c"), str(src / "td_controller.c"),
               str(LINK_C_DIR / "td_link.c"), *map(str, sources), "-lgcc", "-o", str(elf)]
    result = subprocess.run(command, capture_output=True, text=True)
    if result.returncode != 0:
        raise TargetError(f"{what}'s build failed: {result.stderr.strip()[:800]}")
    return elf


__all__ = ["CAR_HEADER", "CONTROLLER_SOURCES", "ControllerFirmware", "ControllerSettings", "DRIVERS", "RULES",
           "build_controller", "car_header", "compile_controller"]
