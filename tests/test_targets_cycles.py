"""Cycles on an emulated Cortex-M4 (unicorn), the latency/energy models, check-paper, the Pareto front, the CVA in C."""

from __future__ import annotations

import json
import os
import shutil
import subprocess

import numpy as np
import pytest

from tinydrive.errors import ConfigError, TargetError
from tinydrive.nets import MODEL_NAMES
from tinydrive.quant import QuantConfig, quantize
from tinydrive.quant import run as run_int8
from tinydrive.targets import FirmwareConfig, build_firmware

HAVE_TOOLS = shutil.which("arm-none-eabi-gcc") is not None and shutil.which("qemu-system-arm") is not None
needs_tools = pytest.mark.skipif(not HAVE_TOOLS and os.environ.get("CI") != "true",
                                 reason="needs gcc-arm-none-eabi and qemu-system-arm (installed by .ci/run)")


def _assemble(tmp_path, text: str) -> bytes:
    """Thumb-2 machine code of ``text`` (GNU as syntax), through arm-none-eabi-as and objcopy."""
    src, obj, raw = tmp_path / "a.s", tmp_path / "a.o", tmp_path / "a.bin"
    src.write_text(".syntax unified\n.thumb\n" + text + "\n")
    subprocess.run(["arm-none-eabi-as", "-mcpu=cortex-m4", "-mthumb", "-mfpu=fpv4-sp-d16", str(src), "-o", str(obj)], check=True)
    subprocess.run(["arm-none-eabi-objcopy", "-O", "binary", "-j", ".text", str(obj), str(raw)], check=True)
    return raw.read_bytes()


@needs_tools
def test_the_timing_table_prices_what_the_cortex_m4_trm_says(tmp_path):
    import capstone

    from tinydrive.targets.cycles import price_block

    md = capstone.Cs(capstone.CS_ARCH_ARM, capstone.CS_MODE_THUMB | capstone.CS_MODE_MCLASS)
    md.detail = True

    def cycles(text: str) -> int:
        segments, _classes, _n, _last = price_block(md, _assemble(tmp_path, text), 0)
        return sum(c for _s, c in segments)

    assert cycles("ldr r0, [r1]") == 2
    assert cycles("ldr r0, [r1]\nldr r2, [r1, #4]\nldr r3, [r1, #8]") == 4  # back-to-back loads pipeline
    assert cycles("ldr r0, [r1]\nsmlad r3, r0, r2, r3\nldr r2, [r1, #4]") == 5  # a MAC between: no pipelining
    assert cycles("smlad r0, r1, r2, r0\nsxtb16 r3, r4\nssat r5, #8, r6\nmul r7, r8, r9") == 4
    assert cycles("str r0, [r1]\nstrd r2, r3, [r1, #8]\nldrd r4, r5, [r1]") == 7
    assert cycles("push {r4, r5, r6, r7, lr}") == 6
    assert cycles("pop {r4, r5, pc}") == 4 + 2  # 1 + N, and the pipeline refill of a branch
    assert cycles("adds r1, r1, #4\nldr r0, [r1]") == 1 + 2 + 1  # the address waits for the add
    assert cycles("ldr r0, [r1], #4\nldr r2, [r1]") == 3  # a load's own write-back does not stall the next
    assert cycles("bl 0x100") == 3 and cycles("b 0x100") == 3 and cycles("bne 0x100") == 1  # taken: added later
    assert cycles("vadd.f32 s0, s1, s2\nvmla.f32 s0, s1, s2\nvdiv.f32 s0, s1, s2") == 1 + 3 + 14


@needs_tools
@pytest.mark.parametrize("backend", ["tinydrive", "cmsis-nn", "reference"])
def test_unicorn_runs_the_qemu_image_and_its_logits_equal_the_host(backend, trained, dset10, tmp_path):
    from tinydrive.targets.cycles import count_cycles

    q = quantize(trained["vnn2"], dset10.split("training").lines, QuantConfig(scheme="tflite"))
    lines = dset10.split("test").lines[:24]
    count = count_cycles(build_firmware(q, tmp_path / "fw", FirmwareConfig(backend=backend)), lines)
    assert np.array_equal(count.logits, run_int8(q, lines))
    # one stage per marker: the input, each layer (DSP: a conv and its pool together), the output
    stages = set(count.stages)
    assert {"in", "out"} <= stages and "L0" in stages and ("L1" in stages) == (backend != "tinydrive")
    assert count.cycles == pytest.approx(sum(count.stages.values())) and count.cycles > 1000
    assert 64 <= count.stack_bytes < 65536
    assert count.classes["mac"] > 0 if backend != "reference" else count.classes["load"] > 0


@needs_tools
def test_a_hanging_firmware_is_stopped_by_the_instruction_budget(trained, dset10, tmp_path):
    from tinydrive.targets.cycles import count_cycles

    q = quantize(trained["vnn1"], dset10.split("training").lines, QuantConfig())
    firmware = build_firmware(q, tmp_path / "fw", FirmwareConfig(backend="reference"))
    with pytest.raises(TargetError, match=r"did not finish within 5,000 instructions in unicorn \(3 lines\); stopped"):
        count_cycles(firmware, dset10.split("test").lines[:3], max_instructions=5000)


@needs_tools
def test_our_dsp_kernels_take_fewer_cycles_than_cmsis_nn_on_every_network(trained, dset10):
    from tinydrive.targets.estimate import measure

    lines = dset10.split("test").lines[:2]
    for name in MODEL_NAMES:
        q = quantize(trained[name], dset10.split("training").lines, QuantConfig(scheme="tflite"))
        ours, arm = measure(q, "tinydrive", lines), measure(q, "cmsis-nn", lines)
        assert ours.equal_to_host and arm.equal_to_host
        assert ours.count.cycles < arm.count.cycles, name
        # and with the flash wait states of both boards
        assert ours.count.cycles + ours.count.wait_cycles(4) < arm.count.cycles + arm.count.wait_cycles(4), name
    # VNN4's convolutions: the DSP kernel's MAC rate (the figures of docs/targets.md)
    q = quantize(trained["vnn4"], dset10.split("training").lines, QuantConfig(scheme="tflite"))
    ours = measure(q, "tinydrive", lines)
    assert ours.count.stages["L2"] < 107520 / 0.85  # the 32->16 conv (and its pool): over 0.85 MAC/cycle


@needs_tools
def test_estimate_rows_cover_every_target_and_backend_and_bad_requests_are_named(trained, dset10):
    from tinydrive.targets.estimate import estimate

    lines = dset10.split("test").lines[:2]
    q = quantize(trained["vnn2"], dset10.split("training").lines, QuantConfig(scheme="tflite"))
    rows = estimate([q], lines=lines, layers=True)
    summary = [r for r in rows if "stage" not in r]
    pairs = {(r["mcu"], r["backend"]) for r in summary}
    assert pairs == {("stm32l476", b) for b in ("tinydrive", "cmsis-nn", "x-cube-ai", "reference")} | \
        {("k64f", b) for b in ("tinydrive", "cmsis-nn", "reference")} | {("gap8", "pulp-nn"), ("gap8", "pulp-nn-1core")}
    for r in summary:
        assert {"model", "scheme", "mcu", "backend", "measured", "cycles", "latency_ms", "energy_uj",
                "macs_per_cycle", "rom_bytes", "ram_bytes"} <= set(r)
        assert r["measured"] == (r["backend"] in ("tinydrive", "cmsis-nn", "reference"))
        assert r["latency_ms"] > 0 and r["energy_uj"] > 0
        if r["measured"]:
            assert r["equal_to_host"] is True and r["fits"] is True
    by = {(r["mcu"], r["backend"]): r for r in summary}
    # the same firmware on both Cortex-M4s: same core cycles, latency scaled by the clocks
    assert by[("k64f", "cmsis-nn")]["core_cycles"] == by[("stm32l476", "cmsis-nn")]["core_cycles"]
    assert by[("k64f", "tinydrive")]["latency_ms"] < by[("stm32l476", "tinydrive")]["latency_ms"]
    # X-CUBE-AI: CMSIS-NN's measured latency times the calibrated 1.278
    assert by[("stm32l476", "x-cube-ai")]["latency_ms"] == pytest.approx(
        1.278 * by[("stm32l476", "cmsis-nn")]["latency_ms"])
    layer_rows = [r for r in rows if "stage" in r and (r["mcu"], r["backend"]) == ("k64f", "tinydrive")]
    assert sum(r["macs"] for r in layer_rows) == 4032  # VNN2's MACs, all attributed to stages
    p2 = quantize(trained["vnn2"], dset10.split("training").lines, QuantConfig(scheme="pow2"))
    assert not {r["backend"] for r in estimate([p2], lines=lines)} & {"cmsis-nn", "x-cube-ai"}
    with pytest.raises(TargetError, match="cmsis-nn needs a model of the tflite scheme"):
        estimate([p2], backends=("cmsis-nn",), lines=lines)
    with pytest.raises(ConfigError, match="mcu 'esp32': expected one of stm32l476, k64f, gap8"):
        estimate([q], mcus=("esp32",), lines=lines)
    with pytest.raises(ConfigError, match="backend 'tflm': expected one of cmsis-nn, pulp-nn"):
        estimate([q], backends=("tflm",), lines=lines)


@needs_tools
def test_check_paper_puts_every_figure_beside_ours_and_keeps_the_calibration_apart():
    from tinydrive.targets.paper import check_paper

    rows = {r.figure: r for r in check_paper(cva_ms=None)}
    calibration = {f for f, r in rows.items() if r.calibration}
    assert calibration == {"VNN4 on GAP8 energy", "VNN4 on GAP8 vs VNN2 on K64F energy (-65.2 %)",
                           "VNN2 on STM32L476 energy = VNN4 on GAP8 (18.9 uJ)",
                           "X-CUBE-AI vs CMSIS-NN on STM32L476 (up to 27.8 % slower)"}
    for f in calibration:
        assert rows[f].ratio == pytest.approx(1.0, rel=1e-6)  # a calibration figure is met by construction
    # what docs/targets.md states: every other figure within +-25 % of the paper's (the under-1 ms one a bound),
    # except the paper's -13.5 %, which contradicts its own "all VNNs under 1 ms"
    inconsistent = "VNN4 on GAP8 latency vs VNN2 on STM32L476 (-13.5 %)"
    for f, r in rows.items():
        if f not in calibration and f != inconsistent:
            assert r.within, (f, r.ours, r.paper)
    assert not rows[inconsistent].within


@needs_tools
def test_the_cva_in_c_equals_the_python_expert_on_the_published_test_streams(tmp_path):
    from tinydrive.expert.cva import CVA
    from tinydrive.targets.cva_c import _dset10_streams, build_cva_firmware, cva_cycles, decode_cva_output
    from tinydrive.targets.qemu import run_qemu

    cva, streams = _dset10_streams()
    firmware = build_cva_firmware(cva, tmp_path / "cva")
    frames = 0
    for stream in streams:
        ref = CVA(1, cva.config)
        ref.gain = cva.gain.copy()
        expected = [ref.update(line[None, :]) for line in stream]
        states, centres = decode_cva_output(run_qemu(firmware, stream))
        assert np.array_equal(states, [s[0] for s, _c in expected])
        assert np.array_equal(centres, [c[0] for _s, c in expected], equal_nan=True)
        frames += len(stream)
    assert frames == 2466
    count = cva_cycles()
    assert count is not None and count.classes["fpu"] > 0 and 5_000 < count.cycles < 1_000_000


@needs_tools
def test_the_cli_estimates_prints_the_constants_and_draws_the_pareto_front(trained, dset10, tmp_path, capsys):
    from test_hardening import run_cli
    from tinydrive.quant.store import quantize_run
    from tinydrive.train import TrainConfig, preset, train

    quantized = []
    for name in ("vnn2", "vnn4"):
        run = train(TrainConfig(model=name, seeds=(0,), schedule=preset("fast", epochs=2)), dset10,
                    tmp_path / name, progress=False)
        quantize_run(run, dset10, QuantConfig(), tmp_path / f"{name}-q")
        quantized.append(tmp_path / f"{name}-q")
    code, out, err = run_cli(capsys, "targets", "estimate", quantized[0], "--mcu", "k64f", "--mcu", "gap8",
                             "--layers", "--json")
    assert code == 0, err
    rows = json.loads(out)
    assert {r["mcu"] for r in rows} == {"k64f", "gap8"} and any("stage" in r for r in rows)
    code, out, err = run_cli(capsys, "targets", "constants", "--json")
    assert code == 0, err
    table = json.loads(out)
    assert {c["kind"] for c in table} == {"sourced", "derived", "assumed", "calibrated"}
    assert all(c["source"] for c in table) and {"gap8.power_w", "k64f.power_w"} <= {c["name"] for c in table}
    code, out, err = run_cli(capsys, "targets", "pareto", *quantized, "--out", tmp_path / "fig", "-q")
    assert code == 0, err
    png, csv = tmp_path / "fig" / "pareto.png", tmp_path / "fig" / "pareto.csv"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    lines = csv.read_text().splitlines()
    assert len(lines) == 1 + 2 * 9  # two models x the nine target/backend pairs
    assert any(line.endswith("True") for line in lines[1:])
    code, out, err = run_cli(capsys, "targets", "estimate", quantized[0], "--mcu", "gap9")
    assert code == 1 and "mcu 'gap9': expected one of stm32l476, k64f, gap8" in err
