"""Which frames the loop keeps: small swappable keep rules, and the bound on how long a collection looks.

(Who drives the collection is the car's business: :mod:`tinydrive.car.drive`.) A keep rule sees one step of the fleet (the deployed student's states and
int8 logit margins, the expert's states) and returns which cars' frames to
keep; all randomness comes from the generator it is given.

- :class:`Disagreement` (the paper): the student and the expert disagree;
- :class:`EveryFrame` (DAgger): every frame;
- :class:`LowConfidence`: the student's int8 logit margin (top minus second) is small;
- :class:`RandomFrames`: a random fraction of frames (a control).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np

from tinydrive.errors import ConfigError


class KeepRule(Protocol):
    """Which frames of one fleet step to keep."""

    name: str

    def __call__(self, student: np.ndarray, expert: np.ndarray, margin: np.ndarray,
                 rng: np.random.Generator) -> np.ndarray:
        """Return a boolean mask over the cars."""


@dataclass(frozen=True)
class Disagreement:
    """Keep the frames where the student's state is not the expert's (the paper's rule)."""

    name: str = "disagreement"

    def __call__(self, student, expert, margin, rng):
        return student != expert


@dataclass(frozen=True)
class EveryFrame:
    """Keep every frame (DAgger's aggregation)."""

    name: str = "every"

    def __call__(self, student, expert, margin, rng):
        return np.ones(len(student), dtype=bool)


@dataclass(frozen=True)
class LowConfidence:
    """Keep the frames whose int8 logit margin (top minus second, in int8 steps) is at most ``margin_steps``."""

    margin_steps: int = 8
    name: str = "low-confidence"

    def __call__(self, student, expert, margin, rng):
        return margin <= self.margin_steps


@dataclass(frozen=True)
class RandomFrames:
    """Keep each frame with probability ``fraction`` (a control for the other rules)."""

    fraction: float = 0.15
    name: str = "random"

    def __call__(self, student, expert, margin, rng):
        return rng.random(len(student)) < self.fraction


#: Frames a collection may look at per sample it wants before its rule's rate counts as too low to reach the
#: target (``LoopConfig.max_visits_per_sample``). The rules' rates in docs/loop.md are 10-99 %, 1-10 frames
#: per sample: 100 allows a rate of 1 %.
MAX_VISITS_PER_SAMPLE = 100

#: The rules by name (``tinydrive loop --rule``).
RULES = {"disagreement": Disagreement, "every": EveryFrame, "low-confidence": LowConfidence,
         "random": RandomFrames}


def keep_rule(name: str) -> KeepRule:
    """Return the rule called ``name`` with its default setting.

    Raises:
        ConfigError: an unknown name.
    """
    if name not in RULES:
        raise ConfigError(f"rule {name!r}: expected one of {', '.join(RULES)}")
    return RULES[name]()


def int8_margin(logits: np.ndarray) -> np.ndarray:
    """Return the top logit minus the second of every row of int8 logits (int64)."""
    ordered = np.sort(logits.astype(np.int64), axis=1)
    return ordered[:, -1] - ordered[:, -2]
