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
  trip, as options (section 0.2-0.3);
* another team's car (docs/sim.md): each car may draw its own mounting (height,
  pitch, roll about the optical axis, offset from the car's axis; the exact
  pinhole geometry of a rolled camera in :func:`ground_points`), lens (focus on
  and off the axis, vignetting) and sensor (black level, analog gain, read
  noise, conversion gain), from the ranges of :class:`SceneRanges`, whose
  fields carry their unit, physical limits and meaning (:func:`range_fields`).

Signals are in digital numbers (DN). ``light_dn_per_ms`` is the mean raw
level a white surface gives at the image centre per millisecond of exposure
(Dset-1.0: 106 DN at 1.0 ms).
"""

from __future__ import annotations

import io
import math
from dataclasses import dataclass, field, fields, replace
from typing import Any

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
        self._check_mountings()

    def _check_mountings(self) -> None:
        """Refuse ranges that let some car's scan line leave the floor (rolled towards the horizon)."""
        sc = self.scene
        if sc.camera_roll_deg is None:
            return
        heights = sc.camera_height_m or (self.height_m,) * 2
        lookaheads = sc.lookahead_m or (self.lookahead_m,) * 2
        roll = max(abs(r) for r in sc.camera_roll_deg)
        # the worst car: lowest, looking farthest, most rolled; the line's end that tips up looks farthest
        ahead, _ = ground_points(np.array([min(heights)]), np.array([max(lookaheads)]), np.array([roll]),
                                 self.focal_plane_m(self.pad_px(sc)), self.focal_mm)
        far = float(np.max(ahead)) if np.all(np.isfinite(ahead)) else math.inf
        if not far <= MAX_GROUND_DISTANCE_M:
            raise ConfigError(f"SceneRanges.camera_roll_deg = {sc.camera_roll_deg!r}: a camera {min(heights):.2f} m "
                              f"high looking {max(lookaheads):.2f} m ahead, rolled {roll} deg, sees the floor "
                              f"{'beyond the horizon' if far == math.inf else f'{far:.1f} m ahead'} at one end of its "
                              f"line: expected every pixel on the floor within {MAX_GROUND_DISTANCE_M} m (less roll, "
                              f"a higher camera or a shorter look-ahead)")

    @staticmethod
    def pad_px(scene: "SceneRanges") -> int:
        """Pixels rendered beyond each end of the sensor so that the PSF has support there: 2, or 2 sigma of the
        widest PSF the scene draws (a soft lens)."""
        widest = max(scene.psf_sigma_px[1], scene.psf_edge_sigma_px[1] if scene.psf_edge_sigma_px else 0.0)
        return max(_PAD, math.ceil(2.0 * widest))

    def sample_pixels(self, pad: int = _PAD) -> np.ndarray:
        """Output-pixel coordinate of every subsample, pixels ``1 - pad .. 142 + pad``, shape ``((142 + 2 pad) *
        subsamples,)``."""
        idx = np.arange(1 - pad, SENSOR_PIXELS + 1 + pad, dtype=np.float64)
        k = self.subsamples
        sub = (np.arange(k) + 0.5) / k - 0.5
        return (idx[:, None] + self.fill_factor * sub[None, :]).ravel()

    def focal_plane_m(self, pad: int = _PAD) -> np.ndarray:
        """Position of every subsample on the sensor (m, growing to the right, 0 at ``centre_px``)."""
        return (self.sample_pixels(pad) - self.centre_px) * self.pixel_pitch_um * 1e-6

    @property
    def slant_m(self) -> float:
        """Distance from the lens to the centre of the scan line."""
        return math.hypot(self.height_m, self.lookahead_m)

    @property
    def pixel_m(self) -> float:
        """Ground width imaged by one pixel pitch at the scan line (m/px)."""
        return self.pixel_pitch_um * 1e-6 * self.slant_m / (self.focal_mm * 1e-3)

    def sample_offsets_m(self, pad: int = _PAD) -> np.ndarray:
        """Lateral ground offsets (left positive, m) of every subsample, pixels ``1 - pad .. 142 + pad`` of the
        output line, for the nominal mounting (no roll: the scan line is straight and evenly spaced).

        Shape ``((142 + 2 * pad) * subsamples,)``; the output pixel index grows to the right.
        """
        return (-(self.sample_pixels(pad) - self.centre_px) * self.pixel_m).ravel()


def ground_points(height_m: np.ndarray, lookahead_m: np.ndarray, roll_deg: np.ndarray, focal_plane_m: np.ndarray,
                  focal_mm: float) -> tuple[np.ndarray, np.ndarray]:
    """Where each subsample's ray meets the floor, per car: ``(ahead, left)`` in metres from the lens, (N, S).

    Pinhole camera ``height_m`` above the floor, pitched down so that its optical axis meets the floor
    ``lookahead_m`` ahead (pitch ``phi = atan(h / L)``), rolled by ``roll_deg`` about that axis. A
    subsample at ``x`` on the sensor (right positive) sits at ``(x cos r, x sin r)`` in the image
    (right, down); its ray meets the floor at::

        ahead = h (f cos phi - y sin phi) / (f sin phi + y cos phi)
        left  = -h x' / (f sin phi + y cos phi)          with x' = x cos r, y = x sin r

    With no roll this is the straight, evenly spaced line of :meth:`CameraConfig.sample_offsets_m`
    (``left = -x D / f``, ``ahead = L``). A ray at or above the horizon gives ``inf``.
    """
    h = np.asarray(height_m, np.float64)[:, None]
    phi = np.arctan2(h, np.asarray(lookahead_m, np.float64)[:, None])
    roll = np.radians(np.asarray(roll_deg, np.float64))[:, None]
    f = focal_mm * 1e-3
    x = np.asarray(focal_plane_m, np.float64)[None, :]
    right, down = x * np.cos(roll), x * np.sin(roll)
    den = f * np.sin(phi) + down * np.cos(phi)
    with np.errstate(divide="ignore", invalid="ignore"):
        ahead = np.where(den > 0, h * (f * np.cos(phi) - down * np.sin(phi)) / den, np.inf)
        left = np.where(den > 0, -h * right / den, np.inf)
    return ahead, left


def _range(default: Any, unit: str, limits: tuple[float, float], models: str, *, fixed_by: str | None = None,
           option: str | None = None, option_unit: str | None = None, option_scale: float = 1.0) -> Any:
    """A :class:`SceneRanges` field with what describes it: its unit, its physical limits, what it models, the
    :class:`CameraConfig` field that holds it when the range is None (``fixed_by``), and the ``sim generate``
    option that overrides it (``option``, typed in ``option_unit``: ``value * option_scale`` is the field's
    unit)."""
    return field(default=default, metadata={"unit": unit, "limits": limits, "models": models, "fixed_by": fixed_by,
                                            "option": option, "option_unit": option_unit or unit,
                                            "option_scale": option_scale})


def _span(name: str, value: tuple[float, float], lo: float, hi: float, unit: str = "") -> None:
    if not (isinstance(value, tuple) and len(value) == 2
            and all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in value)
            and lo <= value[0] <= value[1] <= hi):
        raise ConfigError(f"SceneRanges.{name} = {value!r}: expected (low, high) with {lo} <= low <= high <= {hi}"
                          f"{' ' + unit if unit and unit != '1' else ''}")


#: Most a scan line may reach ahead of the car (m): a roll that tips the end of the line towards the horizon
#: would image the ceiling of the hall, not the floor (the check in :meth:`CameraConfig.__post_init__`).
MAX_GROUND_DISTANCE_M = 3.0


@dataclass(frozen=True)
class SceneRanges:
    """Ranges of the per-session (per-car) randomisation; each is drawn uniformly in (low, high).

    Set low == high to fix a parameter. Each field carries its unit, its physical limits and what it models
    (:func:`range_fields`; ``tinydrive sim generate --show-ranges`` prints them). Defaults cover the
    published recordings (spec sections 2-5): white 93-106 DN/ms in the three sets, floor 0.27-0.67 of
    white, tape 0.03-0.05, vignetting 0.7-0.85 at the edges with the right side darker, gradients of
    +-10 %, occasional soft shadows. The camera's mounting, lens and sensor ranges default to None: every
    car then has the :class:`CameraConfig`'s value (the sets of today, bit for bit); given a range, each
    car draws its own (another team's car), after every other draw, so the rest of a world's random
    stream stays as it was.

    Attributes:
        light_dn_per_ms: white level per ms of exposure at the image centre.
        floor_reflectance, tape_reflectance: relative to the white track.
        vignetting_quad, vignetting_tilt: ``V(u) = 1 - a u^2 - b u``, u in [-1, 1] left to right.
        psf_sigma_px: optics blur, the lens's focus (spec 3.2: 0.6-1.0 px).
        psf_edge_sigma_px: the PSF sigma at the ends of the line (u = +-1),
            for a lens whose focus degrades off its axis: ``sigma(u) =
            s0 + (s1 - s0) u^2`` with ``s0`` from ``psf_sigma_px``. None: the
            same PSF across the line.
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
        camera_roll_deg: rotation of the camera about its optical axis
            (positive: the right end of the line tips down and looks nearer);
            the scan line crosses the track at a slant and its pixels' footprints
            grow towards the end that looks farther. None: 0.
        camera_offset_m: the camera mounted beside the car's axis (left
            positive); the controller still steers the image centre onto the
            track centre, so the car runs that far off the centreline. None: 0.
        black_level_dn: the sensor's black level (offset). None: ``CameraConfig.black_offset_dn``.
        sensor_gain: analog gain after the pixels (multiplies the signal and
            the shot noise's DN per electron alike). None: 1.
        read_noise_dn: temporal dark (read) noise. None: ``CameraConfig.read_noise_dn``.
        gain_dn_per_e: the conversion gain K (shot noise variance ``K x signal``).
            None: ``CameraConfig.gain_dn_per_e``.
        finish_reflectance: the FinishLine stripes' material, each of its two
            stripes drawn on its own (a dark grey or patterned material instead
            of black tape). None: ``tape_reflectance``.
        marking_offset_m: the speed-limit and finish markings laid off the
            centreline (tape laid by hand), per session; a stripe pushed onto an
            edge line merges with it (StartSpeedLimit's five stripes leave only
            1.5 cm beside them), one pushed past it is not drawn. None: 0.
        floor_patch_probability: chance a session's floor has a patch of
            another reflectance beside the track (only the floor changes: track
            and tape keep theirs), drifting slowly across the line.
        floor_patch_reflectance, floor_patch_width_px: its reflectance and width.
        neighbour_probability: chance a session's track has another track
            beside it, parallel and in view (a section of the same circuit
            coming back, or a second circuit), on the left or the right.
        neighbour_gap_m: the floor between the two tracks' outer edges.
    """

    light_dn_per_ms: tuple[float, float] = _range(
        (85.0, 125.0), "DN/ms", (1.0, 5000.0), "white level per ms of exposure at the image centre (light x "
        "responsivity x aperture)", option="--light")
    floor_reflectance: tuple[float, float] = _range((0.25, 0.70), "1", (0.0, 1.0),
                                                    "floor beyond the edge lines, relative to white track",
                                                    option="--floor-reflectance")
    tape_reflectance: tuple[float, float] = _range((0.03, 0.05), "1", (0.0, 1.0),
                                                   "black tape (edge lines, markings), relative to white")
    vignetting_quad: tuple[float, float] = _range((0.12, 0.30), "1", (-0.5, 0.95),
                                                  "lens vignetting a in V(u) = 1 - a u^2 - b u (the fall-off at the "
                                                  "ends)", option="--vignetting")
    vignetting_tilt: tuple[float, float] = _range((0.0, 0.10), "1", (-0.5, 0.5),
                                                  "vignetting tilt b (positive: right side darker)",
                                                  option="--vignetting-tilt")
    psf_sigma_px: tuple[float, float] = _range((0.6, 1.0), "px", (0.05, 3.0),
                                               "focus: Gaussian PSF sigma of the lens", option="--psf-sigma-px")
    psf_edge_sigma_px: tuple[float, float] | None = _range(
        None, "px", (0.05, 3.0), "focus at the ends of the line (field curvature: the PSF grows as u^2 off the "
        "axis)", option="--psf-edge-sigma-px")
    gradient_linear: tuple[float, float] = _range((-0.10, 0.10), "1", (-0.5, 0.5),
                                                  "illumination gradient g1 in 1 + g1 u + g2 u^2")
    gradient_quad: tuple[float, float] = _range((-0.05, 0.05), "1", (-0.5, 0.5), "illumination curvature g2")
    shadow_probability: float = _range(0.3, "probability", (0.0, 1.0), "a session has a drifting soft shadow")
    shadow_depth: tuple[float, float] = _range((0.10, 0.50), "1", (0.0, 0.95), "the shadow's depth")
    shadow_width_px: tuple[float, float] = _range((10.0, 40.0), "px", (1.0, 200.0), "the shadow's FWHM")
    flicker_depth: tuple[float, float] = _range((0.0, 0.02), "1", (0.0, 0.5),
                                                "100 Hz mains flicker amplitude before exposure averaging")
    light_step_per_frame: float = _range(0.0005, "per frame", (0.0, 1.0), "chance of an abrupt light step")
    light_step_factor: tuple[float, float] = _range((0.7, 1.3), "x", (0.1, 10.0), "the light step's factor")
    floor_drift_per_frame: float = _range(0.002, "1 per frame", (0.0, 0.1),
                                          "std of the floor reflectance's random walk")
    camera_height_m: tuple[float, float] | None = _range(
        None, "m", (0.05, 1.0), "camera mounting height above the floor", fixed_by="height_m",
        option="--camera-height-cm", option_unit="cm", option_scale=0.01)
    lookahead_m: tuple[float, float] | None = _range(
        None, "m", (0.05, 2.0), "pitch: distance ahead of the camera where the scan line meets the floor",
        fixed_by="lookahead_m", option="--lookahead-cm", option_unit="cm", option_scale=0.01)
    spot_probability: float = _range(0.0, "probability", (0.0, 1.0), "a session has a drifting spot light")
    spot_gain: tuple[float, float] = _range((0.3, 1.0), "1", (0.0, 5.0), "the spot's extra brightness at its peak")
    spot_width_px: tuple[float, float] = _range((15.0, 50.0), "px", (1.0, 200.0), "the spot's FWHM")
    camera_roll_deg: tuple[float, float] | None = _range(
        None, "deg", (-20.0, 20.0), "roll of the camera about its optical axis (+: right end nearer)",
        fixed_by="roll_deg", option="--roll-deg")
    camera_offset_m: tuple[float, float] | None = _range(
        None, "m", (-0.2, 0.2), "lateral offset of the camera from the car's axis (+: left)",
        fixed_by="offset_m", option="--lateral-offset-cm", option_unit="cm", option_scale=0.01)
    black_level_dn: tuple[float, float] | None = _range(
        None, "DN", (0.0, 100.0), "sensor black level (offset)", fixed_by="black_offset_dn",
        option="--black-level-dn")
    sensor_gain: tuple[float, float] | None = _range(
        None, "x", (0.1, 10.0), "analog gain after the pixels (signal and shot noise in DN)", fixed_by="analog_gain",
        option="--sensor-gain")
    read_noise_dn: tuple[float, float] | None = _range(
        None, "DN", (0.0, 20.0), "temporal dark (read) noise, rms", fixed_by="read_noise_dn",
        option="--read-noise-dn")
    gain_dn_per_e: tuple[float, float] | None = _range(
        None, "DN/e-", (0.001, 0.5), "conversion gain K: shot noise variance K x signal", fixed_by="gain_dn_per_e",
        option="--conversion-gain")
    finish_reflectance: tuple[float, float] | None = _range(
        None, "1", (0.0, 1.0), "FinishLine stripes' material, each stripe on its own (None: the tape's)",
        option="--finish-reflectance")

    marking_offset_m: tuple[float, float] | None = _range(
        None, "m", (-0.15, 0.15), "markings laid off the centreline (+: left), their stripes painted over the edge "
        "lines, not the floor", option="--marking-offset-cm", option_unit="cm", option_scale=0.01)
    floor_patch_probability: float = _range(0.0, "probability", (0.0, 1.0),
                                            "a session's floor has a patch of another floor (a mat, tiles, a "
                                            "table's shadow) drifting through the view")
    floor_patch_reflectance: tuple[float, float] = _range((0.10, 0.90), "1", (0.0, 1.0),
                                                          "the patch's reflectance, relative to white track")
    floor_patch_width_px: tuple[float, float] = _range((10.0, 60.0), "px", (1.0, 300.0), "the patch's width")
    neighbour_probability: float = _range(0.0, "probability", (0.0, 1.0),
                                          "a session's track has another track beside it, in view (a section of "
                                          "the circuit coming back)")
    neighbour_gap_m: tuple[float, float] = _range((0.10, 0.50), "m", (0.0, 2.0),
                                                  "the floor between the two tracks' outer edges")

    def __post_init__(self) -> None:
        for f in fields(self):
            value, meta = getattr(self, f.name), f.metadata
            lo, hi = meta["limits"]
            if isinstance(f.default, tuple) or f.default is None:
                if value is not None:
                    _span(f.name, value, lo, hi, meta["unit"])
            elif isinstance(value, bool) or not isinstance(value, (int, float)) or not lo <= value <= hi:
                what = "a probability 0..1" if meta["unit"] == "probability" else f"a number {lo}..{hi}"
                raise ConfigError(f"SceneRanges.{f.name} = {value!r}: expected {what}")
        # the lens must leave some light at the borders, whatever the car draws
        for a in self.vignetting_quad:
            for b in self.vignetting_tilt:
                if 1.0 - max(a, 0.0) - abs(b) < 0.02:
                    raise ConfigError(f"SceneRanges.vignetting_quad = {self.vignetting_quad!r} with vignetting_tilt "
                                      f"= {self.vignetting_tilt!r}: V(u) = 1 - a u^2 - b u falls to "
                                      f"{1.0 - max(a, 0.0) - abs(b):.2f} at a border: expected a + |b| <= 0.98")

    def with_light(self, light_dn_per_ms: float | tuple[float, float]) -> "SceneRanges":
        """A copy with the light level fixed (a number) or drawn from a new range."""
        span = light_dn_per_ms if isinstance(light_dn_per_ms, tuple) else (float(light_dn_per_ms),) * 2
        return replace(self, light_dn_per_ms=span)

    @classmethod
    def nominal(cls) -> "SceneRanges":
        """Nominal light: 100 DN/ms, no light steps; the rest of the world stays random."""
        return cls(light_dn_per_ms=(100.0, 100.0), light_step_per_frame=0.0)


@dataclass(frozen=True)
class RangeField:
    """What one :class:`SceneRanges` field draws, as ``--show-ranges`` prints it.

    Attributes:
        name: the field.
        low, high: the range in effect (a fixed value: low == high; None ranges show the camera's value).
        unit: of ``low`` and ``high``.
        models: what it models.
        limits: the physical limits a range must lie in.
        source: ``"range"`` (drawn per car), ``"fixed"`` (None: the :class:`CameraConfig`'s value for
            every car) or ``"rate"`` (a probability or rate, not a range).
        option: the ``sim generate`` option that overrides it (None: only ``--ranges FILE``).
        option_unit, option_scale: the option's unit and ``option value * option_scale = field value``.
    """

    name: str
    low: float
    high: float
    unit: str
    models: str
    limits: tuple[float, float]
    source: str
    option: str | None
    option_unit: str
    option_scale: float


def range_fields(camera: "CameraConfig | None" = None) -> list[RangeField]:
    """Return every field of ``camera.scene`` (default: the default camera) with the range it draws.

    A None range shows the :class:`CameraConfig` value every car then has (or the value that stands for
    none: roll 0 deg, offset 0 m, gain x1, the tape's reflectance).
    """
    camera = camera or CameraConfig()
    scene = camera.scene
    rows = []
    for f in fields(scene):
        meta, value = f.metadata, getattr(scene, f.name)
        if isinstance(value, tuple):
            low, high, source = float(value[0]), float(value[1]), "range"
        elif value is None:
            fixed = _fixed_value(camera, f.name, meta["fixed_by"])
            low = high = fixed[0] if isinstance(fixed, tuple) else fixed
            high = fixed[1] if isinstance(fixed, tuple) else high
            source = "fixed"
        else:
            low = high = float(value)
            source = "rate"
        rows.append(RangeField(f.name, low, high, meta["unit"], meta["models"], tuple(meta["limits"]), source,
                               meta["option"], meta["option_unit"], meta["option_scale"]))
    return rows


def _fixed_value(camera: "CameraConfig", name: str, fixed_by: str | None) -> float | tuple[float, float]:
    if name == "finish_reflectance":
        return camera.scene.tape_reflectance
    if name == "psf_edge_sigma_px":
        return camera.scene.psf_sigma_px
    if fixed_by in ("roll_deg", "offset_m") or name == "marking_offset_m":
        return 0.0
    if fixed_by == "analog_gain":
        return 1.0
    return float(getattr(camera, fixed_by))


@dataclass
class Sensor:
    """One physical sensor per car: its fixed pattern (PRNU gains and DSNU offsets per pixel) and, when the
    scene draws them per car, its black level, analog gain, read noise and conversion gain.

    Drawn once per session; two cameras on one car have different fixed patterns. A per-car field left
    None takes the :class:`CameraConfig`'s value (every car alike, as before these could be drawn).
    """

    prnu_gain: np.ndarray  # (N, 142) float32, around 1
    dsnu_dn: np.ndarray  # (N, 142) float32, around 0
    black_dn: np.ndarray | None = None  # (N,) float32
    analog_gain: np.ndarray | None = None  # (N,) float32
    read_noise_dn: np.ndarray | None = None  # (N,) float32
    gain_dn_per_e: np.ndarray | None = None  # (N,) float32

    @classmethod
    def draw(cls, rng: np.random.Generator, count: int, config: CameraConfig) -> "Sensor":
        """Draw the fixed patterns of ``count`` sensors."""
        gain = 1.0 + config.prnu * rng.standard_normal((count, SENSOR_PIXELS), dtype=np.float32)
        dsnu = config.dsnu_dn * rng.standard_normal((count, SENSOR_PIXELS), dtype=np.float32)
        return cls(gain.astype(np.float32), dsnu.astype(np.float32))

    @property
    def per_car(self) -> bool:
        """Whether any of the black level, gain or noise differs from car to car."""
        return any(v is not None for v in (self.black_dn, self.analog_gain, self.read_noise_dn, self.gain_dn_per_e))


def psf_weights(sigma_px: np.ndarray, pad: int = _PAD) -> np.ndarray:
    """Gaussian PSF weights per car over ``2 pad + 1`` taps (5 by default), shape (N, 2 pad + 1), each row
    summing to 1."""
    taps = np.arange(-pad, pad + 1, dtype=np.float32)
    w = np.exp(-0.5 * (taps[None, :] / np.asarray(sigma_px, np.float32)[:, None]) ** 2)
    return (w / w.sum(axis=1, keepdims=True)).astype(np.float32)


def blur(scene: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """Convolve padded pixel rows (N, 142 + 2 pad) with PSF weights -> (N, 142): per car (N, 2 pad + 1), or per
    car and pixel (N, 142, 2 pad + 1) for a PSF that changes across the field."""
    if weights.ndim == 3:
        out = weights[:, :, 0] * scene[:, 0:SENSOR_PIXELS]
        for k in range(1, weights.shape[2]):
            out += weights[:, :, k] * scene[:, k:k + SENSOR_PIXELS]
        return out
    out = weights[:, 0:1] * scene[:, 0:SENSOR_PIXELS]
    for k in range(1, weights.shape[1]):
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
    if sensor.per_car:
        return _expose_per_car(signal, dark, sensor, config, rng)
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


def _expose_per_car(signal: np.ndarray, dark: np.ndarray, sensor: Sensor, config: CameraConfig,
                    rng: np.random.Generator) -> np.ndarray:
    """:func:`expose`'s read-out with each car's own black level, analog gain, read noise and conversion gain.

    The analog gain g scales the photo and dark signal and the DN per electron alike: the shot noise variance
    of ``g S`` DN is ``(g K) (g S)``; the read noise and the black level are those at the ADC.
    """
    def per_car(values: np.ndarray | None, default: float) -> np.ndarray | np.float32:
        return np.float32(default) if values is None else np.asarray(values, np.float32)[:, None]

    gain = per_car(sensor.analog_gain, 1.0)
    k = per_car(sensor.gain_dn_per_e, config.gain_dn_per_e) * gain
    read = per_car(sensor.read_noise_dn, config.read_noise_dn)
    black = per_car(sensor.black_dn, config.black_offset_dn)
    signal *= gain
    dark = dark * gain
    std = (signal + dark) * k
    std += read * read
    np.sqrt(std, out=std)
    std *= rng.standard_normal(signal.shape, dtype=np.float32)
    signal += std
    signal += dark + black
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


__all__ = ["CameraConfig", "SceneRanges", "RangeField", "range_fields", "ground_points", "Sensor", "expose", "jpeg_round_trip", "psf_weights", "blur", "flicker_gain", "SENSOR_PIXELS"]
