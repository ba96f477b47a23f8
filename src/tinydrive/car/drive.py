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

:class:`FleetDrive` puts a student at the wheel instead, or mixes the two
(DAgger), car by car and frame by frame as its driver says
(:mod:`tinydrive.car.drivers`; :func:`drive_for` picks the drive a driver
needs): the student's int8 states open and close the speed-limit zones and
choose the turn when the line is lost, and the car keeps to the track by the
CVA's centre finder run on the student's own camera (Cam-VNN at 1 ms, with a
fixed digital gain set from its white calibration: the VNN outputs only the
state). A safety override hands the wheel to the expert when the expert sees
the track centre near the edge of the view.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from typing import Callable

from tinydrive.car.drivers import DRIVERS, Driver, StudentDriver  # noqa: F401 (DRIVERS: the CLI's choices)
from tinydrive.data.lut import apply_published_lut
from tinydrive.errors import ConfigError
from tinydrive.expert.cva import CVA, CVAConfig
from tinydrive.expert.exposure import AutoExposure, ExposureConfig
from tinydrive.sim.world import Frame, VectorWorld
from tinydrive.states import STATES

_LEFT, _RIGHT = STATES.index("LeftTurn"), STATES.index("RightTurn")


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
    """One frame of every car with what the expert made of its Cam-CVA line.

    ``student_lines`` (Cam-VNN after the published contrast table),
    ``student_state``, ``student_logits`` and ``expert_drives`` (True where
    the expert drives the car's next action) are set by :class:`FleetDrive`.
    """

    frame: Frame
    expert_state: np.ndarray
    expert_centre_px: np.ndarray
    student_lines: np.ndarray | None = None
    student_state: np.ndarray | None = None
    student_logits: np.ndarray | None = None
    expert_drives: np.ndarray | None = None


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
        self._calibrate()
        self.step_count = 0
        return self._analyse(frame)

    def _calibrate(self) -> None:
        """Take whatever else a session needs before its first frame (nothing for the expert alone)."""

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


#: Where the student aims, off the image centre, in a turn it recognises while it sees no track centre (pixels).
TURN_AIM_PX = 60.0


class FleetDrive(ExpertDrive):
    """Every car driven by the student, the expert, or a DAgger mix of the two (see the module docstring).

    Args:
        student: int8 logits ``(N, 7)`` of Cam-VNN lines after the published
            contrast table (for example ``lambda x: tinydrive.quant.engine.run(model, x)``).
        driver: who drives each car frame by frame (:mod:`tinydrive.car.drivers`; None: the
            student, :class:`~tinydrive.car.drivers.StudentDriver`; the expert alone is
            :class:`ExpertDrive`, see :func:`drive_for`).
        collection: the run's collection this drive belongs to (1 for the first): it sets DAgger's share.
        safety_px: hand the car to the expert while the expert sees the track centre further than
            this from the image centre; None never does (the student alone, for example at a test).
        seed: the generator of the driver's draws.

    Raises:
        ConfigError: ``collection`` below 1 or ``safety_px`` not positive.
    """

    def __init__(self, world: VectorWorld, student: Callable[[np.ndarray], np.ndarray],
                 driver: Driver | None = None, collection: int = 1, safety_px: float | None = None,
                 seed: int = 0, config: DriveConfig | None = None):
        if isinstance(collection, bool) or not isinstance(collection, int) or collection < 1:
            raise ConfigError(f"collection = {collection!r}: expected an integer from 1 (the first collection)")
        if safety_px is not None and not safety_px > 0:
            raise ConfigError(f"safety_px = {safety_px!r}: expected a positive number of pixels, or None")
        self.student = student
        self.driver, self.collection = driver or StudentDriver(), collection
        self.beta = self.driver.beta_at(collection)
        self.safety_px = safety_px
        self.rng = np.random.default_rng(seed)
        self.follower = CVA(world.num_cars, (config or DriveConfig()).cva)
        self.gain = np.ones(world.num_cars, dtype=np.float32)
        super().__init__(world, config)

    def _calibrate(self) -> None:
        # A fixed digital gain brings the 1 ms line's white to the level the expert's
        # auto-exposure aims at (ExposureConfig.target_dn), so that the CVA's centre
        # finder (thresholds in DN) sees the track edges; its state output is not used.
        white = self.world.calibration_lines(self.config.calibration_frames, camera="student").astype(np.float32)
        inner = white[:, :, self.follower.config.first_px:self.follower.config.last_px + 1]
        p90 = np.percentile(inner, 90, axis=(0, 2))
        self.gain = np.clip(self.config.exposure.target_dn / np.maximum(p90, 1.0), 1.0, 16.0).astype(np.float32)
        self.follower.reset()
        self.follower.calibrate(self._gained(white))

    def _gained(self, lines: np.ndarray) -> np.ndarray:
        return np.clip(lines.astype(np.float32) * self.gain[..., :, None], 0, 255).astype(np.uint8)

    def _analyse(self, frame: Frame) -> DriveStep:
        step = super()._analyse(frame)
        lines = apply_published_lut(frame.student)
        logits = self.student(lines)
        student_state = logits.argmax(axis=1)
        _, centre = self.follower.update(self._gained(frame.student))
        lost = ~np.isfinite(centre)
        cam_centre = self.world.config.camera.centre_px
        centre = np.where(lost & (student_state == _LEFT), cam_centre - TURN_AIM_PX, centre)
        centre = np.where(lost & (student_state == _RIGHT), cam_centre + TURN_AIM_PX, centre)
        expert_drives = self.driver.expert_cars(self.rng, self.world.num_cars, self.collection)
        if self.safety_px is not None:
            with np.errstate(invalid="ignore"):
                expert_drives |= np.abs(step.expert_centre_px - cam_centre) > self.safety_px
        self._student = (student_state, centre, expert_drives)
        step.student_lines, step.student_state, step.student_logits = lines, student_state, logits
        step.expert_drives = expert_drives
        return step

    def step(self) -> DriveStep:
        """Act on the last frame (each car by its driver) and return the next one."""
        state, centre = self._pending
        student_state, student_centre, expert = self._student
        frame = self.world.step(line_centre_px=np.where(expert, centre, student_centre),
                                states=np.where(expert, state, student_state), expert_exposure_ms=self._next_exposure)
        self.step_count += 1
        return self._analyse(frame)


def drive_for(driver: Driver, world: VectorWorld, student: Callable[[np.ndarray], np.ndarray], collection: int = 1,
              safety_px: float | None = None, seed: int = 0, config: DriveConfig | None = None) -> ExpertDrive:
    """Return the drive ``driver`` needs: :class:`ExpertDrive` when the student never drives (it is then
    asked by the caller, after the frame), a :class:`FleetDrive` (``student`` asked while driving) otherwise."""
    if not driver.needs_student:
        return ExpertDrive(world, config)
    return FleetDrive(world, student, driver, collection=collection, safety_px=safety_px, seed=seed, config=config)
