"""The integer operators, checked against values computed by hand."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from torch import nn

from tinydrive.errors import ModelError
from tinydrive.nets import build
from tinydrive.quant import QLayer, QuantConfig, quantize
from tinydrive.quant.arith import (
    multiply_by_quantized_multiplier,
    quantize_multiplier,
    rounding_divide_by_pot,
    rounding_shift,
    saturating_rounding_doubling_high_mul,
)
from tinydrive.quant.engine import conv1d, fully_connected, max_pool1d


def test_quantize_multiplier_gives_q31_and_exponent():
    assert quantize_multiplier(0.5) == (1 << 30, 0)
    assert quantize_multiplier(0.25) == (1 << 30, -1)
    m, e = quantize_multiplier(1 / 3)
    assert e == -1 and m == round((2 / 3) * 2 ** 31)
    assert quantize_multiplier(0.0) == (0, 0)
    with pytest.raises(ModelError):
        quantize_multiplier(float("nan"))


@pytest.mark.parametrize("x,e,expected", [(5, 1, 3), (-5, 1, -3), (6, 2, 2), (-3, 2, -1), (-6, 2, -2), (7, 0, 7)])
def test_rounding_divide_by_pot_rounds_half_away_from_zero(x, e, expected):
    assert int(rounding_divide_by_pot(np.int64(x), e)) == expected


def test_doubling_high_mul_and_its_saturation():
    assert int(saturating_rounding_doubling_high_mul(1 << 30, 1 << 30)) == 1 << 29
    assert int(saturating_rounding_doubling_high_mul(-(2 ** 31), -(2 ** 31))) == 2 ** 31 - 1
    # 100 * 0.5 = 50 exactly; the doubling high mul rounds halves up (toward +inf):
    # 101 * 0.5 = 50.5 -> 51, -101 * 0.5 = -50.5 -> -50 (gemmlowp's nudge 1 - 2^30)
    assert int(multiply_by_quantized_multiplier(100, 1 << 30, 0)) == 50
    assert int(multiply_by_quantized_multiplier(101, 1 << 30, 0)) == 51
    assert int(multiply_by_quantized_multiplier(-101, 1 << 30, 0)) == -50
    # multiplier 0.25 as (2^30, -1): 10 * 0.25 = 2.5 -> 3 (half away from zero)
    assert int(multiply_by_quantized_multiplier(10, 1 << 30, -1)) == 3


@pytest.mark.parametrize("x,s,expected", [(5, 1, 3), (-5, 1, -2), (3, 2, 1), (-3, 2, -1), (4, -2, 16)])
def test_pow2_rounding_shift_rounds_half_up(x, s, expected):
    assert int(rounding_shift(np.int64(x), s)) == expected


def _conv_layer(**kw):
    base = dict(kind="conv", in_shape=(1, 10), out_shape=(1, 6), kernel=5, stride=1,
                weight=np.array([[[1, 2, 3, 2, 1]]], np.int8), bias=np.array([10], np.int32),
                multiplier=np.array([1 << 30], np.int32), shift=np.array([0], np.int32),
                in_zero=-128, out_zero=-128, act_min=-128, act_max=127)
    base.update(kw)
    return QLayer(**base)


def test_a_1x5_convolution_on_a_known_line():
    x = np.arange(0, 100, 10)  # pixel values 0, 10, ..., 90
    q_in = (x - 128)[None, None, :]
    out = conv1d(q_in, _conv_layer(), "tflite")
    # acc[0] = 10 + (0*1 + 10*2 + 20*3 + 30*2 + 40*1) = 190; * 0.5 = 95; + Z_out = -33
    # acc[1] = 10 + (10 + 40 + 90 + 80 + 50) = 280; * 0.5 = 140; -128 + 140 = 12
    assert out.shape == (1, 1, 6)
    assert out[0, 0, 0] == -33 and out[0, 0, 1] == 12
    # each step adds 9 * 10 = 90 to acc, 45 to the output, until it saturates at 127
    assert list(out[0, 0]) == [-33, 12, 57, 102, 127, 127]


def test_fused_relu_clamps_at_the_zero_point():
    layer = _conv_layer(weight=np.array([[[-1, -1, -1, -1, -1]]], np.int8), bias=np.array([0], np.int32),
                        act_min=-128, out_zero=-100)
    q_in = (np.full(10, 50) - 128)[None, None, :]
    assert np.all(conv1d(q_in, layer, "tflite") == -128)  # -250 * 0.5 - 100 saturates at -128
    relu = _conv_layer(weight=layer.weight, bias=layer.bias, out_zero=-100, act_min=-100)
    assert np.all(conv1d(q_in, relu, "tflite") == -100)  # real value clamped at 0


def test_max_pool_on_int8():
    layer = QLayer(kind="pool", in_shape=(1, 7), out_shape=(1, 2), kernel=3, stride=3)
    q = np.array([[[1, 5, 3, -2, 7, 0, 100]]])
    assert max_pool1d(q, layer).tolist() == [[[5, 7]]]  # the last element is dropped (floor mode)


def test_fully_connected_with_a_pow2_requantization():
    layer = QLayer(kind="dense", in_shape=(2,), out_shape=(3,), weight=np.array([[1, -1], [2, 2], [-127, -127]],
                                                                                  np.int8),
                   bias=np.array([0, 3, 0], np.int32), multiplier=np.zeros(3, np.int32),
                   shift=np.array([1, 1, 1], np.int32))
    out = fully_connected(np.array([[10, 4]]), layer, "pow2")
    # acc = [6, 31, -1778] -> (acc + 1) >> 1 = [3, 16, -889] -> clamp to -128
    assert out.tolist() == [[3, 16, -128]]


def test_quantizer_rejects_what_it_cannot_quantize():
    net = build("vnn1", seed=0)
    lines = np.random.default_rng(0).integers(0, 256, (64, 143)).astype(np.uint8)
    with pytest.raises(ModelError, match=r"calibration lines have shape \(64, 140\)"):
        quantize(net, lines[:, :140])
    with pytest.raises(ModelError, match="calibration set is empty"):
        quantize(net, lines[:0])
    bad = build("vnn1", seed=0)
    with torch.no_grad():
        bad.features[3].weight[0, 0, 0] = float("nan")
    with pytest.raises(ModelError, match=r"vnn1: layer features.3 \(Conv1d\) weight has 1 NaN or Inf"):
        quantize(bad, lines)
    odd = build("vnn1", seed=0)
    odd.features[1] = nn.Tanh()
    with pytest.raises(ModelError, match=r"layer features.1 \(Tanh\) is not supported"):
        quantize(odd, lines)
    with pytest.raises(ModelError, match="scheme 'int4'"):
        QuantConfig(scheme="int4")
