"""A model at the wheel: the fleet driven lap after lap, by the expert or by a student, from the same start.

Each car drives until it has completed ``laps`` full laps (the first crossing
of the finish starts the clock) or the step budget runs out; a car that leaves
the track is put back at the start of its piece by a marshal
(:meth:`~tinydrive.sim.world.VectorWorld.place_on_track`), and the clock runs
on. Reported per driver: excursions off the track (and the light level at
each), laps completed, lap times, and how often the driver's states were the
map's truth. The student drives with no safety override
(:class:`~tinydrive.car.drive.FleetDrive`): its int8 states on Cam-VNN open
and close the speed zones and pick the turn when the line is lost.

The car takes a model and a world; which loop point's model and environment
those are is the loop's business (:mod:`tinydrive.loop.wheel`).
"""

from __future__ import annotations

import time
from typing import Any, Callable

import numpy as np

from tinydrive.car.drive import DriveConfig, ExpertDrive, FleetDrive
from tinydrive.car.drivers import StudentDriver
from tinydrive.sim.world import VectorWorld, WorldConfig

#: ``on_progress(label, laps_done, laps_wanted)``.
LapProgress = Callable[[str, int, int], None]


def drive_laps(drive: ExpertDrive, laps: int, max_steps: int, on_progress: LapProgress | None = None,
               label: str = "") -> dict[str, Any]:
    """Drive until every car has ``laps`` full laps or ``max_steps``; return the figures (see the module docstring)."""
    step = drive.reset()
    n = drive.world.num_cars
    start_lap = step.frame.lap.copy()
    crossings: list[list[float]] = [[] for _ in range(n)]
    last_lap = step.frame.lap.copy()
    off = np.zeros(n, dtype=np.int64)
    frames = np.zeros(n, dtype=np.int64)
    right = np.zeros(n, dtype=np.int64)
    excursion_light: list[float] = []
    steps = 0
    start = time.perf_counter()
    while steps < max_steps:
        frame = step.frame
        done = np.array([len(c) > laps for c in crossings])
        if done.all():
            break
        active = ~done
        states = step.expert_state if step.student_state is None else step.student_state
        frames += active
        right += (states == frame.truth) & active
        step = drive.step()
        steps += 1
        left = step.frame.off_track & active
        if left.any():  # a marshal puts the car back at the start of its piece; the clock runs on
            off += left
            excursion_light.extend(float(v) for v in step.frame.light_dn_per_ms[left])
            drive.world.place_on_track(left)
        for car in np.flatnonzero(step.frame.lap > last_lap):
            crossings[car].append(step.frame.time_s)
        last_lap = step.frame.lap.copy()
        if on_progress is not None and steps % 200 == 0:
            on_progress(label, int(sum(min(max(len(c) - 1, 0), laps) for c in crossings)), laps * n)
    lap_times = [float(t) for c in crossings for t in np.diff(c[:laps + 1])]
    full = [min(max(len(c) - 1, 0), laps) for c in crossings]
    if on_progress is not None:
        on_progress(label, int(sum(full)), laps * n)
    return {"cars": n, "laps_per_car": laps, "laps_completed": int(sum(full)),
            "cars_finished": int(sum(f >= laps for f in full)),
            "frames": int(frames.sum()), "excursions": int(off.sum()),
            "excursions_per_lap": float(off.sum() / max(sum(full), 1)),
            "excursion_light_dn_per_ms": {"median": float(np.median(excursion_light)) if excursion_light else None,
                                          "max": float(np.max(excursion_light)) if excursion_light else None},
            "light_dn_per_ms_range": [float(v) for v in drive.world.config.scene.light_dn_per_ms],
            "state_accuracy": float(right.sum() / max(frames.sum(), 1)),
            "lap_time_s": {"mean": float(np.mean(lap_times)) if lap_times else None,
                           "median": float(np.median(lap_times)) if lap_times else None,
                           "std": float(np.std(lap_times, ddof=1)) if len(lap_times) > 1 else None,
                           "n": len(lap_times)},
            "steps": steps, "start_laps": [int(v) for v in start_lap],
            "seconds": time.perf_counter() - start}


def max_steps_for(world: WorldConfig, laps: int, max_lap_s: float) -> int:
    """The step budget of ``laps`` laps (and the lap before the clock starts) at ``max_lap_s`` each."""
    return int(round(max_lap_s * (laps + 1) / world.vehicle.dt_s))


def expert_laps(world: WorldConfig, cars: int, seed: int, laps: int, max_lap_s: float,
                on_progress: LapProgress | None = None, label: str = "expert",
                config: DriveConfig | None = None) -> dict[str, Any]:
    """The expert (CVA on Cam-CVA under its auto-exposure; ``config``'s, default :class:`DriveConfig`) drives
    ``cars`` sessions of ``world`` for ``laps`` laps."""
    drive = ExpertDrive(VectorWorld(cars, world, seed=seed), config)
    return drive_laps(drive, laps, max_steps_for(world, laps, max_lap_s), on_progress, label)


def student_laps(student: Callable[[np.ndarray], np.ndarray], world: WorldConfig, cars: int, seed: int, laps: int,
                 max_lap_s: float, on_progress: LapProgress | None = None, label: str = "student",
                 config: DriveConfig | None = None) -> dict[str, Any]:
    """The student (int8 logits of Cam-VNN lines, no safety override) drives the same sessions as :func:`expert_laps`
    (``config``'s expert finds the centre on Cam-VNN)."""
    drive = FleetDrive(VectorWorld(cars, world, seed=seed), student, StudentDriver(), safety_px=None, seed=seed,
                       config=config)
    return drive_laps(drive, laps, max_steps_for(world, laps, max_lap_s), on_progress, label)


__all__ = ["LapProgress", "drive_laps", "expert_laps", "max_steps_for", "student_laps"]
