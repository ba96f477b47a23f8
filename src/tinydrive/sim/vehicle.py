"""The mini-vehicle: a kinematic bicycle with a line-following steering controller.

State per car (arrays): position ``x_m, y_m``, heading, speed and steering
angle. Each frame the driver reports where it sees the line centre (a pixel
position on the scan line, or NaN when it does not know); the controller
steers towards it by pure pursuit on the look-ahead point, with a slowly
drifting aim offset that makes the car sway across the lane as the published
recordings do (track-centre std 7-15 px, spec section 0.5). Speed follows
the target (full speed, or the limit inside a speed-limit zone) with a first
order lag.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from tinydrive.errors import ConfigError


#: The fastest car simulated. Motion blur within the exposure is not modelled (docs/loop.md): at 5 m/s the car
#: moves 5 mm during the student's 1.0 ms exposure, under a pixel's 7 mm footprint on the floor; faster, the
#: blur left out would matter. Nor is tyre slip: the kinematic bicycle is already generous at 2 m/s in a
#: 0.45 m turn (v^2 / r = 0.9 g). Faster than this is a typo, not a car.
MAX_SPEED_M_S = 5.0


@dataclass(frozen=True)
class VehicleConfig:
    """Vehicle and controller parameters.

    Attributes:
        wheelbase_m: 0.175 m (NXP Cup Alamak / DFRobot class chassis).
        max_steer_deg: servo range (+-30 deg, spec section 7).
        speed_m_s, limited_speed_m_s: target speeds outside / inside speed-limit zones.
        speed_tau_s: time constant of the speed response.
        steer_tau_s: servo time constant.
        frame_period_ms: time between frames (the camera and control rate).
        sway_px: std of the aim offset in pixels on the scan line.
        sway_tau_s: correlation time of the aim offset.
    """

    wheelbase_m: float = 0.175
    max_steer_deg: float = 30.0
    speed_m_s: float = 1.0
    limited_speed_m_s: float = 0.5
    speed_tau_s: float = 0.3
    steer_tau_s: float = 0.05
    frame_period_ms: float = 5.0
    sway_px: float = 6.0
    sway_tau_s: float = 2.0

    def __post_init__(self) -> None:
        for name in ("wheelbase_m", "max_steer_deg", "speed_m_s", "limited_speed_m_s", "speed_tau_s",
                     "steer_tau_s", "frame_period_ms", "sway_tau_s"):
            if not getattr(self, name) > 0:
                raise ConfigError(f"VehicleConfig.{name} = {getattr(self, name)!r}: expected a positive number")
        for name in ("speed_m_s", "limited_speed_m_s"):
            if not getattr(self, name) <= MAX_SPEED_M_S:
                raise ConfigError(f"VehicleConfig.{name} = {getattr(self, name)!r}: expected at most "
                                  f"{MAX_SPEED_M_S:g} m/s (MAX_SPEED_M_S: what the kinematic model is good for)")
        if self.sway_px < 0:
            raise ConfigError(f"VehicleConfig.sway_px = {self.sway_px!r}: expected >= 0")
        if self.max_steer_deg >= 80:
            raise ConfigError(f"VehicleConfig.max_steer_deg = {self.max_steer_deg!r}: expected < 80")

    @property
    def dt_s(self) -> float:
        """Time step in seconds."""
        return self.frame_period_ms * 1e-3


def steer_towards(target_lateral_m: np.ndarray, lookahead_m: float, config: VehicleConfig) -> np.ndarray:
    """Pure-pursuit steering angle (rad) to reach a point ``target_lateral_m`` (left +) on the scan line."""
    curvature = 2.0 * target_lateral_m / (lookahead_m ** 2 + target_lateral_m ** 2)
    limit = math.radians(config.max_steer_deg)
    return np.clip(np.arctan(config.wheelbase_m * curvature), -limit, limit)


def integrate(x_m: np.ndarray, y_m: np.ndarray, heading: np.ndarray, speed: np.ndarray, steer: np.ndarray,
              dt_s: float, wheelbase_m: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Advance the kinematic bicycle (rear-axle reference) by ``dt_s``; returns new x, y, heading."""
    yaw_rate = speed / wheelbase_m * np.tan(steer)
    mid = heading + 0.5 * yaw_rate * dt_s
    return x_m + speed * np.cos(mid) * dt_s, y_m + speed * np.sin(mid) * dt_s, heading + yaw_rate * dt_s
