"""Synthetic camera shifts of recorded lines: another car's mounting, lens and sensor, one axis at a time.

A team's car sees the track through another camera: mounted higher or lower, pitched otherwise, off the
car's axis, behind a lens that vignettes and flares differently, on a sensor with its own black level,
gain and noise. Each axis below transforms published (recorded) lines the way that change would, with a
grid of five severities, as the image-corruption benchmarks do (Hendrycks and Dietterich, "Benchmarking
Neural Network Robustness to Common Corruptions and Perturbations", ICLR 2019: each corruption at
severities 1-5, scored by the mean accuracy over them)::

    shifted = shift_lines(test.lines, "scale", severity=3, seed=0)
    for axis in SHIFT_AXES: ...

The optics and the sensor act on light, so the lines are first taken back through the published lookup
table to raw sensor values (:func:`tinydrive.data.lut.raw_from_recorded`), transformed there, clipped to
the sensor's 8 bits, and put through the table again (what saturates on the sensor saturates in the
recording). The geometric axes resample the line itself.

| axis | what changes on the car | severities 1..5 |
|---|---|---|
| ``scale`` | mounting height and pitch: the track spans more or fewer pixels, about the image centre (71.5 px); linear resampling | x 2^(k/5) on even lines, / 2^(k/5) on odd ones: up to twice and half |
| ``offset`` | the camera off the car's axis: the view slides sideways (even lines one way, odd lines the other) | 4, 8, 12, 18, 24 px |
| ``vignetting`` | a lens whose off-axis light falls as cos^4 of the field angle | 15 ... 60 % at the ends |
| ``black_level`` | a lifted black level (sensor offset, stray light) | +8 ... +48 raw DN |
| ``flare`` | veiling glare: a share of the line's mean light spread over it | 10 ... 50 % |
| ``gain`` | another sensor gain or exposure | x 2^(k/5) on even lines, / 2^(k/5) on odd ones |
| ``noise`` | shot and read noise (EMVA 1288's model: variance a x + b) | read sigma 2 ... 10 DN |
| ``blur`` | defocus: a Gaussian of the given sigma | 0.7 ... 3.5 px |
| ``jpeg`` | a harsher JPEG than the recordings' | quality 60, 40, 25, 15, 8 |
"""

from __future__ import annotations

import io
import math
from dataclasses import dataclass
from typing import Callable

import numpy as np

from tinydrive.data.lut import LUT_CONSTANT_COLUMNS, raw_from_recorded, recorded_from_raw
from tinydrive.errors import ConfigError
from tinydrive.states import LINE_WIDTH

#: The output pixel imaged straight ahead (tinydrive.sim.camera.CameraConfig.centre_px).
CENTRE_PX = 71.5
#: Severities per axis, as in the corruption benchmarks.
SEVERITIES = (1, 2, 3, 4, 5)


@dataclass(frozen=True)
class ShiftAxis:
    """One axis of camera shift: its name, what it models, its five parameters, and the transform.

    ``apply(raw, parameter, rng)`` maps raw sensor lines ``(N, 143)`` float32 to raw float lines (the
    geometric axes ignore the lookup table's domain and act on the recorded values: ``raw`` is then the
    recorded line, see ``optical``).
    """

    name: str
    models: str
    parameters: tuple[float, ...]
    apply: Callable[[np.ndarray, float, np.random.Generator], np.ndarray]
    optical: bool = True


def _resample(lines: np.ndarray, source: np.ndarray) -> np.ndarray:
    """Lines read at fractional pixel positions ``source`` (143,), by linear interpolation, edges held."""
    source = np.clip(source, 0.0, LINE_WIDTH - 1.0)
    left = np.floor(source).astype(np.int64)
    right = np.minimum(left + 1, LINE_WIDTH - 1)
    t = (source - left).astype(np.float32)
    return lines[:, left] * (1.0 - t) + lines[:, right] * t


def _both_ways(lines: np.ndarray, factor: float, one: Callable[[np.ndarray, float], np.ndarray]) -> np.ndarray:
    """``one`` with ``factor`` on the even rows and ``1 / factor`` on the odd ones: a severity that goes both
    ways (a camera higher or lower, a gain up or down) at once."""
    out = np.empty_like(lines)
    out[0::2] = one(lines[0::2], factor)
    out[1::2] = one(lines[1::2], 1.0 / factor)
    return out


def _scale_one(lines, factor):
    # pixel i of the new camera sees what pixel c + (i - c) / factor of the recorded one saw
    i = np.arange(LINE_WIDTH, dtype=np.float64)
    return _resample(lines, CENTRE_PX + (i - CENTRE_PX) / factor)


def _scale(lines, factor, _rng):
    return _both_ways(lines, factor, _scale_one)


def _offset(lines, px, _rng):
    # even lines: the camera sits px to one side; odd lines: to the other
    out = np.empty_like(lines)
    i = np.arange(LINE_WIDTH, dtype=np.float64)
    out[0::2] = _resample(lines[0::2], i + px)
    out[1::2] = _resample(lines[1::2], i - px)
    return out


def _vignetting(raw, edge_loss, _rng):
    # cos^4 of the field angle: (1 + (x / f)^2)^-2, f set so that the line's ends lose edge_loss
    half = (LINE_WIDTH - 1) / 2
    f = half / math.sqrt((1.0 - edge_loss) ** -0.5 - 1.0)
    x = np.arange(LINE_WIDTH, dtype=np.float64) - half
    return raw * ((1.0 + (x / f) ** 2) ** -2).astype(np.float32)


def _black_level(raw, dn, _rng):
    return raw + np.float32(dn)


def _flare(raw, share, _rng):
    return raw * np.float32(1.0 - share) + np.float32(share) * raw.mean(axis=1, keepdims=True)


def _gain(raw, factor, _rng):
    return _both_ways(raw, factor, lambda rows, f: rows * np.float32(f))


def _noise(raw, read_sigma, rng):
    # EMVA 1288: variance = K (signal) + read^2, with K = 0.1 DN per DN of signal (the simulator's sensor)
    sigma = np.sqrt(0.1 * np.maximum(raw, 0.0) + read_sigma ** 2)
    return raw + rng.standard_normal(raw.shape).astype(np.float32) * sigma.astype(np.float32)


def _blur(raw, sigma, _rng):
    radius = int(math.ceil(3 * sigma))
    taps = np.exp(-0.5 * (np.arange(-radius, radius + 1) / sigma) ** 2)
    taps = (taps / taps.sum()).astype(np.float32)
    padded = np.pad(raw, ((0, 0), (radius, radius)), mode="edge")
    return np.stack([np.convolve(row, taps, mode="valid") for row in padded]).astype(np.float32)


def _jpeg(lines, quality, _rng):
    from PIL import Image

    out = np.empty_like(lines)
    for k, line in enumerate(np.clip(np.rint(lines), 0, 255).astype(np.uint8)):
        buffer = io.BytesIO()
        Image.fromarray(line[None, :], mode="L").save(buffer, format="JPEG", quality=int(quality))
        out[k] = np.asarray(Image.open(io.BytesIO(buffer.getvalue())).convert("L"), dtype=np.float32)[0]
    return out


#: The axes, each with its five severities' parameters (the module docstring's table).
SHIFT_AXES: dict[str, ShiftAxis] = {a.name: a for a in (
    ShiftAxis("scale", "mounting height and pitch: the track spans this factor more pixels (even lines) or fewer "
              "(odd lines)", tuple(round(2 ** (k / 5), 4) for k in SEVERITIES), _scale, False),
    ShiftAxis("offset", "the camera off the car's axis (px)", (4.0, 8.0, 12.0, 18.0, 24.0), _offset, False),
    ShiftAxis("vignetting", "cos^4 fall-off: the light lost at the line's ends", (0.15, 0.25, 0.35, 0.47, 0.6),
              _vignetting),
    ShiftAxis("black_level", "a lifted black level (raw DN)", (8.0, 16.0, 24.0, 36.0, 48.0), _black_level),
    ShiftAxis("flare", "veiling glare: the share of the mean light spread over the line",
              (0.1, 0.2, 0.3, 0.4, 0.5), _flare),
    ShiftAxis("gain", "another sensor gain or exposure: this factor up (even lines) or down (odd lines)",
              tuple(round(2 ** (k / 5), 4) for k in SEVERITIES), _gain),
    ShiftAxis("noise", "shot and read noise: the read noise's sigma (raw DN)", (2.0, 4.0, 6.0, 8.0, 10.0), _noise),
    ShiftAxis("blur", "defocus: the Gaussian's sigma (px)", (0.7, 1.2, 1.8, 2.6, 3.5), _blur),
    ShiftAxis("jpeg", "a harsher JPEG (quality)", (60.0, 40.0, 25.0, 15.0, 8.0), _jpeg, False),
)}


def shift_lines(lines: np.ndarray, axis: str, severity: int, seed: int = 0) -> np.ndarray:
    """Return recorded lines ``(N, 143)`` uint8 as a camera shifted along ``axis`` at ``severity`` (1-5) would
    have recorded them (uint8; the published table's constant columns kept at 255).

    Raises:
        ConfigError: an unknown axis (the axes named), a severity outside 1-5, or lines not (N, 143).
    """
    if axis not in SHIFT_AXES:
        raise ConfigError(f"shift axis {axis!r}: expected one of {', '.join(SHIFT_AXES)}")
    if severity not in SEVERITIES:
        raise ConfigError(f"severity {severity!r}: expected an integer from 1 to 5")
    lines = np.asarray(lines)
    if lines.ndim != 2 or lines.shape[1] != LINE_WIDTH:
        raise ConfigError(f"lines of shape {lines.shape}: expected (N, {LINE_WIDTH})")
    spec = SHIFT_AXES[axis]
    parameter = spec.parameters[severity - 1]
    rng = np.random.default_rng([seed, list(SHIFT_AXES).index(axis), severity])
    # the table's constant columns are no light: the transforms see their neighbours' values there
    lines = lines.copy()
    lines[:, :2] = lines[:, 2:3]
    lines[:, -1] = lines[:, -2]
    if spec.optical:
        raw = spec.apply(raw_from_recorded(lines), parameter, rng)
        out = recorded_from_raw(np.clip(np.rint(raw), 0.0, 255.0))
    else:
        out = spec.apply(lines.astype(np.float32), parameter, rng)
    out = np.clip(np.rint(out), 0, 255).astype(np.uint8)
    out[:, list(LUT_CONSTANT_COLUMNS)] = 255
    return out


__all__ = ["CENTRE_PX", "SEVERITIES", "SHIFT_AXES", "ShiftAxis", "shift_lines"]
