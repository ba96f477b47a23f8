"""Microcontroller targets: the int8 models as Cortex-M4 firmware, run on an emulated board."""

from tinydrive.targets.firmware import BACKENDS, Firmware, FirmwareConfig, build_firmware
from tinydrive.targets.qemu import run_qemu

__all__ = ["BACKENDS", "Firmware", "FirmwareConfig", "build_firmware", "run_qemu"]
