"""The .tflite file runs in TFLite Micro bit-exactly and in LiteRT; the ONNX file matches PyTorch."""

from __future__ import annotations

import numpy as np
import pytest

from tinydrive.deploy.onnx_export import onnx_bytes, onnxruntime_logits, torch_logits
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
