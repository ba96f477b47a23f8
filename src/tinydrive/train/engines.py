"""The two training engines: one SGD step of every seed at once.

Both run the same algorithm (cross-entropy with mean reduction, SGD with
momentum and weight decay as ``torch.optim.SGD`` defines them, dropout
before every dense layer) on the same batches, and draw the same dropout
masks from the same counter hash of (step seed, sample, layer, element)
(``_kernels.c``), so for equal initial weights and batches they take the
same steps up to float rounding (tests/test_trainer.py checks it):

- :class:`FusedEngine`: the C kernels of :mod:`tinydrive.train.kernels`
  (augmentation inside the kernel threads, many samples per thread in cache);
- :class:`TorchEngine`: PyTorch, all seeds in one call, as a PyTorch user
  would train several seeds today: the seeds' parameters stacked, and
  ``torch.func.vmap`` over ``grad`` of a functional forward pass. It is the
  fallback where no C compiler works.

An engine's ``start`` returns a pending step whose ``result()`` gives per
seed the summed loss and the number of correct predictions.
"""

from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F
from torch.func import grad_and_value, vmap

from tinydrive.nets.models import Conv, LineNet, Pool, build, layer_shapes
from tinydrive.train import kernels
from tinydrive.train.augment import AugmentParams, apply_augment, splitmix64
from tinydrive.states import NUM_STATES
from tinydrive.train.schedule import Schedule

#: A training batch of one seed: uint8 lines, their augmentation draws, their states.
SeedBatch = tuple[np.ndarray, AugmentParams, np.ndarray]
#: Per seed, a network's weights and its momentum, keyed by parameter name.
EngineState = list[tuple[dict[str, torch.Tensor], dict[str, torch.Tensor]]]

#: Lines per forward call when computing logits for evaluation (bounded memory).
EVAL_CHUNK = 8192


def dropout_masks(seed: int, samples: int, layer_index: int, features: int, dropout: float) -> np.ndarray:
    """Return the ``(samples, features)`` float32 dropout multipliers the C kernels draw.

    Element ``j`` of sample ``s`` is kept (multiplied by ``1 / (1 - dropout)``)
    when ``u >= dropout`` for ``u`` the top 24 bits of
    ``splitmix64(splitmix64(seed ^ splitmix64(s * 131 + layer_index)) + j)``
    over 2^24, as ``forward_block`` in ``_kernels.c`` computes it; ``j``
    counts the layer's input in the kernels' channels-last order.
    """
    with np.errstate(over="ignore"):
        index = np.arange(samples, dtype=np.uint64) * np.uint64(131) + np.uint64(layer_index)
        base = splitmix64(np.uint64(seed) ^ splitmix64(index))
        r = splitmix64(base[:, None] + np.arange(features, dtype=np.uint64)[None, :])
    u = (r >> np.uint64(40)).astype(np.float32) * np.float32(1.0 / 16777216.0)
    rate = np.float32(dropout)
    keep = np.float32(1.0) - rate
    scale = np.float32(1.0) / keep if keep > 0 else np.float32(0.0)
    return np.where(u >= rate, scale, np.float32(0.0)).astype(np.float32)


class _Done:
    """A step that has already finished (the torch engine runs synchronously)."""

    def __init__(self, value: tuple[list[float], list[int]]):
        self._value = value

    def result(self) -> tuple[list[float], list[int]]:
        return self._value


class FusedEngine:
    """The C kernels: parameters in the kernels' flat layout, one per seed."""

    def __init__(self, model: str, initial: list[LineNet], schedule: Schedule, threads: int):
        self.model, self.schedule, self.threads = model, schedule, threads
        self.net = kernels.FusedNet(model)
        self.params = [self.net.from_module(net) for net in initial]
        self.velocity = [np.zeros_like(p) for p in self.params]
        self.transposed = [self.net.transpose(p) for p in self.params]

    def start(self, batches: list[SeedBatch], lr: float, dropout_seeds: list[int]) -> kernels.PendingStep:
        sch = self.schedule
        # Augmentation runs inside the kernel threads, from the uint8 lines.
        work = [kernels.Batch(labels=y, lines=lines, aug=aug.packed(), noise_seed=aug.noise_seed)
                for lines, aug, y in batches]
        return self.net.sgd_step(self.params, self.velocity, self.transposed, work, sch.dropout, dropout_seeds, lr,
                                 sch.momentum, sch.weight_decay, sch.nesterov, self.threads)

    def modules(self) -> list[LineNet]:
        return [self.net.to_module(p, build(self.model)).eval() for p in self.params]

    def logits(self, lines: np.ndarray) -> list[np.ndarray]:
        x = lines.astype(np.float32) / 255.0
        return [self.net.forward(p, x, self.threads) for p in self.params]

    def state(self) -> EngineState:
        out = []
        for p, v in zip(self.params, self.velocity):
            weights = self.net.to_module(p, build(self.model)).state_dict()
            momentum = self.net.to_module(v, build(self.model)).state_dict()
            out.append((weights, momentum))
        return out

    def load_state(self, state: EngineState) -> None:
        for i, (weights, momentum) in enumerate(state):
            module = build(self.model)
            module.load_state_dict(weights)
            self.params[i] = self.net.from_module(module)
            module.load_state_dict(momentum)
            self.velocity[i] = self.net.from_module(module)
            self.transposed[i] = self.net.transpose(self.params[i])


class TorchEngine:
    """PyTorch, every seed in one call: stacked parameters and ``vmap(grad(...))``.

    The forward pass is written from :func:`tinydrive.nets.models.layer_shapes`
    (conv1d, ReLU, max-pooling, dropout as a mask multiply, linear), so the
    dropout masks can be the fused kernels' (:func:`dropout_masks`) instead
    of draws from PyTorch's global generator.
    """

    def __init__(self, model: str, initial: list[LineNet], schedule: Schedule, threads: int):
        self.model, self.schedule = model, schedule
        self.n_seeds = len(initial)
        self.shapes = layer_shapes(model)
        self.names = [name for name, _ in initial[0].named_parameters()]
        self.params = {name: torch.stack([dict(net.named_parameters())[name].detach() for net in initial]).clone()
                       for name in self.names}
        self.velocity = {name: torch.zeros_like(p) for name, p in self.params.items()}
        self._dense = [(i, shape) for i, shape in enumerate(self.shapes) if not isinstance(shape.layer, (Conv, Pool))]
        self._grad = vmap(grad_and_value(self._loss, has_aux=True), in_dims=(0, 0, 0, 0))
        self._grad_no_dropout = vmap(grad_and_value(self._loss, has_aux=True), in_dims=(0, 0, 0, None))
        self._forward = vmap(self._logits, in_dims=(0, None, None))

    def _logits(self, params: dict[str, torch.Tensor], x: torch.Tensor,
                masks: list[torch.Tensor] | None) -> torch.Tensor:
        """One seed's logits of ``(B, 1, 143)`` inputs; ``masks`` multiply the input of each dense layer."""
        names = iter(self.names)
        dense = 0
        for shape in self.shapes:
            layer = shape.layer
            if isinstance(layer, Pool):
                x = F.max_pool1d(x, layer.kernel, layer.stride)
                continue
            weight, bias = params[next(names)], params[next(names)]
            if isinstance(layer, Conv):
                x = F.relu(F.conv1d(x, weight, bias, stride=layer.stride))
                continue
            x = x.flatten(1)
            if masks is not None:
                x = x * masks[dense]
            dense += 1
            x = F.linear(x, weight, bias)
            if layer.relu:
                x = F.relu(x)
        return x

    def _loss(self, params: dict[str, torch.Tensor], x: torch.Tensor, y: torch.Tensor,
              masks: list[torch.Tensor] | None) -> tuple[torch.Tensor, torch.Tensor]:
        logits = self._logits(params, x, masks)
        return F.cross_entropy(logits, y), logits

    def _masks(self, samples: int, dropout_seeds: list[int]) -> list[torch.Tensor]:
        """Per dense layer, the ``(seeds, samples, features)`` masks in PyTorch's flatten order."""
        out = []
        for index, shape in self._dense:
            per_seed = []
            for seed in dropout_seeds:
                m = dropout_masks(seed, samples, index, shape.in_size, self.schedule.dropout)
                if shape.in_length > 1:  # the kernels count (position, channel); PyTorch flattens (channel, position)
                    m = m.reshape(samples, shape.in_length, shape.in_channels).transpose(0, 2, 1).reshape(samples, -1)
                per_seed.append(m)
            out.append(torch.from_numpy(np.ascontiguousarray(np.stack(per_seed))))
        return out

    def start(self, batches: list[SeedBatch], lr: float, dropout_seeds: list[int]) -> _Done:
        sizes = {len(y) for _, _, y in batches}
        if len(sizes) != 1:
            raise ValueError("TorchEngine.start: every seed's batch must have the same size")
        samples = sizes.pop()
        x = torch.from_numpy(np.stack([apply_augment(lines, aug) for lines, aug, _ in batches])).unsqueeze(2)
        y = torch.from_numpy(np.stack([labels for _, _, labels in batches]).astype(np.int64))
        if self.schedule.dropout > 0:
            grads, (loss, logits) = self._grad(self.params, x, y, self._masks(samples, dropout_seeds))
        else:
            grads, (loss, logits) = self._grad_no_dropout(self.params, x, y, None)
        sch = self.schedule
        with torch.no_grad():  # torch.optim.SGD's update, on every seed's stacked tensors
            for name, p in self.params.items():
                g = grads[name]
                if sch.weight_decay:
                    g = g.add(p, alpha=sch.weight_decay)
                v = self.velocity[name]
                v.mul_(sch.momentum).add_(g)
                p.sub_(g.add(v, alpha=sch.momentum) if sch.nesterov else v, alpha=lr)
        losses = (loss.detach() * samples).tolist()
        correct = (logits.argmax(2) == y).sum(1).tolist()
        return _Done((losses, [int(c) for c in correct]))

    def _seed_state(self, tensors: dict[str, torch.Tensor], s: int) -> dict[str, torch.Tensor]:
        return {name: t[s].clone() for name, t in tensors.items()}

    def modules(self) -> list[LineNet]:
        out = []
        for s in range(self.n_seeds):
            module = build(self.model)
            module.load_state_dict(self._seed_state(self.params, s))
            out.append(module.eval())
        return out

    @torch.no_grad()
    def logits(self, lines: np.ndarray) -> list[np.ndarray]:
        parts = []
        for a in range(0, len(lines), EVAL_CHUNK):
            x = torch.from_numpy(lines[a:a + EVAL_CHUNK].astype(np.float32) / 255.0).unsqueeze(1)
            parts.append(self._forward(self.params, x, None))
        stacked = torch.cat(parts, dim=1) if parts else torch.zeros(self.n_seeds, 0, NUM_STATES)
        return [t.numpy() for t in stacked]

    def state(self) -> EngineState:
        return [(self._seed_state(self.params, s), self._seed_state(self.velocity, s)) for s in range(self.n_seeds)]

    def load_state(self, state: EngineState) -> None:
        for name in self.names:
            self.params[name] = torch.stack([weights[name].to(torch.float32) for weights, _ in state]).clone()
            self.velocity[name] = torch.stack([momentum[name].to(torch.float32) for _, momentum in state]).clone()


ENGINES = {"fused": FusedEngine, "torch": TorchEngine}
