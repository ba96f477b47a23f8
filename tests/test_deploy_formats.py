"""The .tflite file runs in TFLite Micro bit-exactly and in LiteRT; the ONNX file matches PyTorch."""

from __future__ import annotations

import numpy as np
import pytest

from tinydrive.deploy.onnx_export import onnx_bytes, onnxruntime_logits, qdq_onnx_bytes, torch_logits
from tinydrive.deploy.tflite_export import run_litert, run_tflm, tflite_bytes
from tinydrive.errors import ModelError
from tinydrive.nets import MODEL_NAMES
from tinydrive.quant import QuantConfig, quantize
from tinydrive.quant import run as run_int8


@pytest.mark.parametrize("name", MODEL_NAMES)
def test_tflm_equals_the_engine_bit_for_bit_and_litert_runs_it(name, trained, dset10):
    q = quantize(trained[name], dset10.split("training").lines, QuantConfig(scheme="tflite"))
    model = tflite_bytes(q)
    test = dset10.split("test")
    expected = run_int8(q, test.lines)
    assert np.array_equal(run_tflm(model, test.lines), expected)  # all 2,466 lines
    litert = run_litert(model, test.lines[:500])
    # LiteRT's build rounds once where TFLM rounds twice: at most 1 LSB apart
    assert np.abs(litert.astype(int) - expected[:500]).max() <= 1
    assert (litert.argmax(1) == expected[:500].argmax(1)).mean() >= 0.99


def test_pow2_models_are_refused_as_tflite(trained, dset10):
    q = quantize(trained["vnn1"], dset10.split("training").lines[:200], QuantConfig(scheme="pow2"))
    with pytest.raises(ModelError, match="no exact .tflite form"):
        tflite_bytes(q)


@pytest.mark.parametrize("name", MODEL_NAMES)
def test_onnx_matches_pytorch_within_1e5(name, trained, dset10):
    lines = dset10.split("test").lines
    reference = torch_logits(trained[name], lines)
    diff = np.abs(onnxruntime_logits(onnx_bytes(trained[name]), lines) - reference)
    assert diff.max() <= 1e-5
    # float32 resolution: a few ULPs of the largest logit, whatever its size
    assert diff.max() <= 1e-6 * np.abs(reference).max()


def test_cli_quantize_eval_and_export_every_format(dset10, published, tmp_path):
    import json

    from typer.testing import CliRunner

    from tinydrive.cli import app
    from tinydrive.quant.store import load_quantized
    from tinydrive.train import TrainConfig, preset, train

    train(TrainConfig(model="vnn1", seeds=(0, 1), schedule=preset("fast", epochs=2)), dset10, tmp_path / "run",
          progress=False)
    runner = CliRunner()
    data = str(published / "Dset-1.0.tar.gz")
    result = runner.invoke(app, ["quantize", str(tmp_path / "run"), "--data", data, "--scheme", "tflite",
                                 "--out", str(tmp_path / "q")])
    assert result.exit_code == 0, result.output
    meta = json.loads((tmp_path / "q" / "quant.json").read_text())
    assert meta["calibration"]["split"] == "training" and meta["seeds"] == [0, 1]
    models = load_quantized(tmp_path / "q")
    result = runner.invoke(app, ["eval", str(tmp_path / "q"), "--data", data, "--json"])
    assert result.exit_code == 0, result.output
    report = json.loads(result.output)
    test = dset10.split("test")
    for seed, model in models.items():  # the saved models, reloaded, score what eval reports
        accuracy = float((model.predict(test.lines) == test.states).mean())
        assert report["results"][0]["accuracy_per_seed"][str(seed)] == accuracy
    for fmt, suffix in (("c", ".c"), ("tflite", ".tflite"), ("onnx", ".onnx"), ("onnx-qdq", ".int8-qdq.onnx")):
        result = runner.invoke(app, ["export", str(tmp_path / "q"), "--format", fmt, "--out", str(tmp_path / fmt)])
        assert result.exit_code == 0, result.output
        assert (tmp_path / fmt / f"tinydrive_vnn1{suffix}").is_file()
    result = runner.invoke(app, ["quantize", str(tmp_path / "run"), "--data", data, "--out", str(tmp_path / "q")])
    assert result.exit_code != 0 and "already holds a quantized run" in str(result.exception)


@pytest.mark.parametrize("name", MODEL_NAMES)
def test_qdq_onnx_is_within_one_step_of_the_engine(name, trained, dset10):
    q = quantize(trained[name], dset10.split("training").lines, QuantConfig(scheme="tflite"))
    test = dset10.split("test")
    logits = onnxruntime_logits(qdq_onnx_bytes(q), test.lines)
    steps = np.rint(logits / q.output_scale) + q.output_zero
    expected = run_int8(q, test.lines)
    assert np.abs(steps - expected).max() <= 1
    assert (logits.argmax(1) == expected.argmax(1)).mean() >= 0.99
