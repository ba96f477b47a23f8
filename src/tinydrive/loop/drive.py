"""The expert at the wheel: the world's cars driven by the CVA, its camera auto-exposed.

This is the data-collection set-up of the paper: Cam-CVA (PID auto-exposure)
feeds the CVA, which recognises the state and steers by the track centre it
sees; Cam-VNN records the same view at its fixed short exposure for the
student. One :class:`ExpertDrive` steps every car of a
:class:`~tinydrive.sim.world.VectorWorld` at once::

    drive = ExpertDrive(VectorWorld(num_cars=16, seed=0))
    step = drive.reset()
    for _ in range(1000):
        step = drive.step()
    step.frame.student, step.expert_state, step.frame.truth
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from tinydrive.errors import ConfigError
from tinydrive.expert.cva import CVA, CVAConfig
from tinydrive.expert.exposure import AutoExposure, ExposureConfig
from tinydrive.sim.world import Frame, VectorWorld


@dataclass(frozen=True)
class DriveConfig:
    """How the expert drives.

    Attributes:
        auto_exposure: Cam-CVA under the PID controller (True) or at the
            world's fixed ``expert_exposure_ms`` (False).
        settle_frames: frames driven (steering by the true centre) to let the
            exposure settle before the flat field is taken.
        calibration_frames: frames of the white target for the flat field.
        steer_by: ``"expert"`` (the CVA's centre) or ``"truth"`` (the true centreline).
        cva, exposure: the expert's and the controller's settings.
    """

    auto_exposure: bool = True
    settle_frames: int = 40
    calibration_frames: int = 200
    steer_by: str = "expert"
    cva: CVAConfig = field(default_factory=CVAConfig)
    exposure: ExposureConfig = field(default_factory=ExposureConfig)

    def __post_init__(self) -> None:
        if self.steer_by not in ("expert", "truth"):
            raise ConfigError(f"DriveConfig.steer_by = {self.steer_by!r}: expected 'expert' or 'truth'")
        if self.settle_frames < 0 or self.calibration_frames < 1:
            raise ConfigError("DriveConfig.settle_frames must be >= 0 and calibration_frames >= 1")


@dataclass
class DriveStep:
    """One frame of every car with what the expert made of its Cam-CVA line."""

    frame: Frame
    expert_state: np.ndarray
    expert_centre_px: np.ndarray


class ExpertDrive:
    """Every car of ``world`` driven by its own streaming CVA (see the module docstring)."""

    def __init__(self, world: VectorWorld, config: DriveConfig | None = None):
        self.world = world
        self.config = config or DriveConfig()
        n = world.num_cars
        self.cva = CVA(n, self.config.cva)
        self.exposure = AutoExposure(n, self.config.exposure)
        self.step_count = 0

    def reset(self, seed: int | None = None) -> DriveStep:
        """New sessions; settle the exposure, take the flat field, and return the first step."""
        world = self.world
        frame = world.reset(seed)
        self.exposure.reset()
        if self.config.auto_exposure:
            world.expert_exposure_ms[:] = self.exposure.exposure_ms
            frame = world.observe()
            for _ in range(self.config.settle_frames):
                frame = world.step(expert_exposure_ms=self.exposure.update(frame.expert))
        self.cva.reset()
        self.cva.calibrate(world.calibration_lines(self.config.calibration_frames))
        self.step_count = 0
        return self._analyse(frame)

    def _analyse(self, frame: Frame) -> DriveStep:
        state, centre = self.cva.update(frame.expert)
        self._pending = (state, centre)
        if self.config.auto_exposure:
            self._next_exposure = self.exposure.update(frame.expert)
        else:
            self._next_exposure = None
        return DriveStep(frame=frame, expert_state=state, expert_centre_px=centre)

    def step(self) -> DriveStep:
        """Act on the last frame (steer, speed zones, exposure) and return the next one."""
        state, centre = self._pending
        steer = centre if self.config.steer_by == "expert" else None
        frame = self.world.step(line_centre_px=steer, states=state, expert_exposure_ms=self._next_exposure)
        self.step_count += 1
        return self._analyse(frame)
