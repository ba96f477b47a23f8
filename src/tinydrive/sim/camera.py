"""The line-scan camera: geometry, optics, illumination and the EMVA 1288 sensor chain.

Everything here follows reference/track-camera-expert.md ("the spec"):

* sensor: Melexis MLX75306, 142 pixels of 50 um pitch, 8-bit ADC; the
  published files carry 143 bytes, the 142 pixels at indices 1..142 and one
  byte that is not a pixel at index 0 (spec section 0.1, 3.1);
* geometry (section 3.2): camera at ``height_m`` looking at the ground line
  ``lookahead_m`` ahead; pixel i images the lateral ground position
  ``(i - centre_px) * pitch * D / f`` with ``D`` the slant distance; the defaults
  give the measured 0.72 cm per pixel and a 1.02 m field of view;
* optics: box footprint (fill factor 0.94) sampled at 4 points per pixel, then
  a Gaussian PSF, then vignetting ``V(u) = 1 - a u^2 - b u`` (section 3.3);
* illumination (section 5): per-session level, linear + quadratic gradient,
  drifting soft shadows, 100 Hz flicker averaged over the exposure;
* sensor (section 4, EMVA 1288 linear model): shot noise with variance
  ``K * signal``, dark current, read noise, DSNU, PRNU, rounding, saturation;
* the published recordings' contrast lookup table and JPEG quality-75 round
  trip, as options (section 0.2-0.3).

Signals are in digital numbers (DN). ``light_dn_per_ms`` is the mean raw
level a white surface gives at the image centre per millisecond of exposure
(Dset-1.0: 106 DN at 1.0 ms).
"""

from __future__ import annotations

import io
import math
from dataclasses import dataclass, field, replace

import numpy as np

from tinydrive.errors import ConfigError
from tinydrive.states import LINE_WIDTH

#: Pixels of the MLX75306 (spec 3.1).
SENSOR_PIXELS = 142
#: Extra pixels rendered on each side so that the PSF has support at the borders.
_PAD = 2


@dataclass(frozen=True)
class CameraConfig:
    """Every parameter of the camera and what it sees, with defaults from the spec.

    The fixed properties (geometry, optics, sensor) are fields; what varies
    from one recording session to the next (light level, gradient, shadows,
    flicker, vignetting, PSF, floor and tape reflectance) is drawn per
    session from the ranges in ``scene`` (:class:`SceneRanges`), the domain
    randomisation.

    Attributes:
        height_m, lookahead_m: mounting height and look-ahead of the scan
            line on the ground (spec 3.2 example: 0.25 m, 0.40 m).
        pixel_pitch_um: 50 um (MLX75306, spec 3.1).
        focal_mm: 3.276 mm gives 0.72 cm per pixel at the slant distance
            0.472 m (spec 3.2: "target 0.72 cm/px", "f = 3.3 mm").
        centre_px: output index imaged straight ahead (spec: 71-73.5).
        fill_factor: pixel footprint fraction (0.94, spec 3.2).
        subsamples: ground samples per pixel (box integration).
        gain_dn_per_e: K, the overall system gain (spec 4: 0.01-0.02).
        read_noise_dn, dsnu_dn, prnu: EMVA temporal dark noise, dark signal
            non-uniformity (DN rms) and photo-response non-uniformity
            (fraction rms) (spec 4: 0.8 DN, 0.5 DN, 0.5 %).
        dark_dn_per_ms: dark current (spec 4: 0.1-1 DN/ms).
        black_offset_dn: black level (spec 3.4: 0-5 DN).
        non_pixel_value: the byte at index 0 that is not a pixel.
        scene: the per-session randomisation ranges.
    """

    height_m: float = 0.25
    lookahead_m: float = 0.40
    pixel_pitch_um: float = 50.0
    focal_mm: float = 3.276
    centre_px: float = 71.5
    fill_factor: float = 0.94
    subsamples: int = 4
    gain_dn_per_e: float = 0.015
    read_noise_dn: float = 0.8
    dsnu_dn: float = 0.5
    prnu: float = 0.005
    dark_dn_per_ms: float = 0.3
    black_offset_dn: float = 2.0
    non_pixel_value: int = 255
    scene: "SceneRanges" = field(default_factory=lambda: SceneRanges())

    def __post_init__(self) -> None:
        for name in ("height_m", "lookahead_m", "pixel_pitch_um", "focal_mm", "gain_dn_per_e"):
            if not getattr(self, name) > 0:
                raise ConfigError(f"CameraConfig.{name} = {getattr(self, name)!r}: expected a positive number")
        if not 0 < self.fill_factor <= 1:
            raise ConfigError(f"CameraConfig.fill_factor = {self.fill_factor!r}: expected 0 < fill_factor <= 1")
        if not (isinstance(self.subsamples, int) and 1 <= self.subsamples <= 16):
            raise ConfigError(f"CameraConfig.subsamples = {self.subsamples!r}: expected an integer 1..16")
        for name in ("read_noise_dn", "dsnu_dn", "prnu", "dark_dn_per_ms", "black_offset_dn"):
            if getattr(self, name) < 0:
                raise ConfigError(f"CameraConfig.{name} = {getattr(self, name)!r}: expected >= 0")

    @property
    def slant_m(self) -> float:
        """Distance from the lens to the centre of the scan line."""
        return math.hypot(self.height_m, self.lookahead_m)

    @property
    def pixel_m(self) -> float:
        """Ground width imaged by one pixel pitch at the scan line (m/px)."""
        return self.pixel_pitch_um * 1e-6 * self.slant_m / (self.focal_mm * 1e-3)

    def sample_offsets_m(self) -> np.ndarray:
        """Lateral ground offsets (left positive, m) of every subsample, pixels -1..144 of the output line.

        Shape ``((142 + 2 * pad) * subsamples,)``; the output pixel index grows to the right.
        """
        idx = np.arange(1 - _PAD, SENSOR_PIXELS + 1 + _PAD, dtype=np.float64)
        k = self.subsamples
        sub = (np.arange(k) + 0.5) / k - 0.5
        pos = idx[:, None] + self.fill_factor * sub[None, :]
        return (-(pos - self.centre_px) * self.pixel_m).ravel()


def _span(name: str, value: tuple[float, float], lo: float, hi: float) -> None:
    if not (isinstance(value, tuple) and len(value) == 2 and lo <= value[0] <= value[1] <= hi):
        raise ConfigError(f"SceneRanges.{name} = {value!r}: expected (low, high) with {lo} <= low <= high <= {hi}")


@dataclass(frozen=True)
class SceneRanges:
    """Ranges of the per-session (per-car) randomisation; each is drawn uniformly in (low, high).

    Set low == high to fix a parameter. Defaults cover the published
    recordings (spec sections 2-5): white 93-106 DN/ms in the three sets,
    floor 0.27-0.67 of white, tape 0.03-0.05, vignetting 0.7-0.85 at the edges
    with the right side darker, gradients of +-10 %, occasional soft shadows.

    Attributes:
        light_dn_per_ms: white level per ms of exposure at the image centre.
        floor_reflectance, tape_reflectance: relative to the white track.
        vignetting_quad, vignetting_tilt: ``V(u) = 1 - a u^2 - b u``, u in [-1, 1] left to right.
        psf_sigma_px: optics blur (spec 3.2: 0.6-1.0 px).
        gradient_linear, gradient_quad: spatial illumination ``1 + g1 u + g2 u^2``.
        shadow_probability: chance a session has a drifting soft shadow.
        shadow_depth, shadow_width_px: its depth (fraction) and FWHM.
        flicker_depth: 100 Hz mains flicker amplitude before exposure averaging.
        light_step_per_frame: chance per frame of an abrupt light step.
        light_step_factor: range of the step's factor (spec 5: x0.7-1.3).
        floor_drift_per_frame: std of the floor reflectance random walk per frame.
        camera_height_m, lookahead_m: per-car camera mounting (height above
            the floor, distance ahead of the scan line: the pitch), drawn per
            session across a fleet; None keeps the :class:`CameraConfig`'s for
            every car. The car's controller keeps the nominal calibration.
        spot_probability: chance a session has a drifting spot light (a bright
            band, from a lamp's reflection or a sunbeam).
        spot_gain, spot_width_px: its extra brightness (fraction of the light
            level at its peak) and FWHM.
    """

    light_dn_per_ms: tuple[float, float] = (85.0, 125.0)
    floor_reflectance: tuple[float, float] = (0.25, 0.70)
    tape_reflectance: tuple[float, float] = (0.03, 0.05)
    vignetting_quad: tuple[float, float] = (0.12, 0.30)
    vignetting_tilt: tuple[float, float] = (0.0, 0.10)
    psf_sigma_px: tuple[float, float] = (0.6, 1.0)
    gradient_linear: tuple[float, float] = (-0.10, 0.10)
    gradient_quad: tuple[float, float] = (-0.05, 0.05)
    shadow_probability: float = 0.3
    shadow_depth: tuple[float, float] = (0.10, 0.50)
    shadow_width_px: tuple[float, float] = (10.0, 40.0)
    flicker_depth: tuple[float, float] = (0.0, 0.02)
    light_step_per_frame: float = 0.0005
    light_step_factor: tuple[float, float] = (0.7, 1.3)
    floor_drift_per_frame: float = 0.002
    camera_height_m: tuple[float, float] | None = None
    lookahead_m: tuple[float, float] | None = None
    spot_probability: float = 0.0
    spot_gain: tuple[float, float] = (0.3, 1.0)
    spot_width_px: tuple[float, float] = (15.0, 50.0)

    def __post_init__(self) -> None:
        limits = {"light_dn_per_ms": (1.0, 5000.0), "floor_reflectance": (0.0, 1.0),
                  "tape_reflectance": (0.0, 1.0), "vignetting_quad": (-0.5, 0.95),
                  "vignetting_tilt": (-0.5, 0.5), "psf_sigma_px": (0.05, 3.0), "gradient_linear": (-0.5, 0.5),
                  "gradient_quad": (-0.5, 0.5), "shadow_depth": (0.0, 0.95), "shadow_width_px": (1.0, 200.0),
                  "flicker_depth": (0.0, 0.5), "light_step_factor": (0.1, 10.0), "spot_gain": (0.0, 5.0),
                  "spot_width_px": (1.0, 200.0)}
        for name, (lo, hi) in limits.items():
            _span(name, getattr(self, name), lo, hi)
        for name, (lo, hi) in {"camera_height_m": (0.05, 1.0), "lookahead_m": (0.05, 2.0)}.items():
            if getattr(self, name) is not None:
                _span(name, getattr(self, name), lo, hi)
        for name in ("shadow_probability", "light_step_per_frame", "spot_probability"):
            if not 0 <= getattr(self, name) <= 1:
                raise ConfigError(f"SceneRanges.{name} = {getattr(self, name)!r}: expected a probability 0..1")

    def with_light(self, light_dn_per_ms: float | tuple[float, float]) -> "SceneRanges":
        """A copy with the light level fixed (a number) or drawn from a new range."""
        span = light_dn_per_ms if isinstance(light_dn_per_ms, tuple) else (float(light_dn_per_ms),) * 2
        return replace(self, light_dn_per_ms=span)

    @classmethod
    def nominal(cls) -> "SceneRanges":
        """Nominal light: 100 DN/ms, no light steps; the rest of the world stays random."""
        return cls(light_dn_per_ms=(100.0, 100.0), light_step_per_frame=0.0)


@dataclass
class Sensor:
    """The fixed pattern of one physical sensor: PRNU gains and DSNU offsets per pixel, per car.

    Drawn once per session; two cameras on one car have different sensors.
    """

    prnu_gain: np.ndarray  # (N, 142) float32, around 1
    dsnu_dn: np.ndarray  # (N, 142) float32, around 0

    @classmethod
    def draw(cls, rng: np.random.Generator, count: int, config: CameraConfig) -> "Sensor":
        """Draw the fixed patterns of ``count`` sensors."""
        gain = 1.0 + config.prnu * rng.standard_normal((count, SENSOR_PIXELS), dtype=np.float32)
        dsnu = config.dsnu_dn * rng.standard_normal((count, SENSOR_PIXELS), dtype=np.float32)
        return cls(gain.astype(np.float32), dsnu.astype(np.float32))


def psf_weights(sigma_px: np.ndarray) -> np.ndarray:
    """5-tap Gaussian PSF weights per car, shape (N, 5), each row summing to 1."""
    taps = np.arange(-_PAD, _PAD + 1, dtype=np.float32)
    w = np.exp(-0.5 * (taps[None, :] / np.asarray(sigma_px, np.float32)[:, None]) ** 2)
    return (w / w.sum(axis=1, keepdims=True)).astype(np.float32)


def blur(scene: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """Convolve padded pixel rows (N, 142 + 4) with per-car PSF weights (N, 5) -> (N, 142)."""
    out = weights[:, 0:1] * scene[:, 0:SENSOR_PIXELS]
    for k in range(1, 2 * _PAD + 1):
        out += weights[:, k:k + 1] * scene[:, k:k + SENSOR_PIXELS]
    return out


def flicker_gain(depth: np.ndarray, phase: np.ndarray, time_s: np.ndarray, exposure_ms: np.ndarray) -> np.ndarray:
    """Mean of ``1 + a sin(2 pi 100 t + phase)`` over each exposure window ending at ``time_s``.

    Averaging a sine over T multiplies its depth by ``sinc(100 Hz * T)`` (spec 5).
    """
    t_exp = np.asarray(exposure_ms, np.float64) * 1e-3
    mid = np.asarray(time_s, np.float64) - t_exp / 2
    return (1.0 + depth * np.sinc(100.0 * t_exp) * np.sin(2 * np.pi * 100.0 * mid + phase)).astype(np.float32)


def expose(irradiance: np.ndarray, exposure_ms: np.ndarray, light_dn_per_ms: np.ndarray, sensor: Sensor,
           config: CameraConfig, rng: np.random.Generator) -> np.ndarray:
    """Integrate relative irradiance (N, 142) over the exposure and read it out: raw lines (N, 143) uint8.

    ``irradiance`` already includes reflectance, optics, vignetting and
    illumination (1.0 = white at the centre). Noise per EMVA 1288: the
    photo-electron count is Poisson, approximated by a Gaussian of variance
    ``K * signal`` (the counts are above 1,000 e- wherever it matters);
    dark current adds its own shot noise; read noise is Gaussian; the ADC
    rounds and saturates at 0 and 255.
    """
    t = np.asarray(exposure_ms, np.float32)[:, None]
    signal = irradiance * (np.asarray(light_dn_per_ms, np.float32)[:, None] * t)
    signal *= sensor.prnu_gain
    dark = np.float32(config.dark_dn_per_ms) * t
    # std = sqrt(K * (signal + dark) + read^2), in place to keep one temporary
    std = signal + dark
    std *= np.float32(config.gain_dn_per_e)
    std += np.float32(config.read_noise_dn ** 2)
    np.sqrt(std, out=std)
    std *= rng.standard_normal(signal.shape, dtype=np.float32)
    signal += std
    signal += dark + np.float32(config.black_offset_dn)
    signal += sensor.dsnu_dn
    np.rint(signal, out=signal)
    np.clip(signal, 0, 255, out=signal)
    out = np.empty((signal.shape[0], LINE_WIDTH), dtype=np.uint8)
    out[:, 0] = config.non_pixel_value
    out[:, 1:] = signal
    return out


# ---------------------------------------------------------------------- stored files

def jpeg_round_trip(lines: np.ndarray, quality: int = 75) -> np.ndarray:
    """Encode each 143 x 1 line as a JPEG (PIL, default quality 75) and decode it again."""
    from PIL import Image

    lines = np.asarray(lines, np.uint8)
    out = np.empty_like(lines)
    for i, line in enumerate(lines):
        buf = io.BytesIO()
        Image.fromarray(line[None, :], mode="L").save(buf, format="JPEG", quality=quality)
        buf.seek(0)
        out[i] = np.asarray(Image.open(buf), dtype=np.uint8)[0]
    return out


__all__ = ["CameraConfig", "SceneRanges", "Sensor", "expose", "jpeg_round_trip", "psf_weights", "blur", "flicker_gain", "SENSOR_PIXELS"]
