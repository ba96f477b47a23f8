"""The car's application built for the FRDM-K64F and the NUCLEO-L476RG, booted in unicorn on a recorded stream."""

from __future__ import annotations

import os
import shutil

import numpy as np
import pytest

from tinydrive.car.firmware import ControllerSettings
from tinydrive.link import Command, Decoder, Sample
from tinydrive.nets.models import build
from tinydrive.quant.quantize import quantize
from tinydrive.sim.world import VectorWorld, WorldConfig

IN_CI = os.environ.get("CI", "").lower() == "true"
pytestmark = pytest.mark.skipif((shutil.which("arm-none-eabi-gcc") is None or shutil.which("qemu-system-arm") is None)
                                and not IN_CI, reason="needs gcc-arm-none-eabi and qemu-system-arm (required in CI)")
LINES = np.random.default_rng(0).integers(0, 256, (64, 143)).astype(np.uint8)
SETTINGS = ControllerSettings(driver="student")


@pytest.fixture(scope="module")
def model():
    return quantize(build("vnn1", seed=1), LINES)


@pytest.fixture(scope="module")
def recorded(model):
    """A drive of the QEMU car (the controller and the accelerator): what its world link carried each way, and
    what its PC link carried to the PC."""
    from tinydrive.car.qemu import QemuCar, QemuDrive

    with QemuCar(model, SETTINGS, record=True) as car:
        drive = QemuDrive(car, VectorWorld(1, WorldConfig(), seed=3))
        drive.reset()
        for _ in range(60):
            drive.step()
        return car.recorded()


def _messages(stream: bytes, kind) -> list:
    return [f.message for f in Decoder().feed_frames(stream) if isinstance(f.message, kind)]


@pytest.mark.parametrize("board", ["frdm-k64f", "nucleo-l476rg"])
def test_each_board_image_answers_a_recorded_stream_as_the_qemu_car_did_byte_for_byte(model, recorded, board,
                                                                                     tmp_path):
    from tinydrive.car.boards import build_board, run_board

    from tinydrive.link import ControllerStatus, GetStatus, encode

    firmware = build_board(model, SETTINGS, board, tmp_path)
    run = run_board(firmware, recorded["world_in"] + encode(GetStatus(), 0))
    sent = run.sent
    # every COMMAND, frame for frame (the settling ones and the 61 of the drive), then its counters
    n = len(recorded["world_out"])
    assert sent["world"][:n] == recorded["world_out"] and len(_messages(sent["world"], Command)) == 40 + 61
    (status,) = _messages(sent["world"][n:], ControllerStatus)
    # its SysTick ticked (the model takes the exception) and the uptime it reports counts the ticks
    assert run.systick_interrupts > 100 and 0.9 * run.systick_interrupts < status.uptime_ms <= run.systick_interrupts
    assert status.frames_lost == 0 and status.predictions == 61 and status.samples == len(_messages(sent["pc"], Sample))
    # the SAMPLEs (the QEMU car's PC link also carried the model update's replies, which take sequence numbers)
    samples = _messages(sent["pc"], Sample)
    assert samples and samples == _messages(recorded["pc_out"], Sample)
    assert firmware.bin.stat().st_size > 10_000


def test_the_board_images_have_their_boards_memory_maps_and_the_k64fs_flash_configuration(model, tmp_path):
    from tinydrive.car.boards import build_board
    from tinydrive.targets.cycles import read_elf

    k64 = build_board(model, SETTINGS, "frdm-k64f", tmp_path / "k64")
    image = k64.bin.read_bytes()
    assert image[0x400:0x410] == bytes([0xFF] * 12 + [0xFE, 0xFF, 0xFF, 0xFF])  # unsecured, nothing protected
    stack, reset = int.from_bytes(image[0:4], "little"), int.from_bytes(image[4:8], "little")
    assert stack == 0x20030000 and 0x410 <= reset & ~1 < 0x100000  # the top of SRAM_U; code above the field
    l4 = build_board(model, SETTINGS, "nucleo-l476rg", tmp_path / "l4")
    symbols = read_elf(l4.elf).symbols
    assert int.from_bytes(l4.bin.read_bytes()[0:4], "little") == 0x20018000  # the top of SRAM1
    assert 0x08000000 <= symbols["td_reset"] < 0x08100000
