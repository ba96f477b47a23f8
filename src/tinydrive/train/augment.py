"""Data augmentation designed for line scans, vectorized over a batch (numpy).

Each transform mimics something the real camera sees (reference/
track-camera-expert.md, data README):

- **mirror**: the line flipped left-right, LeftTurn and RightTurn swapped.
  Columns 0, 1 and 142 (nearly constant, about 255, in the published
  files) stay where they are; only the 140 inner pixels move.
- **shift**: a small lateral displacement of the car on the track
  (inner pixels moved by up to ``max_shift_px``, edges replicated).
- **exposure**: a shorter or longer integration time. The published files
  went through a contrast lookup table (raw ``r < 89`` kept, above mapped to
  ``min(255, r + 106)``), so the line is taken back to raw values, scaled by
  the exposure ratio, and put through the table again: this is how a 1.0 ms
  line relates to a 2.0 ms one, and it changes contrast, not only level.
- **gain / offset**: a per-recording light level and floor brightness.
- **noise**: sensor noise, Gaussian with a random sigma.

Another car's camera (issue 23, :mod:`tinydrive.data.shifts` measures the same axes on test lines) is
prepared for by the *camera* transforms, drawn per epoch on the uint8 lines before the ones above
(:func:`camera_augment`; the sensor's output is 8 bits, so the result is rounded as a camera would):

- **scale**: the camera mounted higher or lower, pitched otherwise: the track spans a factor more or
  fewer pixels, about a centre that may sit off the image centre; linear resampling, edges held.
- **vignetting**: a lens whose off-axis light falls as cos^4 of the field angle.
- **flare**: veiling glare, a share of the line's mean light spread over it (contrast falls).
- **black level**: a lifted sensor black level (raw DN added).
- **blur**: defocus, a Gaussian of a random sigma.

The optical ones act on raw light, through the published lookup table and back, as in
:mod:`tinydrive.data.shifts`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from tinydrive.data.lut import LUT_CONSTANT_COLUMNS, raw_from_recorded, recorded_from_raw
from tinydrive.errors import ConfigError
from tinydrive.states import LINE_WIDTH, MIRROR_INDEX

#: Columns that move under mirroring and shifting (0, 1 and 142 are fixed).
INNER = slice(2, LINE_WIDTH - 1)
INNER_WIDTH = LINE_WIDTH - 3

@dataclass
class AugmentConfig:
    """Which transforms apply, how often, and how strongly.

    Set ``enabled=False`` (CLI ``--no-augment``) to train on the lines as
    recorded.
    """

    enabled: bool = True
    p_mirror: float = 0.5
    p_shift: float = 0.5
    max_shift_px: int = 6
    p_exposure: float = 0.5
    exposure_ratio: tuple[float, float] = (0.5, 1.3)
    p_gain: float = 0.5
    gain: tuple[float, float] = (0.85, 1.15)
    offset: tuple[float, float] = (-15.0, 15.0)
    p_noise: float = 0.5
    noise_sigma: tuple[float, float] = (0.0, 6.0)
    p_scale: float = 0.0
    scale: tuple[float, float] = (0.5, 2.0)
    scale_centre_px: float = 12.0
    p_vignetting: float = 0.0
    vignetting: tuple[float, float] = (0.0, 0.6)
    p_flare: float = 0.0
    flare: tuple[float, float] = (0.0, 0.5)
    p_black_level: float = 0.0
    black_level_dn: tuple[float, float] = (0.0, 24.0)
    p_blur: float = 0.0
    blur_sigma_px: tuple[float, float] = (0.3, 3.0)

    def __post_init__(self) -> None:
        for name in ("p_mirror", "p_shift", "p_exposure", "p_gain", "p_noise") + CAMERA_PROBABILITIES:
            value = getattr(self, name)
            if not 0.0 <= value <= 1.0:
                raise ConfigError(f"augment.{name} = {value}: expected a probability in [0, 1]")
        if not 0 <= self.max_shift_px < INNER_WIDTH // 2:
            raise ConfigError(f"augment.max_shift_px = {self.max_shift_px}: expected 0..{INNER_WIDTH // 2 - 1}")
        for name in RANGE_FIELDS:
            low, high = getattr(self, name)
            if low > high:
                raise ConfigError(f"augment.{name} = ({low}, {high}): expected low <= high")
        if self.exposure_ratio[0] <= 0:
            raise ConfigError(f"augment.exposure_ratio = {self.exposure_ratio}: expected positive ratios")
        if self.scale[0] <= 0:
            raise ConfigError(f"augment.scale = {self.scale}: expected positive factors")
        if not 0 <= self.scale_centre_px < 40:
            raise ConfigError(f"augment.scale_centre_px = {self.scale_centre_px}: expected 0..40 px")
        if not (0 <= self.vignetting[0] and self.vignetting[1] < 0.95):
            raise ConfigError(f"augment.vignetting = {self.vignetting}: expected edge losses in [0, 0.95)")
        if not (0 <= self.flare[0] and self.flare[1] < 1):
            raise ConfigError(f"augment.flare = {self.flare}: expected shares in [0, 1)")
        if not (0 <= self.black_level_dn[0] and self.black_level_dn[1] <= 128):
            raise ConfigError(f"augment.black_level_dn = {self.black_level_dn}: expected 0..128 raw DN")
        if not (0 < self.blur_sigma_px[0] and self.blur_sigma_px[1] <= 6):
            raise ConfigError(f"augment.blur_sigma_px = {self.blur_sigma_px}: expected sigmas in (0, 6] px")

    @classmethod
    def preset(cls, name: str) -> "AugmentConfig":
        """A named configuration: ``default`` (this class's defaults: the line transforms), ``line`` (the line
        transforms alone, the camera ones off, whatever the defaults), ``camera`` (for another car: the
        exposure range widened to 0.5-3x at p 0.8, the track scaled 0.5-2x at p 0.5, the black level lifted
        0-24 DN at p 0.3; chosen on the training splits, docs/robustness.md) or ``none`` (no augmentation).

        Raises:
            ConfigError: an unknown name (the names listed).
        """
        if name == "default":
            return cls()
        if name == "line":
            return cls(**LEGACY_OFF, **LEGACY_LINE)
        if name == "camera":
            return cls(**CAMERA_PRESET)
        if name == "none":
            return cls(enabled=False, **LEGACY_OFF, **LEGACY_LINE)
        raise ConfigError(f"augmentation preset {name!r}: expected one of {', '.join(AUGMENT_PRESETS)}")

    def with_changes(self, changes: list[str]) -> "AugmentConfig":
        """A copy with ``FIELD=VALUE`` changes (``--augment p_scale=0.5``, ranges as ``LO:HI``).

        Raises:
            ConfigError: an unknown field, or a value that is not a number (or LO:HI for a range), naming it.
        """
        from dataclasses import fields, replace

        kinds = {f.name: f.type for f in fields(self)}
        updates: dict = {}
        for change in changes:
            name, sep, text = change.partition("=")
            name = name.strip().replace("-", "_")
            if not sep or name not in kinds:
                raise ConfigError(f"--augment {change!r}: expected FIELD=VALUE with FIELD one of "
                                  f"{', '.join(kinds)}")
            try:
                if name in RANGE_FIELDS:
                    low, colon, high = text.partition(":")
                    if not colon:
                        raise ValueError
                    updates[name] = (float(low), float(high))
                elif name == "enabled":
                    if text.lower() not in ("true", "false", "1", "0"):
                        raise ValueError
                    updates[name] = text.lower() in ("true", "1")
                elif name == "max_shift_px":
                    updates[name] = int(text)
                else:
                    updates[name] = float(text)
            except ValueError:
                want = "LO:HI (two numbers)" if name in RANGE_FIELDS else "true or false" if name == "enabled" \
                    else "a number"
                raise ConfigError(f"--augment {change!r}: expected {want} for {name}") from None
        return replace(self, **updates)

    @property
    def camera(self) -> bool:
        """Whether any camera transform (scale, vignetting, flare, black level, blur) is on."""
        return self.enabled and any(getattr(self, name) > 0 for name in CAMERA_PROBABILITIES)


#: The camera transforms' probabilities; a run.json written before they existed lacks them, and they are
#: then off (:data:`LEGACY_OFF`), so that such a run resumes as it was trained.
CAMERA_PROBABILITIES = ("p_scale", "p_vignetting", "p_flare", "p_black_level", "p_blur")
LEGACY_OFF = {name: 0.0 for name in CAMERA_PROBABILITIES}
#: The line transforms' settings before issue 23 (the ``line`` preset).
LEGACY_LINE = {"p_exposure": 0.5, "exposure_ratio": (0.5, 1.3)}
#: The ``camera`` preset: what the selection on the training splits' tails chose (docs/robustness.md).
CAMERA_PRESET = {"p_exposure": 0.8, "exposure_ratio": (0.5, 3.0), "p_scale": 0.5, "scale": (0.5, 2.0),
                 "p_black_level": 0.3, "black_level_dn": (0.0, 24.0)}
#: The names :meth:`AugmentConfig.preset` knows.
AUGMENT_PRESETS = ("default", "line", "camera", "none")
#: The fields the camera transforms added (a run.json from before them lacks them all).
CAMERA_FIELDS = CAMERA_PROBABILITIES + ("scale", "scale_centre_px", "vignetting", "flare", "black_level_dn",
                                        "blur_sigma_px")


def augment_identity(augment: dict) -> dict:
    """What decides a training's augmentation in a stored ``augment`` record: the record without the camera
    fields when every camera probability is 0 (absent or 0 in a run.json from before them), so that such
    a run and the same run recorded now compare equal."""
    dropped = CAMERA_FIELDS if all(not augment.get(name) for name in CAMERA_PROBABILITIES) else ()
    return {k: (list(v) if isinstance(v, tuple) else v) for k, v in augment.items() if k not in dropped}


#: The (low, high) fields.
RANGE_FIELDS = ("exposure_ratio", "gain", "offset", "noise_sigma", "scale", "vignetting", "flare",
                "black_level_dn", "blur_sigma_px")


#: Bits of :attr:`AugmentParams.flags`.
FLAG_MIRROR = 1
FLAG_EXPOSURE = 2

def splitmix64(x: np.ndarray) -> np.ndarray:
    """Vectorized splitmix64 (wrapping uint64 arithmetic), as in ``_kernels.c``."""
    with np.errstate(over="ignore"):
        x = x + np.uint64(0x9E3779B97F4A7C15)
        x = (x ^ (x >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
        x = (x ^ (x >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
        return x ^ (x >> np.uint64(31))


def gaussian_noise(noise_seed: int, samples: np.ndarray) -> np.ndarray:
    """Return unit-variance noise ``(len(samples), 143)``, a pure function of the seed and sample indices.

    Each value is an Irwin-Hall draw (the sum of the four 16-bit parts of
    one counter hash of (seed, sample, pixel), centred and scaled: nearly
    Gaussian, bounded at +-3.46). The C kernels compute the very same values,
    so the fused trainer and this numpy reference augment identically.
    """
    samples = np.asarray(samples, dtype=np.uint64)
    with np.errstate(over="ignore"):
        base = splitmix64(np.uint64(noise_seed) ^ splitmix64(samples * np.uint64(0x632BE59BD9B4E019)))
        r = splitmix64(base[:, None] + np.arange(LINE_WIDTH, dtype=np.uint64)[None, :])
    mask = np.uint64(0xFFFF)
    u = ((r & mask).astype(np.float32) + ((r >> np.uint64(16)) & mask).astype(np.float32)
         + ((r >> np.uint64(32)) & mask).astype(np.float32) + (r >> np.uint64(48)).astype(np.float32))
    return (u * np.float32(1.0 / 65536.0) - np.float32(2.0)) * np.float32(1.7320508)


@dataclass
class AugmentParams:
    """The random draws of one batch: what :func:`apply_augment` (or the C kernel) applies.

    Per sample: ``flags`` (FLAG_MIRROR, FLAG_EXPOSURE), ``shift`` (pixels),
    ``ratio`` (exposure), ``gain`` and ``offset`` (identity 1 and 0) and the
    noise ``sigma`` (0 = none); ``noise_seed`` seeds the batch's noise.
    """

    flags: np.ndarray
    shift: np.ndarray
    ratio: np.ndarray
    gain: np.ndarray
    offset: np.ndarray
    sigma: np.ndarray
    noise_seed: int
    _table: np.ndarray | None = None

    def packed(self) -> np.ndarray:
        """Return the ``(B, 6)`` float32 table the C kernel reads."""
        if self._table is None:
            self._table = np.ascontiguousarray(np.stack(
                [self.flags, self.shift, self.ratio, self.gain, self.offset, self.sigma], axis=1).astype(np.float32))
        return self._table

    def rows(self, start: int, stop: int, noise_seed: int) -> "AugmentParams":
        """Return the draws of rows ``start:stop`` (views, packed table included) with another noise seed."""
        table = self.packed()[start:stop]
        return AugmentParams(self.flags[start:stop], self.shift[start:stop], self.ratio[start:stop],
                             self.gain[start:stop], self.offset[start:stop], self.sigma[start:stop],
                             noise_seed, table)


def draw_augment(states: np.ndarray, rng: np.random.Generator,
                 config: AugmentConfig) -> tuple[AugmentParams, np.ndarray]:
    """Draw the augmentation of a batch; return the draws and the states they imply.

    Mirrored LeftTurn and RightTurn lines swap states.
    """
    batch = len(states)
    states = np.asarray(states, dtype=np.int64).copy()
    flags = np.zeros(batch, dtype=np.int64)
    shift = np.zeros(batch, dtype=np.int64)
    ratio = np.ones(batch, dtype=np.float32)
    gain = np.ones(batch, dtype=np.float32)
    offset = np.zeros(batch, dtype=np.float32)
    sigma = np.zeros(batch, dtype=np.float32)
    if not config.enabled:
        return AugmentParams(flags, shift, ratio, gain, offset, sigma, 0), states
    mirror = rng.random(batch) < config.p_mirror
    flags[mirror] |= FLAG_MIRROR
    states[mirror] = np.asarray(MIRROR_INDEX)[states[mirror]]
    if config.max_shift_px:
        shift = rng.integers(-config.max_shift_px, config.max_shift_px + 1, batch)
        shift[rng.random(batch) >= config.p_shift] = 0
    exposure = rng.random(batch) < config.p_exposure
    flags[exposure] |= FLAG_EXPOSURE
    low, high = np.log(config.exposure_ratio)
    ratio[exposure] = np.exp(rng.uniform(low, high, int(exposure.sum())))
    light = rng.random(batch) < config.p_gain
    gain[light] = rng.uniform(*config.gain, int(light.sum()))
    offset[light] = rng.uniform(*config.offset, int(light.sum()))
    noisy = rng.random(batch) < config.p_noise
    sigma[noisy] = rng.uniform(*config.noise_sigma, int(noisy.sum()))
    noise_seed = int(rng.integers(0, 2**63))
    return AugmentParams(flags, shift, ratio, gain, offset, sigma, noise_seed), states


def apply_augment(lines: np.ndarray, params: AugmentParams, sample_base: int = 0) -> np.ndarray:
    """Return the network inputs (float32 in [0, 1]) of uint8 lines under ``params``.

    This is the reference definition; the fused C kernel must agree with it.
    Order: mirror, shift, exposure (through the lookup table), gain and
    offset, noise, clip to 0..255, divide by 255.
    """
    x = lines.astype(np.float32)
    batch = len(x)
    rows = np.arange(batch)[:, None]
    inner = np.arange(INNER_WIDTH)[None, :]
    source = np.clip(inner - params.shift[:, None], 0, INNER_WIDTH - 1)
    mirror = (params.flags & FLAG_MIRROR).astype(bool)
    source = np.where(mirror[:, None], INNER_WIDTH - 1 - source, source)
    x[:, INNER] = x[:, INNER][rows, source]
    exposure = (params.flags & FLAG_EXPOSURE).astype(bool)
    if exposure.any():
        x[exposure] = recorded_from_raw(raw_from_recorded(x[exposure]) * params.ratio[exposure, None])
    x = x * params.gain[:, None] + params.offset[:, None]
    noisy = params.sigma > 0
    if noisy.any():
        index = np.flatnonzero(noisy)
        x[index] += gaussian_noise(params.noise_seed, sample_base + index) * params.sigma[index, None]
    np.clip(x, 0.0, 255.0, out=x)
    x *= np.float32(1.0 / 255.0)
    return x


def _cos4(edge_loss: np.ndarray) -> np.ndarray:
    """Per row, the cos^4 fall-off ``(1 + (x / f)^2)^-2`` whose ends lose ``edge_loss`` (0 = none)."""
    half = (LINE_WIDTH - 1) / 2
    x = (np.arange(LINE_WIDTH, dtype=np.float64) - half) / half
    # (1 + (x/f)^2)^-2 = 1 - loss at x = 1  <=>  1/f^2 = (1 - loss)^-1/2 - 1
    inv_f2 = (1.0 - edge_loss) ** -0.5 - 1.0
    return ((1.0 + inv_f2[:, None] * x[None, :] ** 2) ** -2).astype(np.float32)


def _blur_rows(raw: np.ndarray, sigma: np.ndarray, chunk: int = 4096) -> np.ndarray:
    """Each row convolved with a normalised Gaussian of its own sigma (edges held)."""
    radius = int(np.ceil(3 * sigma.max()))
    offsets = np.arange(-radius, radius + 1, dtype=np.float32)
    taps = np.exp(-0.5 * (offsets[None, :] / sigma[:, None].astype(np.float32)) ** 2)
    taps /= taps.sum(axis=1, keepdims=True)
    padded = np.pad(raw, ((0, 0), (radius, radius)), mode="edge")
    windows = np.lib.stride_tricks.sliding_window_view(padded, 2 * radius + 1, axis=1)
    out = np.empty_like(raw)
    for a in range(0, len(raw), chunk):
        out[a:a + chunk] = np.einsum("npk,nk->np", windows[a:a + chunk], taps[a:a + chunk])
    return out


def camera_augment(lines: np.ndarray, rng: np.random.Generator, config: AugmentConfig) -> np.ndarray:
    """Return uint8 lines ``(N, 143)`` as other cameras would have recorded them (see the module docstring).

    Each transform applies to a line with its probability, with a parameter drawn uniformly in its range
    (the scale factor log-uniformly); lines no transform touched are returned unchanged, bit for bit, and
    with every camera probability 0 neither the lines nor ``rng`` are touched.
    """
    lines = np.asarray(lines, dtype=np.uint8)
    if not config.camera or not len(lines):
        return lines
    n = len(lines)
    draws = {name: rng.random(n) < getattr(config, name) for name in CAMERA_PROBABILITIES}
    log_lo, log_hi = np.log(config.scale)
    factor = np.exp(rng.uniform(log_lo, log_hi, n))
    centre = 71.5 + rng.uniform(-config.scale_centre_px, config.scale_centre_px, n)
    vignetting = rng.uniform(*config.vignetting, n)
    flare = rng.uniform(*config.flare, n)
    black = rng.uniform(*config.black_level_dn, n)
    sigma = rng.uniform(*config.blur_sigma_px, n)
    touched = np.flatnonzero(np.any(np.stack(list(draws.values())), axis=0))
    if not len(touched):
        return lines
    x = lines[touched].astype(np.float32)
    # the table's constant columns are no light: the transforms see their neighbours' values there
    x[:, :2] = x[:, 2:3]
    x[:, -1] = x[:, -2]
    rows = draws["p_scale"][touched]
    if rows.any():
        # pixel i of the new camera sees what pixel c + (i - c) / s of the recorded one saw
        i = np.arange(LINE_WIDTH, dtype=np.float64)[None, :]
        c = centre[touched][rows, None]
        source = np.clip(c + (i - c) / factor[touched][rows, None], 0.0, LINE_WIDTH - 1.0)
        left = np.floor(source).astype(np.int64)
        right = np.minimum(left + 1, LINE_WIDTH - 1)
        t = (source - left).astype(np.float32)
        part = x[rows]
        x[rows] = (np.take_along_axis(part, left, 1) * (1 - t) + np.take_along_axis(part, right, 1) * t)
    raw = raw_from_recorded(x)
    rows = draws["p_blur"][touched]
    if rows.any():
        raw[rows] = _blur_rows(raw[rows], sigma[touched][rows])
    rows = draws["p_vignetting"][touched]
    if rows.any():
        raw[rows] *= _cos4(vignetting[touched][rows])
    rows = draws["p_flare"][touched]
    if rows.any():
        share = flare[touched][rows, None].astype(np.float32)
        raw[rows] = raw[rows] * (1 - share) + share * raw[rows].mean(axis=1, keepdims=True)
    rows = draws["p_black_level"][touched]
    if rows.any():
        raw[rows] += black[touched][rows, None].astype(np.float32)
    recorded = recorded_from_raw(np.clip(np.rint(raw), 0.0, 255.0))
    out = lines.copy()
    out[touched] = np.clip(np.rint(recorded), 0, 255).astype(np.uint8)
    constant = list(LUT_CONSTANT_COLUMNS)
    out[touched[:, None], constant] = lines[touched[:, None], constant]
    return out
