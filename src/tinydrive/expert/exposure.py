"""The expert camera's PID auto-exposure, vectorized over cars.

Spec (reference/track-camera-expert.md section 5, after the NXP Cup
implementations [S11]-[S13]): ``e_k = target - P90(line[inner])``,
``t_{k+1} = clip(t_k + Kp e_k + Ki sum(e) + Kd (e_k - e_{k-1}), 0.1 ms, 6.5 ms)``,
target 200 DN, Kp 0.005 ms/DN, Ki 0.0005 ms/DN, Kd 0. The upper limit is the
HE-Arc firmware's "normal SI" range of the MLX75306 (spec 3.1). The integral
is clamped (anti-windup) so that a saturated stretch does not wind it up.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tinydrive.data.lut import raw_from_recorded
from tinydrive.errors import ConfigError, SimError
from tinydrive.states import LINE_WIDTH


@dataclass(frozen=True)
class ExposureConfig:
    """Gains and limits of the auto-exposure (defaults from the spec)."""

    target_dn: float = 200.0
    kp_ms_per_dn: float = 0.005
    ki_ms_per_dn: float = 0.0005
    kd_ms_per_dn: float = 0.0
    min_ms: float = 0.1
    max_ms: float = 6.5
    initial_ms: float = 2.0
    integral_limit_dn: float = 2000.0
    first_px: int = 2
    last_px: int = 140
    input: str = "raw"

    def __post_init__(self) -> None:
        if not 0 < self.target_dn < 255:
            raise ConfigError(f"ExposureConfig.target_dn = {self.target_dn!r}: expected 0 < target < 255")
        if not 0 < self.min_ms <= self.initial_ms <= self.max_ms:
            raise ConfigError(f"ExposureConfig min/initial/max = {self.min_ms}/{self.initial_ms}/{self.max_ms} ms: "
                              f"expected 0 < min <= initial <= max")
        if self.input not in ("raw", "published"):
            raise ConfigError(f"ExposureConfig.input = {self.input!r}: expected 'raw' or 'published'")


class AutoExposure:
    """PID exposure controller for ``streams`` cameras: ``update(lines)`` returns the next exposures (ms)."""

    def __init__(self, streams: int = 1, config: ExposureConfig | None = None):
        self.config = config or ExposureConfig()
        self.streams = int(streams)
        self.reset()

    def reset(self) -> None:
        """Back to the initial exposure with an empty integral."""
        n = self.streams
        self.exposure_ms = np.full(n, self.config.initial_ms, dtype=np.float32)
        self.integral = np.zeros(n)
        self.last_error = np.zeros(n)

    def update(self, lines: np.ndarray) -> np.ndarray:
        """Take the lines just read with the current exposures; return the exposures for the next frame.

        Raises:
            SimError: lines not of shape (streams, 143).
        """
        lines = np.asarray(lines)
        if lines.shape != (self.streams, LINE_WIDTH):
            raise SimError(f"lines have shape {lines.shape}: expected ({self.streams}, {LINE_WIDTH})")
        c = self.config
        inner = lines[:, c.first_px:c.last_px + 1]
        inner = raw_from_recorded(inner) if c.input == "published" else inner.astype(np.float32)
        k = int(round(0.9 * (inner.shape[1] - 1)))
        p90 = np.partition(inner, k, axis=1)[:, k]
        error = c.target_dn - p90
        self.integral = np.clip(self.integral + error, -c.integral_limit_dn, c.integral_limit_dn)
        step = c.kp_ms_per_dn * error + c.ki_ms_per_dn * self.integral + c.kd_ms_per_dn * (error - self.last_error)
        self.last_error = error
        self.exposure_ms = np.clip(self.exposure_ms + step, c.min_ms, c.max_ms).astype(np.float32)
        return self.exposure_ms.copy()
