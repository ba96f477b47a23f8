"""Optimisation schedules: SGD with momentum, and how its learning rate moves.

Two presets:

- ``fast`` (the default): a short warm-up, then cosine decay from a high
  peak learning rate, batch 256, Nesterov momentum, light weight decay.
  It reaches the accuracy of long constant-rate training in a small
  fraction of the epochs.
- ``paper``: what the authors' published code does: 1000 epochs at a
  constant learning rate of 0.001, momentum 0.9, batch 128 (paper
  Section III-C: "1000 epochs", "SGD optimizer").
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, replace
from typing import Any

from tinydrive.errors import ConfigError

POLICIES = ("cosine", "constant")


@dataclass
class Schedule:
    """SGD hyper-parameters and the learning-rate policy.

    ``lr`` is the peak rate; ``policy="cosine"`` warms up linearly for
    ``warmup_epochs`` and then decays along a half cosine to
    ``lr * final_lr_fraction`` at the last step.
    """

    epochs: int = 40
    batch_size: int = 256
    lr: float = 0.05
    momentum: float = 0.9
    nesterov: bool = True
    weight_decay: float = 5e-4
    policy: str = "cosine"
    warmup_epochs: float = 1.0
    final_lr_fraction: float = 0.0
    dropout: float = 0.5

    def __post_init__(self) -> None:
        if self.epochs < 1:
            raise ConfigError(f"schedule.epochs = {self.epochs}: expected at least 1")
        if self.batch_size < 1:
            raise ConfigError(f"schedule.batch_size = {self.batch_size}: expected at least 1")
        if not self.lr > 0:
            raise ConfigError(f"schedule.lr = {self.lr}: expected a positive learning rate")
        if not 0 <= self.momentum < 1:
            raise ConfigError(f"schedule.momentum = {self.momentum}: expected 0 <= momentum < 1")
        if self.weight_decay < 0:
            raise ConfigError(f"schedule.weight_decay = {self.weight_decay}: expected >= 0")
        if self.policy not in POLICIES:
            raise ConfigError(f"schedule.policy = {self.policy!r}: expected one of {', '.join(POLICIES)}")
        if not 0 <= self.dropout < 1:
            raise ConfigError(f"schedule.dropout = {self.dropout}: expected 0 <= dropout < 1")
        if self.nesterov and self.momentum == 0:
            raise ConfigError("schedule.nesterov needs momentum > 0")

    def lr_at(self, step: int, steps_per_epoch: int) -> float:
        """Return the learning rate of a 0-based global optimisation step."""
        if self.policy == "constant":
            return self.lr
        total = self.epochs * steps_per_epoch
        warmup = min(int(self.warmup_epochs * steps_per_epoch), total - 1)
        if step < warmup:
            return self.lr * (step + 1) / warmup
        progress = (step - warmup) / max(1, total - warmup - 1)
        floor = self.lr * self.final_lr_fraction
        return floor + (self.lr - floor) * 0.5 * (1.0 + math.cos(math.pi * min(1.0, progress)))

    def to_json(self) -> dict[str, Any]:
        """Return the schedule as a JSON-ready dict."""
        return asdict(self)

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> "Schedule":
        """Return the schedule stored by :meth:`to_json`.

        Raises:
            ConfigError: for an unknown field.
        """
        unknown = set(data) - set(cls.__dataclass_fields__)
        if unknown:
            raise ConfigError(f"unknown schedule field(s): {', '.join(sorted(unknown))}")
        return cls(**data)


PRESETS: dict[str, Schedule] = {
    "fast": Schedule(),
    "paper": Schedule(epochs=1000, batch_size=128, lr=0.001, momentum=0.9, nesterov=False, weight_decay=0.0,
                      policy="constant", warmup_epochs=0.0),
}


def preset(name: str, **overrides: Any) -> Schedule:
    """Return a named schedule (``fast`` or ``paper``) with fields overridden.

    Raises:
        ConfigError: for an unknown preset or field.
    """
    if name not in PRESETS:
        raise ConfigError(f"unknown schedule {name!r}: expected one of {', '.join(PRESETS)}")
    unknown = set(overrides) - set(Schedule.__dataclass_fields__)
    if unknown:
        raise ConfigError(f"unknown schedule field(s): {', '.join(sorted(unknown))}")
    return replace(PRESETS[name], **{k: v for k, v in overrides.items() if v is not None})
