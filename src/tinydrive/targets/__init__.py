"""Microcontroller targets: the int8 models as Cortex-M4 firmware, run on an emulated board, cycles counted;
latency and energy for the STM32L476, the NXP K64F and GAP8 (:mod:`tinydrive.targets.estimate`); the paper's
Fig. 4 and its figures."""

from tinydrive.targets.firmware import KERNEL_BACKENDS, Firmware, FirmwareConfig, build_firmware
from tinydrive.targets.qemu import run_qemu

__all__ = ["KERNEL_BACKENDS", "Firmware", "FirmwareConfig", "build_firmware", "run_qemu"]
