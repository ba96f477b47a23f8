"""The car's accelerator as firmware on QEMU's mps2-an386, reached only over its UART (a UNIX socket)."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys

import numpy as np
import pytest

from tinydrive.link import Line, Prediction
from tinydrive.link.image import model_image
from tinydrive.link.transport import open_endpoint
from tinydrive.link.update import get_status, rollback, send_model
from tinydrive.nets.models import build
from tinydrive.quant.engine import run
from tinydrive.quant.quantize import quantize

IN_CI = os.environ.get("CI", "").lower() == "true"
pytestmark = pytest.mark.skipif((shutil.which("arm-none-eabi-gcc") is None or shutil.which("qemu-system-arm") is None)
                                and not IN_CI, reason="needs gcc-arm-none-eabi and qemu-system-arm (required in CI)")
LINES = np.random.default_rng(0).integers(0, 256, (64, 143)).astype(np.uint8)


@pytest.fixture(scope="module")
def firmware(tmp_path_factory):
    from tinydrive.targets.accelerator import build_accelerator

    return build_accelerator("vnn1", tmp_path_factory.mktemp("accelerator"))


def _predictions(endpoint, lines, wait_s: float = 10.0) -> list[Prediction]:
    got: list[Prediction] = []
    for i, line in enumerate(lines):
        endpoint.send(Line(frame_id=100 + i, camera=1, exposure_ms=1.0, pixels=bytes(line)))
        frames = endpoint.receive(wait_s, until=lambda f: isinstance(f.message, Prediction))
        got += [f.message for f in frames if isinstance(f.message, Prediction)]
    return got


def test_the_accelerator_on_qemu_is_updated_over_its_uart_and_answers_each_line_with_the_engines_logits(firmware):
    from tinydrive.targets.accelerator import Board

    first, second = (quantize(build("vnn1", seed=s), LINES) for s in (1, 2))
    with Board(firmware) as board, open_endpoint(board.url(0)) as endpoint:
        assert get_status(endpoint, timeout_s=5).active_slot == 255  # a fresh board: no model yet
        for version, model in ((1, first), (2, second)):
            result = send_model(endpoint, model_image(model), version=version)
            assert (result.status.active_version, result.resent) == (version, 0)
            predictions = _predictions(endpoint, LINES[:8])
            assert [p.frame_id for p in predictions] == list(range(100, 108))
            assert [p.model_version for p in predictions] == [version] * 8
            assert np.array_equal(np.array([p.logits for p in predictions]), run(model, LINES[:8]))
        assert rollback(endpoint, timeout_s=5) == 1
        assert _predictions(endpoint, LINES[:1])[0].model_version == 1
        assert board.alive()


def test_link_status_reaches_the_emulated_accelerator_by_its_unix_socket_url(firmware):
    from tinydrive.targets.accelerator import Board

    with Board(firmware) as board:
        done = subprocess.run([sys.executable, "-m", "tinydrive.cli", "link", "status", board.url(0), "--json"],
                              capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr
    assert json.loads(done.stdout)["active_slot"] == 255


def test_a_drive_with_the_student_on_the_emulated_accelerator_equals_the_in_process_drive_state_for_state():
    from tinydrive.car.emulated import emulated_student_laps
    from tinydrive.car.testdrive import student_laps
    from tinydrive.deploy.host import int8_predictor
    from tinydrive.sim.world import WorldConfig

    model = quantize(build("vnn1", seed=1), LINES)
    world = WorldConfig()
    emulated = emulated_student_laps(model, world, seed=3, laps=1, max_lap_s=1.0)
    in_process = student_laps(int8_predictor(model), world, 1, 3, 1, 1.0)
    link = emulated.pop("accelerator")
    emulated.pop("seconds"), in_process.pop("seconds")
    assert emulated == in_process and emulated["steps"] == 400
    assert link["lines"] == emulated["steps"] + 1 and link["transfer"]["resent"] == 0


def test_a_model_update_through_a_wire_that_damages_bytes_arrives_whole_and_nothing_damaged_is_taken(firmware):
    from tinydrive.link.relay import Relay
    from tinydrive.link.transport import open_port, open_pty
    from tinydrive.link.update import UpdateConfig
    from tinydrive.targets.accelerator import Board

    model = quantize(build("vnn1", seed=4), LINES)
    image = model_image(model)
    with Board(firmware) as board:
        near = open_pty()
        relay = Relay(open_port(board.url(0)), near, rate=2e-3, seed=1).start()
        with open_endpoint(near.name) as endpoint:
            result = send_model(endpoint, image, version=1, config=UpdateConfig(timeout_s=0.5, retries=8))
            status = get_status(endpoint, timeout_s=0.5, retries=8)
            predictions = _predictions(endpoint, LINES[:5], wait_s=1.0)
        counts = relay.stop()
        near.close()
    damaged = sum(sum(kinds.values()) for kinds in counts.faults.values())
    assert damaged > 0 and relay.error is None  # the wire did damage the exchange
    assert status.active_version == 1  # MODEL_END verified the whole image's CRC on the device before it
    assert status.frames_rejected + result.resent > 0  # the damage was caught (refused frames, asked again)
    for p in predictions:  # whatever arrived is exactly the engine's answer for its line
        assert np.array_equal(np.array(p.logits), run(model, LINES[p.frame_id - 100:p.frame_id - 99])[0])



@pytest.mark.parametrize("network", ["vnn1", "vnn2", "vnn3", "vnn4", "lenet5"])
def test_the_accelerators_dsp_kernels_with_tables_from_the_image_equal_the_engine_in_both_schemes(network, tmp_path):
    from tinydrive.quant import QuantConfig
    from tinydrive.targets.cycles import count_cycles
    from tinydrive.targets.accelerator import build_runtime_dsp_firmware

    lines = LINES[:8]
    for scheme in ("pow2", "tflite"):
        model = quantize(build(network, seed=3), LINES, QuantConfig(scheme=scheme))
        count = count_cycles(build_runtime_dsp_firmware(model, tmp_path / scheme), lines)
        # the image prepared on the device (a refused one gives logits of -101 or -102 everywhere)
        assert np.array_equal(count.logits, run(model, lines)), (network, scheme)
        assert count.stages["prepare"] > count.cycles * 0.02  # the tables were filled, once


def test_a_board_waits_for_a_socket_that_listens_not_one_only_bound(tmp_path):
    """QEMU binds its UART's socket before it listens: a client in between is refused. ``_listening`` tells
    the two apart from the kernel's table (a directory with a space in its name too)."""
    import socket

    from tinydrive.targets.accelerator import _listening

    folder = tmp_path / "a board"
    folder.mkdir()
    path = folder / "uart0.sock"
    assert not _listening([path])  # not there yet
    server = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    try:
        server.bind(str(path))
        assert not _listening([path])  # bound, its file there, not listening
        server.listen(1)
        assert _listening([path])
    finally:
        server.close()
