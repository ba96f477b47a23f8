"""Initialisation: PyTorch's default, then dead ReLU units re-drawn on the training data.

With PyTorch's default initialisation (weights and biases uniform in
+-1/sqrt(fan_in)) and inputs that are all positive (pixel / 255, mostly bright
floor), many first-layer channels start *dead*: their pre-activation is negative
on every training line, so they get no gradient and never recover. Measured on
the published training data, 1-2 of VNN1's 4 channels and 3-4 of LeNet5's 6
are dead at seed 0..4: a tiny network loses a quarter to a half of its width,
and which seeds are hit decides the spread of the results.

:func:`revive_dead_units` re-draws, layer by layer from the input, the weights and
bias of every unit that is positive on fewer than ``min_active`` of a sample of
training lines, from the same distribution, until it is alive (or ``max_tries``).
It is deterministic for a seed and touches nothing else.
"""

from __future__ import annotations

import math

import numpy as np
import torch
from torch import nn

from tinydrive.nets.models import LineNet, lines_to_input

INIT_POLICIES = ("revive", "torch")


def _relu_layers(net: LineNet) -> list[tuple[str, nn.Module, nn.Sequential, int]]:
    """Return (name, layer, the Sequential holding it, its index) of every conv/linear followed by a ReLU."""
    out = []
    for seq_name, seq in (("features", net.features), ("classifier", net.classifier)):
        modules = list(seq)
        for i, module in enumerate(modules[:-1]):
            if isinstance(module, (nn.Conv1d, nn.Linear)) and isinstance(modules[i + 1], nn.ReLU):
                out.append((f"{seq_name}.{i}", module, seq, i))
    return out


@torch.no_grad()
def _pre_activation(net: LineNet, x: torch.Tensor, seq: nn.Sequential, index: int) -> torch.Tensor:
    """Return the output of ``seq[index]`` (before its ReLU) for the input batch, in eval mode."""
    h = x
    if seq is net.classifier:
        h = net.features(h)
    for i, module in enumerate(seq):
        h = module(h)
        if i == index:
            return h
    raise AssertionError("layer not found")


@torch.no_grad()
def revive_dead_units(net: LineNet, lines: np.ndarray, seed: int, min_active: float = 0.01,
                      max_tries: int = 100, sample: int = 2048) -> dict[str, int]:
    """Re-draw the dead ReLU units of a freshly initialised network; return how many units per layer.

    Args:
        lines: ``(N, 143)`` uint8 training lines (a sample of ``sample`` is used).
        seed: seeds the sample and the re-draws.
        min_active: a unit is dead when positive on fewer than this fraction
            of (line, position) pairs.
    """
    rng = np.random.default_rng([seed, 0x1D1E])
    gen = torch.Generator().manual_seed(int(rng.integers(0, 2**62)))
    pick = rng.choice(len(lines), size=min(sample, len(lines)), replace=False)
    x = lines_to_input(torch.from_numpy(np.ascontiguousarray(lines[np.sort(pick)])))
    was_training = net.training
    net.eval()
    revived: dict[str, int] = {}
    for name, layer, seq, index in _relu_layers(net):
        fan_in = layer.weight[0].numel()
        bound = 1.0 / math.sqrt(fan_in)  # PyTorch's default bound for these weights and biases
        units: set[int] = set()
        for _ in range(max_tries):
            h = _pre_activation(net, x, seq, index)
            axes = (0, 2) if h.dim() == 3 else (0,)
            active = (h > 0).float().mean(axes)
            dead = torch.nonzero(active < min_active).flatten()
            if len(dead) == 0:
                break
            units.update(dead.tolist())
            for unit in dead.tolist():
                layer.weight[unit].uniform_(-bound, bound, generator=gen)
                layer.bias[unit].uniform_(-bound, bound, generator=gen)
        revived[name] = len(units)
    net.train(was_training)
    return revived
