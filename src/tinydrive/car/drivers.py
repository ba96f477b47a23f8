"""Who drives the fleet: small swappable driver objects.

A driver says, for the k-th collection of a run (k = 1, 2, ...), which share
of the actions the expert takes (DAgger's beta), and, frame by frame, which
cars the expert drives; the others follow the student. All randomness comes
from the generator it is given (the fleet's own, see
:class:`~tinydrive.car.drive.FleetDrive`).

- :class:`ExpertDriver` (the paper): the expert drives every car; the student is only asked;
- :class:`StudentDriver`: the student drives every car (the safety override of the fleet aside);
- :class:`DaggerDriver` (Ross et al., 2011): each car's action is the expert's with probability
  ``beta ** k`` at the k-th collection, the student's otherwise.

::

    drive = drive_for(driver("dagger", beta=0.5), VectorWorld(16, seed=0), student, collection=2)
    drive.reset().expert_drives  # about a quarter of the cars
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from typing import Any, Protocol

import numpy as np

from tinydrive.errors import ConfigError
from tinydrive.validate import finite_number


class Driver(Protocol):
    """Who drives each car of the fleet, collection by collection and frame by frame."""

    #: the name in the registry (:data:`DRIVERS`), in ``loop.json`` and on the command line.
    name: str
    #: whether the student drives some cars (it is then asked while the fleet drives, not after).
    needs_student: bool

    def beta_at(self, collection: int) -> float:
        """Return the expert's share of the actions at the ``collection``-th collection (1 for the first)."""

    def expert_cars(self, rng: np.random.Generator, num_cars: int, collection: int) -> np.ndarray:
        """Return a boolean mask over the cars: True where the expert drives this frame."""


def check_probability(value: Any, name: str) -> float:
    """Return ``value`` if it is a number from 0 to 1, else raise ConfigError naming ``name``."""
    if not finite_number(value, 0.0, 1.0):
        raise ConfigError(f"{name} = {value!r}: expected a probability from 0 to 1")
    return value


class _SharedWheel:
    """The per-frame draw every driver shares: one uniform number per car against the collection's beta."""

    def expert_cars(self, rng: np.random.Generator, num_cars: int, collection: int) -> np.ndarray:
        # drawn for every driver, the expert's and the student's too: the fleet's generator then
        # advances alike whoever drives, and a driver's choice never shifts another draw
        return rng.random(num_cars) < self.beta_at(collection)


@dataclass(frozen=True)
class ExpertDriver(_SharedWheel):
    """The expert drives every car (the paper's data collection)."""

    name: str = "expert"
    needs_student: bool = False

    def beta_at(self, collection: int) -> float:
        return 1.0


@dataclass(frozen=True)
class StudentDriver(_SharedWheel):
    """The student drives every car (the fleet's safety override aside)."""

    name: str = "student"
    needs_student: bool = True

    def beta_at(self, collection: int) -> float:
        return 0.0


@dataclass(frozen=True)
class DaggerDriver(_SharedWheel):
    """DAgger's mix: the expert acts with probability ``beta ** k`` at the k-th collection, the student otherwise."""

    beta: float = 0.5
    name: str = "dagger"
    needs_student: bool = True

    def __post_init__(self) -> None:
        check_probability(self.beta, "DaggerDriver.beta")

    def beta_at(self, collection: int) -> float:
        return self.beta ** collection


#: The drivers by name (``LoopConfig.driver``, ``tinydrive loop --driver``).
DRIVERS = {"expert": ExpertDriver, "student": StudentDriver, "dagger": DaggerDriver}
#: What a driver's own settings are called, over all drivers (``name`` and ``needs_student`` are not settings).
_SETTINGS = {cls: [f.name for f in fields(cls) if f.name not in ("name", "needs_student")] for cls in DRIVERS.values()}


def driver(name: str, **settings: Any) -> Driver:
    """Return the driver called ``name`` with those of ``settings`` it takes (``beta`` for DAgger).

    A setting another driver takes is ignored, so that one configuration (``LoopConfig``) can name
    them all whoever drives.

    Raises:
        ConfigError: an unknown name, a setting no driver takes, or a setting out of range.
    """
    if name not in DRIVERS:
        raise ConfigError(f"driver {name!r}: expected one of {', '.join(DRIVERS)}")
    known = sorted({s for taken in _SETTINGS.values() for s in taken})
    unknown = sorted(set(settings) - set(known))
    if unknown:
        raise ConfigError(f"driver {name!r}: unknown setting {unknown[0]!r}: expected one of {', '.join(known)}")
    cls = DRIVERS[name]
    return cls(**{key: value for key, value in settings.items() if key in _SETTINGS[cls]})


def who_drove(expert_drives: np.ndarray | None, num_cars: int) -> np.ndarray:
    """Return ``"expert"`` or ``"student"`` per car for one frame (the expert everywhere where no mask was drawn)."""
    if expert_drives is None:
        return np.full(num_cars, "expert")
    return np.where(expert_drives, "expert", "student")
