"""A gymnasium environment: the student names the state of the line the car's camera sees.

The car drives the figure-eight (or any circuit) with the expert at the wheel,
exactly as during data collection in the paper; the agent is the student: it
sees the Cam-VNN line (fixed short exposure) and answers with a state.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from tinydrive.errors import ConfigError
from tinydrive.car.drive import DriveConfig, ExpertDrive
from tinydrive.sim.world import VectorWorld, WorldConfig
from tinydrive.states import LINE_WIDTH, NUM_STATES, STATES


@dataclass(frozen=True)
class EnvConfig:
    """Settings of :class:`TrackEnv`.

    Attributes:
        world: the world (circuit, camera, scene ranges, vehicle, exposures).
        drive: how the expert drives (auto-exposure, calibration).
        max_steps: frames before the episode is truncated.
        history: lines kept for ``render()``.
    """

    world: WorldConfig = field(default_factory=WorldConfig)
    drive: DriveConfig = field(default_factory=DriveConfig)
    max_steps: int = 4000
    history: int = 400

    def __post_init__(self) -> None:
        if self.max_steps < 1 or self.history < 1:
            raise ConfigError("EnvConfig.max_steps and EnvConfig.history must be >= 1")


class TrackEnv(gym.Env):
    """The line-scan car on the track; the agent recognises the state of each frame.

    ## Description
    One mini-vehicle drives a circuit (built-in ``figure-eight`` by default),
    steered by the handcrafted expert (CVA) on its auto-exposed camera
    (Cam-CVA). A second camera on the same view (Cam-VNN) takes each line at a
    fixed short exposure (1.0 ms): that line is the observation. The agent
    answers with one of the seven states; the true state comes from the map.

    ## Action space
    ``Discrete(7)``: the state index, in :data:`tinydrive.states.STATES` order
    (0 Crossing, 1 EndSpeedLimit, 2 FinishLine, 3 LeftTurn, 4 RightTurn,
    5 StartSpeedLimit, 6 Straight).

    ## Observation space
    ``Box(0, 255, (143,), uint8)``: the Cam-VNN line.

    | index | observation | min | max |
    |-------|-------------|-----|-----|
    | 0 | not a pixel (the MLX75306's extra byte) | 0 | 255 |
    | 1..142 | pixels, left to right | 0 | 255 |

    ## Rewards
    1 when the action is the true state of the observed frame, else 0.

    ## Starting state
    A random place on the lap, a small lateral offset, a new lighting
    session (light level, floor, shadows, flicker) and new sensors, drawn
    from ``self.np_random``. The expert's exposure settles and it takes its
    flat field before the first observation.

    ## Episode end
    Terminated when the car leaves the track surface; truncated after
    ``max_steps`` frames.

    ## Info
    ``truth`` (state index of the observed frame), ``truth_name``,
    ``expert_state``, ``expert_centre_px``, ``expert_exposure_ms``,
    ``student_exposure_ms``, ``light_dn_per_ms``, ``lap``, ``expert_line``
    (the Cam-CVA line of the same view).

    ## Arguments
    ``TrackEnv(config=EnvConfig(), render_mode=None | "rgb_array")``.

    ## Example
    >>> env = TrackEnv()
    >>> line, info = env.reset(seed=0)
    >>> line, reward, terminated, truncated, info = env.step(info["expert_state"])
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 50}

    def __init__(self, config: EnvConfig | None = None, render_mode: str | None = None):
        self.config = config or EnvConfig()
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ConfigError(f"render_mode = {render_mode!r}: expected None or 'rgb_array'")
        self.render_mode = render_mode
        self.action_space = spaces.Discrete(NUM_STATES)
        self.observation_space = spaces.Box(0, 255, (LINE_WIDTH,), dtype=np.uint8)
        self._world = VectorWorld(1, self.config.world, seed=0)
        self._drive = ExpertDrive(self._world, self.config.drive)
        self._step = None
        self._steps = 0
        self._lines: list[np.ndarray] = []

    def _info(self) -> dict[str, Any]:
        s = self._step
        f = s.frame
        truth = int(f.truth[0])
        return {"truth": truth, "truth_name": STATES[truth], "expert_state": int(s.expert_state[0]),
                "expert_centre_px": float(s.expert_centre_px[0]),
                "expert_exposure_ms": float(f.expert_exposure_ms[0]),
                "student_exposure_ms": float(f.student_exposure_ms[0]),
                "light_dn_per_ms": float(f.light_dn_per_ms[0]), "lap": int(f.lap[0]),
                "expert_line": f.expert[0].copy()}

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """Start a new session; returns ``(line, info)``."""
        super().reset(seed=seed)
        self._step = self._drive.reset(int(self.np_random.integers(0, 2 ** 63 - 1)))
        self._steps = 0
        self._lines = [self._pair()]
        return self._step.frame.student[0].copy(), self._info()

    def _pair(self) -> np.ndarray:
        f = self._step.frame
        return np.stack([f.student[0], f.expert[0]])

    def step(self, action):
        """Score ``action`` against the observed frame, drive one frame on, return the next observation."""
        if self._step is None:
            raise gym.error.ResetNeeded("call reset() before step()")
        if not self.action_space.contains(action):
            raise ConfigError(f"action = {action!r}: expected a state index 0..{NUM_STATES - 1}")
        reward = 1.0 if int(action) == int(self._step.frame.truth[0]) else 0.0
        self._step = self._drive.step()
        self._steps += 1
        self._lines.append(self._pair())
        if len(self._lines) > self.config.history:
            self._lines.pop(0)
        terminated = bool(self._step.frame.off_track[0])
        truncated = self._steps >= self.config.max_steps
        return self._step.frame.student[0].copy(), reward, terminated, truncated, self._info()

    def render(self):
        """``rgb_array``: the last lines of both cameras as a waterfall, Cam-VNN left, Cam-CVA right."""
        if self.render_mode != "rgb_array" or not self._lines:
            return None
        pairs = np.stack(self._lines)  # (T, 2, 143)
        gap = np.full((pairs.shape[0], 4), 128, dtype=np.uint8)
        grey = np.concatenate([pairs[:, 0], gap, pairs[:, 1]], axis=1)
        return np.repeat(grey[:, :, None], 3, axis=2)
