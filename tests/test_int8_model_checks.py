"""An int8 model file is checked against its own layer table and its network when it is loaded (issue 19, 7-8).

Every case edits one field or tensor of a real quantized run the way a hand edit or a damaged file would,
then runs the CLI: one ``error:`` line naming the file, the layer (index and kind), the field with its
value and what was expected; never a run on a model the engine, the C code or the firmware would
compute differently, never an internal error. The last tests are about the targets commands: a
firmware that differs from the host fails ``targets run``, a failed ``targets build`` leaves nothing.
"""

from __future__ import annotations

import dataclasses
import json
import math
import shutil
from pathlib import Path

import numpy as np
import pytest
from safetensors import safe_open
from safetensors.numpy import load_file, save_file

from conftest import make_tree
from test_hardening import files_under, one_line_error, run_cli
from tinydrive.data import LoadConfig, load_dataset
from tinydrive.nets import MODEL_NAMES, build
from tinydrive.quant import QuantConfig, quantize
from tinydrive.quant import run as run_int8
from tinydrive.quant.arith import INT32_MAX
from tinydrive.quant.model import QuantModel

HAVE_TOOLS = shutil.which("arm-none-eabi-gcc") is not None and shutil.which("qemu-system-arm") is not None
needs_tools = pytest.mark.skipif(not HAVE_TOOLS, reason="needs gcc-arm-none-eabi and qemu-system-arm")
MODEL = "seed-0.int8.safetensors"


@pytest.fixture(scope="module")
def toy(tmp_path_factory) -> Path:
    """A small seven-state set (20 training and 5 test lines per state)."""
    return make_tree(tmp_path_factory.mktemp("toy") / "Toy", {"training": 20, "test": 5})


@pytest.fixture(scope="module")
def quantized(toy, tmp_path_factory) -> dict[str, Path]:
    """A vnn1 run briefly trained on the toy set, quantized in both schemes (scheme -> quantized run)."""
    from tinydrive.quant.store import quantize_run
    from tinydrive.train import TrainConfig, preset, train

    root = tmp_path_factory.mktemp("runs")
    data = load_dataset(toy, LoadConfig(cache=False))
    run = train(TrainConfig(model="vnn1", seeds=(0,), schedule=preset("fast", epochs=2)), data, root / "run",
                progress=False)
    for scheme in ("tflite", "pow2"):
        quantize_run(run, data, QuantConfig(scheme=scheme), root / scheme)
    return {scheme: root / scheme for scheme in ("tflite", "pow2")}


def edited(quantized_run: Path, out: Path, change) -> Path:
    """A copy of ``quantized_run`` whose model file is rewritten after ``change(tensors, structure)``."""
    shutil.copytree(quantized_run, out)
    model = out / MODEL
    with safe_open(str(model), "numpy") as fh:
        meta = dict(fh.metadata())
    tensors = load_file(str(model))
    structure = json.loads(meta["structure"])
    change(tensors, structure)
    save_file({k: np.ascontiguousarray(v) for k, v in tensors.items()}, str(model),
              metadata=meta | {"structure": json.dumps(structure)})
    return out


def header(index: int, **fields):
    def change(tensors, structure):
        structure["layers"][index].update(fields)
    return change


def tensor(name: str, edit):
    def change(tensors, structure):
        tensors[name] = edit(tensors[name])
    return change


def drop_last_layer(tensors, structure):
    last = len(structure["layers"]) - 1
    structure["layers"].pop()
    for key in [k for k in tensors if k.startswith(f"layers.{last}.")]:
        del tensors[key]


def swap_pool_and_conv(tensors, structure):
    structure["layers"][1], structure["layers"][2] = structure["layers"][2], structure["layers"][1]
    for key in [k for k in tensors if k.startswith("layers.2.")]:
        tensors["layers.1." + key.split(".")[-1]] = tensors.pop(key)


# (scheme, edit, what the error line must say after the file name, or the pieces it must hold);
# vnn1 is conv pool conv pool dense
CASES = {
    "conv weights of 3 taps under a kernel-5 header (ran and scored 43 %)":
        ("tflite", tensor("layers.0.weight", lambda w: w[:, :, :3]),
         "layer 0 (conv): weight shape (4, 1, 3), expected (4, 1, 5) from kernel 5"),
    "short dense weights (an internal error)":
        ("tflite", tensor("layers.4.weight", lambda w: w[:, :10]),
         "layer 4 (dense): weight shape (7, 10), expected (7, 52) from in_shape (4, 13)"),
    "a short dense bias (an internal error)":
        ("tflite", tensor("layers.4.bias", lambda b: b[:3]),
         "layer 4 (dense): bias shape (3,), expected (7,): one per output channel"),
    "a short requantization table":
        ("tflite", tensor("layers.2.multiplier", lambda m: m[:2]), "layer 2 (conv): multiplier shape (2,)"),
    "conv kernel 0": ("tflite", header(0, kernel=0), "layer 0 (conv): kernel 0, expected 5 (vnn1 layer 0: conv 1->4"),
    "pool kernel 0 (an internal error)":
        ("tflite", header(1, kernel=0),
         "layer 1 (pool): kernel 0, expected 5 (vnn1 layer 1: pool, kernel 5, stride 3)"),
    "conv stride 10^12 (an internal error)":
        ("tflite", header(0, stride=10**12), "layer 0 (conv): stride 1000000000000, expected 1"),
    "pool stride 10^12 (an internal error)":
        ("tflite", header(3, stride=10**12), "layer 3 (pool): stride 1000000000000, expected 3"),
    "in_shape 10^9 (reached gcc)":
        ("tflite", header(0, in_shape=[1, 10**9]), "layer 0 (conv): in_shape (1, 1000000000), expected (1, 143)"),
    "an out_shape that does not follow from the layer":
        ("tflite", header(2, out_shape=[4, 40]), "layer 2 (conv): out_shape (4, 40), expected (4, 41)"),
    "a layer table of the wrong length": ("tflite", drop_last_layer, "4 layers, expected the 5 of vnn1"),
    "layers in the wrong order": ("tflite", swap_pool_and_conv, "layer 1 (conv): kind conv, expected pool"),
    "a dense layer with a ReLU the network does not have":
        ("tflite", header(4, relu=True), "layer 4 (dense): relu True, expected False"),
    "relu that is not a boolean":
        ("tflite", header(0, relu="yes"), "field 'structure.layers[0].relu' = 'yes': expected true or false"),
    "a tflite shift of -100 (firmware and host differed on 134 of 140 lines)":
        ("tflite", tensor("layers.0.shift", lambda s: np.full_like(s, -100)),
         "layer 0 (conv): shift[0] -100, expected an integer from -31 to 30"),
    "a tflite left shift that overflows the int32 accumulator":
        ("tflite", tensor("layers.4.shift", lambda s: np.full_like(s, 30)),
         "layer 4 (dense): shift[0] 30, expected at most"),
    "a tflite multiplier that is not a Q31 in [0.5, 1)":
        ("tflite", tensor("layers.0.multiplier", lambda m: np.full_like(m, 5)),
         "layer 0 (conv): multiplier[0] 5, expected 0 or from 2^30 to 2^31-1"),
    "a bias that overflows the int32 accumulator":
        ("tflite", tensor("layers.4.bias", lambda b: np.full_like(b, INT32_MAX)),
         "layer 4 (dense): bias[0] 2147483647, expected a bias that keeps the int32 accumulator in range"),
    "act_min above act_max": ("tflite", header(2, act_min=100, act_max=-100),
                              "layer 2 (conv): act_min 100, expected "),
    "a clamp that is not the layer's ReLU (the .tflite would clamp at the zero point, the engine at 0)":
        ("tflite", header(0, act_min=0), ("layer 0 (conv): act_min 0, expected ", " (relu true, out_zero ")),
    "an act_max below 127 (the .tflite and ONNX would not clamp there)":
        ("tflite", header(2, act_max=0), "layer 2 (conv): act_max 0, expected 127"),
    "a zero point that is not the previous layer's":
        ("tflite", lambda t, s: s["layers"][4].update(in_zero=(s["layers"][3]["out_zero"] + 129) % 256 - 128),
         ("layer 4 (dense): in_zero ", ", expected ", " (layer 3's output zero point)")),
    "a zero scale":
        ("tflite", header(4, out_scale=0.0), "layer 4 (dense): out_scale 0.0, expected a finite number > 0"),
    "one weight scale for four channels":
        ("tflite", header(0, weight_scale=[0.1]),
         "layer 0 (conv): weight_scale [0.1], expected 4 finite number(s) > 0"),
    "a missing tensor": ("tflite", lambda t, s: t.pop("layers.2.shift"),
                         "layer 2 (conv): tensor layers.2.shift is missing"),
    "a tensor of the wrong dtype": ("tflite", tensor("layers.4.bias", lambda b: b.astype(np.int64)),
                                    "layer 4 (dense): tensor layers.4.bias has dtype int64, expected int32"),
    "weights on a pool layer":
        ("tflite", lambda t, s: t.update({"layers.1.weight": t["layers.0.weight"]}),
         "layer 1 (pool): tensor weight of shape (4, 1, 5), expected none (a pool layer has no weights)"),
    "a tensor of no layer":
        ("tflite", lambda t, s: t.update({"layers.9.bias": t["layers.4.bias"]}),
         "tensor 'layers.9.bias' belongs to no layer"),
    "a source run that is not a path":
        ("tflite", lambda t, s: s.update({"source": {"run": 5, "seed": 0}}), "field 'structure.source.run' = 5"),
    "a pow2 shift of 40": ("pow2", tensor("layers.2.shift", lambda s: np.full_like(s, 40)),
                           "layer 2 (conv): shift[0] 40, expected an integer from -31 to 31"),
    "a pow2 multiplier": ("pow2", tensor("layers.0.multiplier", lambda m: np.full_like(m, 1 << 30)),
                          "layer 0 (conv): multiplier[0] 1073741824, expected 0 (the pow2 scheme has no multiplier)"),
    "a pow2 zero point": ("pow2", header(4, out_zero=3), "layer 4 (dense): out_zero 3, expected 0"),
}


@pytest.mark.parametrize("case", list(CASES))
def test_a_model_file_that_does_not_fit_its_layer_table_is_refused_naming_layer_and_field(case, quantized, toy,
                                                                                          tmp_path, capsys):
    scheme, change, message = CASES[case]
    bad = edited(quantized[scheme], tmp_path / "q", change)
    code, out, err = run_cli(capsys, "eval", bad, "--data", toy)
    line = one_line_error(code, err, f"{bad / MODEL}: ", *((message,) if isinstance(message, str) else message))
    assert out == "", line


def test_no_exporter_or_firmware_builder_sees_a_refused_model_and_nothing_is_written(quantized, toy, tmp_path, capsys):
    bad = edited(quantized["tflite"], tmp_path / "q", tensor("layers.0.weight", lambda w: w[:, :, :3]))
    before = files_under(tmp_path)
    message = "layer 0 (conv): weight shape (4, 1, 3), expected (4, 1, 5) from kernel 5"
    for argv in (["export", bad, "--format", "c", "--out", tmp_path / "c"],
                 ["export", bad / MODEL, "--format", "tflite", "--out", tmp_path / "tfl"],
                 ["targets", "build", bad, "--out", tmp_path / "fw"],
                 ["targets", "run", bad, "--data", toy],
                 ["targets", "estimate", bad, "--data", toy, "-q"]):
        code, _, err = run_cli(capsys, *argv)
        one_line_error(code, err, str(bad / MODEL), message)
    assert files_under(tmp_path) == before


@pytest.mark.parametrize("scheme", ["tflite", "pow2"])
def test_every_network_the_quantizer_makes_passes_the_checks_and_loads_back_unchanged(scheme, tmp_path):
    lines = np.random.default_rng(1).integers(0, 256, size=(64, 143)).astype(np.uint8)
    for name in MODEL_NAMES:
        q = quantize(build(name, seed=0), lines, QuantConfig(scheme=scheme))
        loaded = QuantModel.load(q.save(tmp_path / f"{name}.int8.safetensors"))
        assert [layer.header() for layer in loaded.layers] == [layer.header() for layer in q.layers]
        assert np.array_equal(run_int8(loaded, lines), run_int8(q, lines))


def test_a_quant_json_whose_run_is_not_a_path_is_refused_by_eval_dedupe(quantized, toy, tmp_path, capsys):
    """Issue 19, 8: `"run": 5` in quant.json crashed `eval --dedupe`."""
    stored = json.loads((quantized["tflite"] / "quant.json").read_text())
    for value, message in ((5, "field 'run' = 5: expected a string"),
                           ("", "field 'run' = '': expected the path of the training run")):
        copy = tmp_path / f"q-{len(list(tmp_path.iterdir()))}"
        shutil.copytree(quantized["tflite"], copy)
        (copy / "quant.json").write_text(json.dumps(stored | {"run": value}))
        code, _, err = run_cli(capsys, "eval", copy, "--data", toy, "--dedupe")
        one_line_error(code, err, str(copy / "quant.json"), message)
    code, out, err = run_cli(capsys, "eval", quantized["tflite"], "--data", toy, "--dedupe", "--json")
    assert code == 0, err
    assert json.loads(out)["dedupe"] is True


def test_targets_build_without_the_cross_compiler_leaves_nothing_at_out(quantized, tmp_path, capsys, monkeypatch):
    """Issue 19, 8: a build that failed before writing left an empty --out behind."""
    monkeypatch.setenv("PATH", str(tmp_path / "no-tools-here"))  # arm-none-eabi-gcc cannot be found
    work = tmp_path / "work"
    work.mkdir()
    code, out, err = run_cli(capsys, "targets", "build", quantized["tflite"], "--out", work / "fw")
    one_line_error(code, err, "arm-none-eabi-gcc not found: install Debian's gcc-arm-none-eabi")
    assert not (work / "fw").exists() and files_under(work) == [] and out == ""
    (work / "empty").mkdir()  # an empty folder given as --out stays as it was
    code, _, err = run_cli(capsys, "targets", "build", quantized["tflite"], "--out", work / "empty")
    one_line_error(code, err, "arm-none-eabi-gcc not found")
    assert files_under(work) == ["empty"]


@needs_tools
def test_targets_build_writes_the_firmware_at_out_and_says_where(quantized, tmp_path, capsys):
    code, out, err = run_cli(capsys, "targets", "build", quantized["pow2"], "--out", tmp_path / "fw")
    assert code == 0, err
    assert out.strip() == str(tmp_path / "fw" / "fw.elf")
    assert (tmp_path / "fw" / "fw.elf").read_bytes()[:4] == b"\x7fELF"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["fw"]  # no staging folder or lock file left


@needs_tools
@pytest.mark.parametrize("as_json", [True, False])
def test_a_firmware_whose_logits_differ_from_the_host_fails_targets_run_naming_the_lines(as_json, quantized, toy,
                                                                                          capsys, monkeypatch):
    """Issue 19, 7: `equal_to_host: false` (134 of 140 lines differing) exited 0."""
    import tinydrive.targets.qemu as qemu

    real = qemu.run_firmware

    def three_lines_off(firmware, lines, *args, **kwargs):
        result = real(firmware, lines, *args, **kwargs)
        logits = result.logits.copy()
        logits[[0, 5, 9], 2] ^= 1  # the firmware gets three lines wrong
        return dataclasses.replace(result, logits=logits)

    monkeypatch.setattr(qemu, "run_firmware", three_lines_off)
    argv = ["targets", "run", quantized["tflite"], "--data", toy, "--backend", "reference"]
    code, out, err = run_cli(capsys, *argv, *(["--json"] if as_json else []))
    one_line_error(code, err, str(quantized["tflite"]), "differ from the host engine's on 3 of 35 lines")
    if as_json:  # the report is still printed in full
        report = json.loads(out)
        assert report["equal_to_host"] is False and report["lines_differing"] == 3 and report["n"] == 35
    else:
        assert "logits equal to the host engine's: False" in out
    monkeypatch.setattr(qemu, "run_firmware", real)
    code, out, err = run_cli(capsys, *argv, "--json")
    assert code == 0 and json.loads(out)["equal_to_host"] is True, err


@needs_tools
def test_shifts_at_the_ends_of_the_accepted_range_run_on_the_firmware_as_on_the_host(tmp_path):
    """The bounds the loader accepts are ones the generated C and the DSP kernels compute exactly."""
    from tinydrive.quant.arith import SHIFT_RANGE
    from tinydrive.targets import FirmwareConfig, build_firmware, run_qemu

    rng = np.random.default_rng(0)
    lines = np.concatenate([rng.integers(0, 256, size=(100, 143)), np.zeros((1, 143)), np.full((1, 143), 255)])
    lines = lines.astype(np.uint8)
    for scheme in ("tflite", "pow2"):
        q = quantize(build("vnn1", seed=0), lines, QuantConfig(scheme=scheme))
        first = q.layers[0]
        low, high = SHIFT_RANGE[scheme]
        if scheme == "tflite":  # the largest left shift that keeps this layer's accumulator in int32
            spread = max(127 - first.in_zero, first.in_zero + 128)
            acc = np.abs(first.bias.astype(np.int64)) + spread * np.abs(first.weight.astype(np.int64)).sum(axis=(1, 2))
            high = min(high, int(math.floor(math.log2(INT32_MAX / acc.max()))))
        for shift in (low, high):
            first.shift = np.full_like(first.shift, shift)
            path = q.save(tmp_path / f"{scheme}{shift}.int8.safetensors")
            model = QuantModel.load(path)
            host = run_int8(model, lines)
            for backend in ("reference", "tinydrive"):
                firmware = build_firmware(model, tmp_path / f"{scheme}{shift}-{backend}",
                                          FirmwareConfig(backend=backend))
                assert np.array_equal(run_qemu(firmware, lines), host), (scheme, shift, backend)
