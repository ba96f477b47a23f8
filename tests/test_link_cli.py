"""`tinydrive link` as a user runs it: a bench device on a pseudo-terminal, updated, asked, rolled back."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from tinydrive.link.transport import open_pty
from tinydrive.nets.models import build
from tinydrive.quant.quantize import quantize


def _quantized(tmp_path, name: str, seed: int):
    lines = np.random.default_rng(seed).integers(0, 256, (64, 143)).astype(np.uint8)
    return quantize(build(name, seed=seed), lines).save(tmp_path / f"{name}-{seed}.int8.safetensors")


def _tinydrive(*args: str, check: bool = True) -> subprocess.CompletedProcess:
    done = subprocess.run([sys.executable, "-m", "tinydrive.cli", *args], capture_output=True, text=True, timeout=120)
    if check:
        assert done.returncode == 0, done.stderr
    return done


class _Device:
    def __init__(self, *args: str):
        self.process = subprocess.Popen([sys.executable, "-m", "tinydrive.cli", "link", "device", *args],
                                        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        self.path = self.process.stdout.readline().strip()
        assert self.path.startswith("/dev/"), (self.path, self.process.stderr.read() if self.process.poll() else "")
        self.banner = self.process.stdout.readline().strip()

    def stop(self) -> None:
        self.process.terminate()
        self.process.wait(20)


@pytest.fixture()
def models(tmp_path):
    return {"v1": _quantized(tmp_path, "vnn1", 1), "v2": _quantized(tmp_path, "vnn1", 2),
            "other": _quantized(tmp_path, "vnn2", 3)}


def test_a_bench_device_is_updated_asked_and_rolled_back_and_keeps_its_flash_across_runs(tmp_path, models):
    flash = tmp_path / "car.flash"
    device = _Device("--network", "vnn1", "--flash", str(flash), "--factory", str(models["v1"]))
    try:
        assert "slot 0 version 1" in device.banner
        status = json.loads(_tinydrive("link", "status", device.path, "--json").stdout)
        assert set(status) == {"active_slot", "update_state", "active_version", "other_version", "lines",
                               "predictions", "frames_ok", "frames_rejected", "updates", "uptime_ms"}
        assert (status["active_slot"], status["active_version"], status["other_version"]) == (0, 1, 0)
        sent = json.loads(_tinydrive("link", "send-model", str(models["v2"]), device.path, "--json", "-q").stdout)
        assert sent["version"] == 2 and sent["status"]["active_slot"] == 1 and sent["resent"] == 0
        status = json.loads(_tinydrive("link", "status", device.path, "--json").stdout)
        assert (status["active_slot"], status["active_version"], status["other_version"]) == (1, 2, 1)
        assert "version 1 active" in _tinydrive("link", "rollback", device.path).stdout
        status = json.loads(_tinydrive("link", "status", device.path, "--json").stdout)
        assert (status["active_slot"], status["active_version"], status["other_version"]) == (0, 1, 2)
        refused = _tinydrive("link", "send-model", str(models["other"]), device.path, "--version", "3", "-q",
                             check=False)
        assert refused.returncode == 1 and "layers (the image's header: network is not the firmware's)" in \
            refused.stderr, refused.stderr
        status = json.loads(_tinydrive("link", "status", device.path, "--json").stdout)
        # the refused transfer overwrote the inactive slot (version 2); version 1 keeps running
        assert (status["active_slot"], status["active_version"], status["other_version"]) == (0, 1, 0)
    finally:
        device.stop()
    kept = flash.read_bytes()
    lost = subprocess.run([sys.executable, "-m", "tinydrive.cli", "link", "device", "--network", "vnn1", "--flash",
                           str(flash), "--factory", str(models["v2"]), "--seconds", "1"], capture_output=True,
                          text=True, timeout=60)
    assert lost.returncode == 1 and "holds version 1 in slot 0 already" in lost.stderr, lost.stderr
    assert flash.read_bytes() == kept  # nothing stored is lost to a factory image
    again = _Device("--network", "vnn1", "--flash", str(flash))
    try:
        status = json.loads(_tinydrive("link", "status", again.path, "--json").stdout)
        assert (status["active_slot"], status["active_version"], status["other_version"]) == (0, 1, 0)
    finally:
        again.stop()


def test_link_commands_name_a_port_that_does_not_answer(tmp_path):
    device = _Device("--network", "vnn1")
    try:
        done = _tinydrive("link", "status", "/dev/does-not-exist", check=False)
        assert done.returncode == 1 and "/dev/does-not-exist" in done.stderr
        silent = open_pty()  # a port nobody answers on
        done = _tinydrive("link", "status", silent.name, "--timeout", "0.2", check=False)
        silent.close()
        assert done.returncode == 1 and "no STATUS answered GET_STATUS in 4 tries" in done.stderr, done.stderr
        status = json.loads(_tinydrive("link", "status", device.path, "--json").stdout)
        assert status["active_slot"] == 255 and status["active_version"] == 0  # a fresh device holds no model
    finally:
        device.stop()


def test_link_relay_carries_a_link_through_a_faulty_wire_and_counts_what_it_damaged(tmp_path, models):
    device = _Device("--network", "vnn1", "--factory", str(models["v1"]))
    relay = subprocess.Popen([sys.executable, "-m", "tinydrive.cli", "link", "relay", device.path, "--faults", "0.003",
                              "--seed", "2", "--seconds", "60", "--json"], stdout=subprocess.PIPE,
                             stderr=subprocess.PIPE, text=True)
    try:
        far = relay.stdout.readline().strip()
        sent = json.loads(_tinydrive("link", "send-model", str(models["v2"]), far, "--json", "-q",
                                     "--timeout", "0.5").stdout)
        assert sent["status"]["active_version"] == 2
    finally:
        relay.send_signal(2)  # Ctrl-C: the relay prints its counts
        try:
            out, errors = relay.communicate(timeout=30)
        finally:
            relay.kill()
            device.stop()
    counts = json.loads(out)
    assert counts["bytes"]["b->a"] >= 1208 and counts["bytes"]["a->b"] > 0, errors
    assert sum(sum(kinds.values()) for kinds in counts["faults"].values()) > 0
