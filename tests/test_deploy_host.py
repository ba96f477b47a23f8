"""The host build of an int8 model's generated C gives the engine's logits, bit for bit, and is cached."""

from __future__ import annotations

import shutil

import numpy as np
import pytest

from tinydrive.deploy.host import HostModel, int8_predictor
from tinydrive.nets import MODEL_NAMES
from tinydrive.quant import QuantConfig, quantize
from tinydrive.quant import run as run_int8


@pytest.mark.skipif(shutil.which("gcc") is None and shutil.which("cc") is None, reason="needs a C compiler")
@pytest.mark.parametrize("scheme", ["tflite", "pow2"])
@pytest.mark.parametrize("name", MODEL_NAMES)
def test_the_host_build_equals_the_engine_on_the_whole_dset10_test_set(name, scheme, trained, dset10):
    q = quantize(trained[name], dset10.split("training").lines, QuantConfig(scheme=scheme))
    predict = HostModel(q)
    test = dset10.split("test")
    assert np.array_equal(predict(test.lines), run_int8(q, test.lines))
    assert predict(test.lines[:0]).shape == (0, 7)


def test_without_a_compiler_the_engine_runs_instead_and_says_so(trained, dset10, monkeypatch, caplog):
    q = quantize(trained["vnn1"], dset10.split("training").lines, QuantConfig())
    import logging

    monkeypatch.setattr(logging.getLogger("tinydrive"), "propagate", True)  # the CLI's handler may have cut it off
    monkeypatch.setenv("CC", "/nonexistent/cc")
    predict = int8_predictor(q)
    assert not isinstance(predict, HostModel)
    assert "running the int8 model with the numpy reference engine" in caplog.text
    lines = dset10.split("test").lines[:50]
    assert np.array_equal(predict(lines), run_int8(q, lines))
