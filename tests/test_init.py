"""Initialisation: PyTorch's default leaves ReLU units dead on line-scan data; revive re-draws them."""

from __future__ import annotations

import numpy as np
import torch

from conftest import synthetic_line
from tinydrive.nets import build, lines_to_input
from tinydrive.train.init import _pre_activation, _relu_layers, revive_dead_units


def _lines(n=600):
    rng = np.random.default_rng(0)
    return np.stack([synthetic_line(i % 7, rng) for i in range(n)])


def _dead_per_layer(net, lines):
    x = lines_to_input(torch.from_numpy(lines))
    out = {}
    for name, _, seq, index in _relu_layers(net):
        h = _pre_activation(net, x, seq, index)
        active = (h > 0).float().mean((0, 2) if h.dim() == 3 else (0,))
        out[name] = int((active < 0.01).sum())
    return out


def test_default_init_has_dead_units_and_revive_leaves_none():
    lines = _lines()
    before = [_dead_per_layer(build("vnn4", seed), lines) for seed in range(3)]
    assert sum(sum(d.values()) for d in before) > 0  # the problem is real on bright lines
    for seed in range(3):
        net = build("vnn4", seed)
        revived = revive_dead_units(net, lines, seed)
        # The first layer sees the data itself: exactly its dead units are re-drawn. (Later layers'
        # counts change with the layers before them.)
        assert revived["features.0"] == before[seed]["features.0"]
        assert all(v == 0 for v in _dead_per_layer(net, lines).values())


def test_revive_is_deterministic_and_keeps_live_units():
    lines = _lines()
    a, b = build("lenet5", 1), build("lenet5", 1)
    revive_dead_units(a, lines, 1)
    revive_dead_units(b, lines, 1)
    assert all(torch.equal(x, y) for x, y in zip(a.state_dict().values(), b.state_dict().values()))
    fresh = build("lenet5", 1)
    alive = [i for i, v in enumerate((_pre_activation(fresh, lines_to_input(torch.from_numpy(lines)),
                                                       fresh.features, 0) > 0).float().mean((0, 2))) if v >= 0.01]
    for unit in alive:  # first-layer units that were alive are untouched
        assert torch.equal(a.features[0].weight[unit], fresh.features[0].weight[unit])
