"""The int8 models as Cortex-M4 firmware, booted on QEMU's mps2-an386: the host engine's logits, bit for bit."""

from __future__ import annotations

import os
import shutil

import numpy as np
import pytest

from tinydrive.errors import ConfigError, TargetError
from tinydrive.nets import MODEL_NAMES
from tinydrive.quant import QuantConfig, quantize
from tinydrive.quant import run as run_int8
from tinydrive.targets import FirmwareConfig, build_firmware, run_qemu

HAVE_TOOLS = shutil.which("arm-none-eabi-gcc") is not None and shutil.which("qemu-system-arm") is not None
needs_tools = pytest.mark.skipif(not HAVE_TOOLS and os.environ.get("CI") != "true",
                                 reason="needs gcc-arm-none-eabi and qemu-system-arm (installed by .ci/run)")


@needs_tools
@pytest.mark.parametrize("scheme", ["tflite", "pow2"])
@pytest.mark.parametrize("name", MODEL_NAMES)
def test_the_dsp_and_the_plain_c_firmwares_equal_the_host_engine_on_the_whole_dset10_test_set(name, scheme, trained,
                                                                                               dset10, tmp_path):
    q = quantize(trained[name], dset10.split("training").lines, QuantConfig(scheme=scheme))
    test = dset10.split("test")
    assert len(test) == 2466
    host = run_int8(q, test.lines)
    dsp = run_qemu(build_firmware(q, tmp_path / "dsp", FirmwareConfig(backend="tinydrive")), test.lines)
    plain = run_qemu(build_firmware(q, tmp_path / "plain", FirmwareConfig(backend="reference")), test.lines)
    assert np.array_equal(plain, host)
    assert np.array_equal(dsp, plain)  # the DSP kernels equal the plain generated C, every logit


@needs_tools
@pytest.mark.parametrize("scheme", ["tflite", "pow2"])
def test_the_dsp_kernels_hold_on_extreme_lines(scheme, trained, dset10, tmp_path):
    # saturated, black, alternating and random lines push the accumulators to their ends and every rounding
    # case of the requantization identities the DSP kernels use
    rng = np.random.default_rng(7)
    lines = np.concatenate([np.zeros((1, 143)), np.full((1, 143), 255), np.tile([0, 255], (2, 72))[:, :143],
                            rng.integers(0, 256, size=(500, 143))]).astype(np.uint8)
    for name in ("vnn4", "lenet5"):
        q = quantize(trained[name], dset10.split("training").lines, QuantConfig(scheme=scheme))
        got = run_qemu(build_firmware(q, tmp_path / f"{name}-fw", FirmwareConfig(backend="tinydrive", opt="-Os")),
                       lines)
        assert np.array_equal(got, run_int8(q, lines))


@needs_tools
@pytest.mark.parametrize("name", MODEL_NAMES)
def test_cmsis_nn_gives_the_engines_logits_bit_for_bit_on_the_whole_dset10_test_set(name, trained, dset10, tmp_path):
    q = quantize(trained[name], dset10.split("training").lines, QuantConfig(scheme="tflite"))
    firmware = build_firmware(q, tmp_path / "fw", FirmwareConfig(backend="cmsis-nn"))
    test = dset10.split("test")
    assert np.array_equal(run_qemu(firmware, test.lines), run_int8(q, test.lines))


@needs_tools
def test_cmsis_nn_refuses_a_pow2_model_and_names_a_missing_source_folder(trained, dset10, tmp_path):
    q = quantize(trained["vnn1"], dset10.split("training").lines, QuantConfig(scheme="pow2"))
    with pytest.raises(TargetError, match="the cmsis-nn backend needs a model of the tflite scheme"):
        build_firmware(q, tmp_path / "fw", FirmwareConfig(backend="cmsis-nn"))
    q = quantize(trained["vnn1"], dset10.split("training").lines, QuantConfig(scheme="tflite"))
    with pytest.raises(TargetError, match=r"nowhere: no CMSIS-NN here .*pass --cmsis-nn DIR or set TINYDRIVE_CMSIS_NN"):
        build_firmware(q, tmp_path / "fw2", FirmwareConfig(backend="cmsis-nn", cmsis_nn=str(tmp_path / "nowhere")))


@needs_tools
def test_a_firmware_that_hangs_is_stopped_by_the_budget(trained, dset10, tmp_path):
    q = quantize(trained["vnn1"], dset10.split("training").lines, QuantConfig())
    firmware = build_firmware(q, tmp_path / "fw", FirmwareConfig(backend="reference", opt="-Os"))
    with pytest.raises(TargetError, match=r"the firmware did not finish within 0 s in QEMU \(2466 lines\); stopped"):
        run_qemu(firmware, dset10.split("test").lines, timeout_s=0.05)


def test_unknown_backends_and_levels_and_missing_tools_are_named(monkeypatch):
    with pytest.raises(ConfigError, match="backend 'x-cube-ai': expected one of reference, tinydrive, cmsis-nn"):
        FirmwareConfig(backend="x-cube-ai")
    with pytest.raises(ConfigError, match="opt '-O3': expected one of -O2, -Os"):
        FirmwareConfig(opt="-O3")
    monkeypatch.setenv("PATH", "/nonexistent")
    from tinydrive.targets.firmware import cross_compiler
    from tinydrive.targets.qemu import qemu_binary

    with pytest.raises(TargetError, match=r"install Debian's gcc-arm-none-eabi"):
        cross_compiler()
    with pytest.raises(TargetError, match=r"install Debian's qemu-system-arm"):
        qemu_binary()


@needs_tools
def test_the_cli_builds_and_runs_a_quantized_run(tmp_path, capsys):
    import json

    from conftest import make_tree
    from test_hardening import run_cli
    from tinydrive.data import LoadConfig, load_dataset
    from tinydrive.quant.store import quantize_run
    from tinydrive.train import TrainConfig, preset, train

    toy = make_tree(tmp_path / "Toy", {"training": 20, "test": 5})
    data = load_dataset(toy, LoadConfig(cache=False))
    run = train(TrainConfig(model="vnn2", seeds=(0,), schedule=preset("fast", epochs=2)), data, tmp_path / "run",
                progress=False)
    quantize_run(run, data, QuantConfig(), tmp_path / "q")
    code, out, err = run_cli(capsys, "targets", "run", tmp_path / "q", "--data", toy, "--json")
    assert code == 0, err
    report = json.loads(out)
    assert report["n"] == 35 and report["equal_to_host"] is True and report["lines_differing"] == 0
    # the measured stack is real (painted at reset, found by its high-water mark) and every size is counted
    assert 64 <= report["stack_bytes"] < 65536 and report["rom_bytes"] > 1000
    assert report["ram_bytes"] > report["stack_bytes"] and report["fits"] == {"stm32l476": True, "k64f": True}
    code, out, err = run_cli(capsys, "targets", "build", tmp_path / "q", "--out", tmp_path / "fw", "--opt", "-Os")
    assert code == 0 and (tmp_path / "fw" / "fw.elf").read_bytes()[:4] == b"\x7fELF"
    code, out, err = run_cli(capsys, "targets", "build", tmp_path / "q", "--out", tmp_path / "fw")
    assert code == 1 and "fw" in err  # an output that already holds something is refused
    code, out, err = run_cli(capsys, "targets", "run", tmp_path / "q", "--data", toy, "--backend", "gap8")
    assert code != 0 and "gap8" in err


def test_a_model_too_big_for_a_board_does_not_fit_and_an_unknown_board_is_named():
    from tinydrive.targets.memory import Memory

    big = Memory(rom_bytes=2 * 1024 * 1024, static_ram_bytes=1000, stack_bytes=100, harness_bytes=0)
    assert not big.fits("stm32l476") and not big.fits("k64f")
    ram_heavy = Memory(rom_bytes=1000, static_ram_bytes=200 * 1024, stack_bytes=100, harness_bytes=0)
    assert not ram_heavy.fits("stm32l476") and ram_heavy.fits("k64f")  # 128 KB against 256 KB of SRAM
    with pytest.raises(ConfigError, match="board 'gap9': expected one of stm32l476, k64f"):
        big.fits("gap9")
