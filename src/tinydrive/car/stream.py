"""The expert at the wheel, scored on the simulated stream against the map.

:func:`stream_accuracy` drives a fleet with the expert steering (Cam-CVA
under its PID, or held by :func:`fixed_exposure`) and compares its state,
frame by frame, with the true state of the map.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from tinydrive.expert.evaluate import ExpertScore
from tinydrive.car.drive import DriveConfig, ExpertDrive
from tinydrive.sim.world import VectorWorld, WorldConfig
from tinydrive.states import NUM_STATES, confusion_matrix
from tinydrive.validate import check_int

#: The longest expert stream scored per car (5 ms frames: about 14 hours of driving).
MAX_STREAM_FRAMES = 10_000_000


def stream_accuracy(world_config: WorldConfig | None = None, drive_config: DriveConfig | None = None,
                    cars: int = 32, frames: int = 3000, seed: int = 0) -> ExpertScore:
    """Drive ``cars`` cars for ``frames`` frames with the expert steering; score its states against the map.

    Raises:
        ConfigError: ``frames`` outside 1..MAX_STREAM_FRAMES, ``cars`` outside 1..MAX_CARS, a negative seed.
    """
    check_int(frames, "frames", 1, MAX_STREAM_FRAMES)
    drive = ExpertDrive(VectorWorld(cars, world_config or WorldConfig(), seed=seed), drive_config)
    step = drive.reset()
    confusion = np.zeros((NUM_STATES, NUM_STATES), dtype=np.int64)
    off = 0
    for _ in range(frames):
        confusion += confusion_matrix(step.frame.truth, step.expert_state)
        off += int(step.frame.off_track.sum())
        step = drive.step()
    return ExpertScore(confusion, off_track=off / (cars * frames))


def fixed_exposure(exposure_ms: float, drive_config: DriveConfig | None = None,
                   world_config: WorldConfig | None = None) -> tuple[WorldConfig, DriveConfig]:
    """Configs for an expert camera held at ``exposure_ms`` (no auto-exposure)."""
    world_config = replace(world_config or WorldConfig(), expert_exposure_ms=float(exposure_ms))
    drive_config = replace(drive_config or DriveConfig(), auto_exposure=False)
    return world_config, drive_config
