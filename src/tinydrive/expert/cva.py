"""The computer-vision expert (CVA): a streaming, derivative-based line-scan classifier.

The algorithm of the classic NXP Cup line-scan code (HE-Arc 2013, Overdrivr
2014, RIT 2020, Berkeley EECS192; reference/track-camera-expert.md section 6),
vectorized over many streams (one per car):

1. **Flat field.** Divide by a per-pixel gain measured on a uniform white
   surface (p90 of ~200 frames, normalised to mean 1), then smooth (1-2-1).
2. **Edges.** ``d_i = s_{i+1} - s_{i-1}`` in DN; an edge is a local extremum
   (+-2 px) with ``|d| > edge_threshold_dn``. This absolute contrast gate is
   what makes the expert need long exposures: tuned for the ~200 DN images
   of the auto-exposed camera, it loses the weak edges of a 1 ms image, first
   in the vignetted periphery (HE-Arc's "rescale only if max - min > 80").
3. **Dark runs.** A falling edge followed by a rising edge with dark pixels
   (``< dark_level`` of the frame's white, P95) between and white
   (``> white_level``) within ``white_margin_px`` outside both is a marking
   stripe: narrow (5-11 px) or wide (12-22 px).
4. **Per-frame rules, in order.** narrow >= 4: StartSpeedLimit; narrow = 3:
   EndSpeedLimit; wide >= 1 (and narrow <= 1): FinishLine; 1-2 narrow:
   unclear. Otherwise the track boundaries: the leftmost rising edge with no
   track white in the ``boundary_window_px`` to its left is the left boundary,
   the rightmost falling edge with none to its right the right one. Both: Straight; only the right one:
   LeftTurn; only the left one: RightTurn; no edge at all: uniform.
5. **Temporal context.** Uniform is Crossing only soon after Straight (or
   any track state, ``crossing_after_turns``), or
   after Crossing (otherwise the track is lost); unclear and lost frames hold the last
   output; a majority vote over the last ``vote_frames`` decisions (changes
   among Straight and the turns take effect at once); a
   recognised marking stays latched while half its stripes are in view (a latched
   EndSpeedLimit becomes StartSpeedLimit when 4 or more stripes appear).
6. **Steering.** The track centre (mid-boundaries, or one boundary minus
   half the track width in turns) in output pixel indices; NaN when unknown.
   The steering error is ``centre - 71`` (spec section 6).

Published recordings went through a lookup table: pass
``CVAConfig(input="published")`` to invert it first (spec section 0.2).

**Calibrated rules** (off by default, so that the simulated expert and its C
twin in the car's firmware are what they were; ``tinydrive expert calibrate``
switches them on and fits their thresholds on a team's own recordings,
docs/expert.md):

* ``edge_contrast``: an edge must also exceed this fraction of the line's white
  level, so that the gate follows the light (the DN gate is then only a floor
  for dark lines);
* ``bright_floor_lines``: a thin dark line with track white on its inner side
  is a boundary even when the floor beyond is as bright as the track (a
  saturated 2.0 ms image);
* ``min_track_px``: a left and a right boundary closer than this (or crossed)
  cannot both be the track's: the one with less light on its inner side is a
  floor feature (a bright speck, a reflection) and goes; when the pair is a
  speck's rise and fall, the track begins at the next rise after it (or ends
  at the last fall before it);
* ``stripes_inside``: the markings are on the track: a dark run that ends at a
  track boundary (the edge line and the floor beyond it, seen between a bright
  speck and the line) is not a stripe;
* ``stripe_dark_level``: how dark a stripe must get (the finish stripes of the
  published track are grey, not black);
* ``flat_field``: the per-pixel gain, carried by the configuration (JSON) rather
  than measured at start-up.

A configuration (with its flat field) reads from and writes to JSON:
:meth:`CVAConfig.from_json`, :meth:`CVAConfig.to_json`.
"""

from __future__ import annotations

import json
import math
import types
import typing
from dataclasses import asdict, dataclass, fields
from pathlib import Path

import numpy as np

from tinydrive.data.lut import raw_from_recorded
from tinydrive.errors import ConfigError, SimError, printable
from tinydrive.states import LINE_WIDTH, NUM_STATES, STATE_INDEX

CROSSING = STATE_INDEX["Crossing"]
END = STATE_INDEX["EndSpeedLimit"]
FINISH = STATE_INDEX["FinishLine"]
LEFT = STATE_INDEX["LeftTurn"]
RIGHT = STATE_INDEX["RightTurn"]
START = STATE_INDEX["StartSpeedLimit"]
STRAIGHT = STATE_INDEX["Straight"]
#: Per-frame outcomes that are not states.
UNIFORM, UNCLEAR, LOST = -2, -3, -1
_MARKINGS = (START, END, FINISH)
_TRACK = (STRAIGHT, LEFT, RIGHT)


@dataclass(frozen=True)
class CVAConfig:
    """Thresholds of the expert; defaults tuned on the simulator at auto-exposure (target 200 DN).

    Attributes:
        input: ``"raw"`` (sensor values) or ``"published"`` (lines through the
            published lookup table, inverted first).
        first_px, last_px: output columns used (default: 1..142 for raw lines,
            2..140 for published ones, whose columns 0, 1 and 142 are constant).
        edge_threshold_dn: minimum |s[i+1] - s[i-1]| of an edge, in DN.
        dark_level, white_level: fractions of the frame's white level (P95)
            for a stripe's inside and outside (spec section 6: 0.45, 0.65).
        boundary_white_level: what counts as track white when looking for
            the track boundaries; above the brightest floors (0.7 of white).
        boundary_window_px: how far outside a track boundary must be free of
            track white (the edge line is 3.5 px; beyond it lies the floor).
        thin_line_px, thin_line_contrast: a dark line at most this wide is
            also a boundary when the track beside it is brighter, by this
            fraction of white, than what lies beyond it (bright floors).
        white_margin_px: white must lie this close outside a stripe.
        narrow_px, wide_px: stripe width ranges (inclusive).
        vote_frames: length of the majority vote.
        half_width_px: half the track interior in pixels (78 px / 2, spec section 2).
        turn_offset_px: from the one visible (outer) boundary to the centreline
            in a turn; the scan line cuts the curved band obliquely, so this is
            more than half the width (47 px at 0.6 m radius).
        crossing_memory_frames: uniform frames count as Crossing within this
            many frames of the last Straight.
        crossing_max_frames: a crossing is crossed in well under this many
            frames (61 cm at 5 mm per frame is 122); uniform beyond it is lost.
        latch_release_frames: frames without stripes before a latched marking ends.
        end_offset_px: 3 stripes further than this from the track centre are
            not an EndSpeedLimit (they are part of a StartSpeedLimit).
        end_clean_white: EndSpeedLimit leaves about 18 px of clean white
            between its stripes and each track boundary; 3 stripes with less
            than this fraction of white on both sides are a StartSpeedLimit
            whose outer stripes merged into the edge lines.
        min_white_dn: below this white level the frame is too dark to read (lost).
        edge_contrast: an edge must also exceed this fraction of the line's
            white level (0: the DN gate alone).
        bright_floor_lines: a thin dark line (``<= thin_line_px``) with track
            white just inside it is a boundary whatever lies beyond.
        min_track_px: boundaries closer than this are inconsistent: the one
            with less light on its inner side is dropped, the other moved past a
            speck (0: boundaries as found).
        stripes_inside: a dark run ending at a track boundary is not a stripe.
        stripe_dark_level: a stripe's darkest pixel must be below this fraction
            of white (None: ``dark_level``).
        crossing_after_turns: uniform frames soon after any track state (not
            only Straight) are Crossing: a crossing entered slightly off-axis
            shows one edge line (a turn) just before it.
        flat_field: the per-pixel gain over ``first_px..last_px`` (None: ones,
            until :meth:`CVA.calibrate` measures one).
    """

    input: str = "raw"
    first_px: int | None = None
    last_px: int | None = None
    edge_threshold_dn: float = 50.0
    dark_level: float = 0.45
    white_level: float = 0.65
    boundary_white_level: float = 0.80
    boundary_window_px: int = 10
    thin_line_px: int = 6
    thin_line_contrast: float = 0.05
    white_margin_px: int = 4
    narrow_px: tuple[int, int] = (5, 11)
    wide_px: tuple[int, int] = (12, 22)
    vote_frames: int = 3
    half_width_px: float = 39.0
    turn_offset_px: float = 47.0
    crossing_memory_frames: int = 100
    crossing_max_frames: int = 300
    latch_release_frames: int = 1
    end_offset_px: float = 8.0
    end_clean_white: float = 0.6
    min_white_dn: float = 20.0
    edge_contrast: float = 0.0
    bright_floor_lines: bool = False
    min_track_px: int = 0
    stripes_inside: bool = False
    stripe_dark_level: float | None = None
    crossing_after_turns: bool = False
    flat_field: tuple[float, ...] | None = None

    def __post_init__(self) -> None:
        if self.input not in ("raw", "published"):
            raise ConfigError(f"CVAConfig.input = {self.input!r}: expected 'raw' or 'published'")
        # raw lines: every sensor pixel (1..142); published lines: 2..140, as
        # columns 0, 1 and 142 are constants there (spec section 0.2, 6)
        if self.first_px is None:
            object.__setattr__(self, "first_px", 1 if self.input == "raw" else 2)
        if self.last_px is None:
            object.__setattr__(self, "last_px", LINE_WIDTH - 1 if self.input == "raw" else LINE_WIDTH - 3)
        if not 0 <= self.first_px < self.last_px < LINE_WIDTH:
            raise ConfigError(f"CVAConfig.first_px/last_px = {self.first_px}/{self.last_px}: expected "
                              f"0 <= first < last < {LINE_WIDTH}")
        if not 0 < self.dark_level < self.white_level <= self.boundary_white_level <= 1.5:
            raise ConfigError(f"CVAConfig.dark_level/white_level/boundary_white_level = {self.dark_level}/"
                              f"{self.white_level}/{self.boundary_white_level}: expected 0 < dark < white <= "
                              f"boundary_white <= 1.5")
        if not (isinstance(self.vote_frames, int) and self.vote_frames >= 1):
            raise ConfigError(f"CVAConfig.vote_frames = {self.vote_frames!r}: expected an integer >= 1")
        if self.edge_threshold_dn <= 0:
            raise ConfigError(f"CVAConfig.edge_threshold_dn = {self.edge_threshold_dn!r}: expected > 0")
        if not 0 <= self.edge_contrast < 1:
            raise ConfigError(f"CVAConfig.edge_contrast = {self.edge_contrast!r}: expected 0 <= value < 1")
        if self.min_track_px < 0:
            raise ConfigError(f"CVAConfig.min_track_px = {self.min_track_px!r}: expected >= 0")
        if self.stripe_dark_level is not None and not 0 < self.stripe_dark_level <= 1.5:
            raise ConfigError(f"CVAConfig.stripe_dark_level = {self.stripe_dark_level!r}: expected None or "
                              f"0 < value <= 1.5")
        for name in ("narrow_px", "wide_px"):
            lo, hi = getattr(self, name)
            if not 1 <= lo <= hi:
                raise ConfigError(f"CVAConfig.{name} = {(lo, hi)!r}: expected 1 <= low <= high")
        if self.flat_field is not None:
            object.__setattr__(self, "flat_field", tuple(float(g) for g in self.flat_field))
            width = self.last_px - self.first_px + 1
            if len(self.flat_field) != width:
                raise ConfigError(f"CVAConfig.flat_field has {len(self.flat_field)} values: expected {width} "
                                  f"(first_px..last_px = {self.first_px}..{self.last_px})")
            if not all(math.isfinite(g) and g > 0 for g in self.flat_field):
                raise ConfigError("CVAConfig.flat_field: expected finite values > 0")

    @property
    def width_px(self) -> int:
        """Pixels the expert reads (``first_px..last_px``)."""
        return self.last_px - self.first_px + 1

    # ------------------------------------------------------------------ JSON

    def to_json(self) -> dict:
        """Every field as JSON values (tuples as lists), readable back by :meth:`from_json`."""
        return {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(self).items()}

    @classmethod
    def from_json(cls, source: dict | str | Path, name: str | None = None) -> "CVAConfig":
        """A configuration from a JSON object or file: a bare configuration (:meth:`to_json`) or a calibration
        file (``tinydrive expert calibrate``), whose ``"cva"`` object is the configuration. Fields left out take
        their defaults.

        Raises:
            ConfigError: the file is missing or not JSON, a field is unknown or of the wrong type, or a value is
                out of range; the message names the file and the field.
        """
        where = name or "CVA configuration"
        if isinstance(source, (str, Path)):
            from tinydrive.storage import os_reason
            from tinydrive.validate import parse_json

            where = printable(str(source))
            try:
                text = Path(source).read_bytes()
            except FileNotFoundError:
                raise ConfigError(f"{where}: no such calibration file") from None
            except OSError as e:
                raise ConfigError(f"{where}: cannot be read ({os_reason(e)})") from None
            source = parse_json(text, where, ConfigError)
        prefix = ""
        if isinstance(source, dict) and "cva" in source:
            fmt = source.get("format")
            if fmt != CALIBRATION_FORMAT:
                raise ConfigError(f"{where}: field 'format' = {fmt!r}: expected {CALIBRATION_FORMAT!r}")
            version = source.get("version")
            if version != CALIBRATION_VERSION:
                raise ConfigError(f"{where}: field 'version' = {version!r}: expected {CALIBRATION_VERSION}")
            source, prefix = source["cva"], "cva."
        if not isinstance(source, dict):
            raise ConfigError(f"{where}: expected a JSON object of CVAConfig fields, got {type(source).__name__}")
        known = {f.name: f for f in fields(cls)}
        hints = typing.get_type_hints(cls)
        values = {}
        for key, value in source.items():
            if key not in known:
                raise ConfigError(f"{where}: field '{prefix}{key}' is not a CVAConfig field (expected one of "
                                  f"{', '.join(known)})")
            try:
                values[key] = _from_json_value(hints[key], value)
            except (TypeError, ValueError) as e:
                raise ConfigError(f"{where}: field '{prefix}{key}' = {_short(value)}: {e}") from None
        try:
            return cls(**values)
        except ConfigError as e:
            raise ConfigError(f"{where}: {e}") from None


#: The ``format`` and ``version`` of a calibration file (``tinydrive expert calibrate``).
CALIBRATION_FORMAT = "tinydrive-cva-calibration"
CALIBRATION_VERSION = 1


def _short(value) -> str:
    text = json.dumps(value)
    return text if len(text) <= 60 else text[:57] + "..."


def _from_json_value(hint, value):
    """``value`` (from JSON) as the type ``hint`` of a CVAConfig field; TypeError says what was expected."""
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        (hint,) = [a for a in args if a is not type(None)]
        return _from_json_value(hint, value)
    if hint is bool:
        if not isinstance(value, bool):
            raise TypeError("expected true or false")
        return value
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise TypeError("expected an integer")
        return value
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise TypeError("expected a number")
        return float(value)
    if hint is str:
        if not isinstance(value, str):
            raise TypeError("expected a string")
        return value
    if origin is tuple:
        if not isinstance(value, list):
            raise TypeError("expected a list")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_from_json_value(args[0], v) for v in value)
        if len(value) != len(args):
            raise TypeError(f"expected a list of {len(args)}")
        return tuple(_from_json_value(a, v) for a, v in zip(args, value))
    raise TypeError(f"unsupported field type {hint}")  # pragma: no cover - every field's type is handled above


@dataclass
class FrameAnalysis:
    """What the per-frame stage found in a batch of lines (arrays of length N)."""

    decision: np.ndarray  # state index, or UNIFORM / UNCLEAR / LOST
    centre_px: np.ndarray  # track centre in output pixels, NaN if unknown
    narrow: np.ndarray
    wide: np.ndarray
    white_dn: np.ndarray
    left_px: np.ndarray  # the left boundary (a rise, in the expert's pixels from first_px), -1 if none
    right_px: np.ndarray  # the right boundary (a fall), -1 if none


def _shift(a: np.ndarray, k: int, fill) -> np.ndarray:
    """``out[:, i] = a[:, i - k]`` (k > 0 shifts right), filled at the ends."""
    out = np.full_like(a, fill)
    if k > 0:
        out[:, k:] = a[:, :-k]
    elif k < 0:
        out[:, :k] = a[:, -k:]
    else:
        out[:] = a
    return out


class CVA:
    """Streaming expert for ``streams`` cars at once: ``reset()``, then ``update(lines)`` every frame.

    Example::

        cva = CVA(streams=1)
        cva.calibrate(white_lines)           # (frames, 143) on a uniform white surface
        state, centre = cva.update(line)     # one line (143,) -> int, float
    """

    def __init__(self, streams: int = 1, config: CVAConfig | None = None):
        if not (isinstance(streams, (int, np.integer)) and streams >= 1):
            raise ConfigError(f"streams = {streams!r}: expected an integer >= 1")
        self.config = config or CVAConfig()
        self.streams = int(streams)
        width = self.config.width_px
        gain = np.ones(width) if self.config.flat_field is None else np.asarray(self.config.flat_field)
        self.gain = np.broadcast_to(gain.astype(np.float32), (self.streams, width)).copy()
        self.reset()

    # ------------------------------------------------------------------ set-up

    def calibrate(self, white_lines: np.ndarray) -> None:
        """Measure the flat field from lines of a uniform white surface.

        ``white_lines``: ``(frames, 143)`` for every stream alike, or
        ``(frames, streams, 143)`` per stream. The gain is the per-pixel p90,
        normalised to mean 1 (it corrects shape, not level: thresholds stay in DN).

        Raises:
            SimError: wrong shape, or a white level too dark to calibrate on.
        """
        lines = np.asarray(white_lines)
        if lines.ndim == 2:
            lines = lines[:, None, :]
        if lines.ndim != 3 or lines.shape[2] != LINE_WIDTH or lines.shape[1] not in (1, self.streams):
            raise SimError(f"calibration lines have shape {np.asarray(white_lines).shape}: expected "
                           f"(frames, {LINE_WIDTH}) or (frames, {self.streams}, {LINE_WIDTH})")
        x = self._inner(lines.reshape(-1, LINE_WIDTH)).reshape(lines.shape[0], lines.shape[1], -1)
        p90 = np.percentile(x, 90, axis=0)
        mean = p90.mean(axis=1, keepdims=True)
        if np.any(mean < self.config.min_white_dn):
            raise SimError(f"calibration lines are too dark (mean white {float(mean.min()):.1f} DN < "
                           f"{self.config.min_white_dn} DN): use a white surface and a longer exposure")
        gain = np.clip(p90 / mean, 0.05, None).astype(np.float32)
        self.gain = np.broadcast_to(gain, (self.streams, gain.shape[1])).copy()

    def reset(self) -> None:
        """Forget the stream history (start of a new recording)."""
        n, v = self.streams, self.config.vote_frames
        self.history = np.full((n, v), LOST, dtype=np.int64)
        self.output = np.full(n, LOST, dtype=np.int64)
        self.latched = np.full(n, LOST, dtype=np.int64)
        self.latch_missing = np.zeros(n, dtype=np.int64)
        self.centre_px = np.full(n, np.nan)
        self.since_straight = np.zeros(n, dtype=np.int64)
        self.crossing_frames = np.zeros(n, dtype=np.int64)

    # ------------------------------------------------------------------ per frame

    def _inner(self, lines: np.ndarray) -> np.ndarray:
        c = self.config
        x = lines[:, c.first_px:c.last_px + 1]
        return raw_from_recorded(x) if c.input == "published" else x.astype(np.float32)

    def profile(self, lines: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Steps 1-2 on lines (N, 143): the flat-fielded, smoothed line ``s`` (N, width) in DN, its white level
        (P95, N) and the derivative ``d_i = s_{i+1} - s_{i-1}`` (0 at both ends), all float32."""
        x = self._inner(lines) / self.gain[: lines.shape[0]]
        s = x.copy()
        s[:, 1:-1] = 0.25 * x[:, :-2] + 0.5 * x[:, 1:-1] + 0.25 * x[:, 2:]
        width = s.shape[1]
        k95 = int(round(0.95 * (width - 1)))
        white_dn = np.partition(s, k95, axis=1)[:, k95]
        d = np.zeros_like(s)
        d[:, 1:-1] = s[:, 2:] - s[:, :-2]
        return s, white_dn, d

    def analyse(self, lines: np.ndarray) -> FrameAnalysis:
        """The per-frame stage (steps 1-4 of the module docstring) on lines (N, 143), no history."""
        c = self.config
        s, white_dn, d = self.profile(lines)
        n, width = s.shape
        level = s / np.maximum(white_dn, 1.0)[:, None]
        # the DN gate, or (calibrated) a fraction of the line's white if that is more: float32 as the C
        t = np.maximum(np.float32(c.edge_threshold_dn), np.float32(c.edge_contrast) * white_dn)[:, None]
        peak = np.maximum.reduce([_shift(d, k, -np.inf) for k in (-2, -1, 1, 2)])
        trough = np.minimum.reduce([_shift(d, k, np.inf) for k in (-2, -1, 1, 2)])
        rise = (d > t) & (d > _shift(d, 1, -np.inf)) & (d >= peak)
        fall = (d < -t) & (d < _shift(d, 1, np.inf)) & (d <= trough)
        white = level > c.white_level
        track_white = level > c.boundary_white_level
        dark = level < c.dark_level
        dark_cum = np.concatenate([np.zeros((n, 1), np.int64), np.cumsum(dark, axis=1)], axis=1)
        stripe_dark = dark if c.stripe_dark_level is None else level < c.stripe_dark_level
        stripe_dark_cum = np.concatenate([np.zeros((n, 1), np.int64), np.cumsum(stripe_dark, axis=1)], axis=1)
        rows_n = np.arange(n)

        # track boundaries
        has_rise, has_fall = rise.any(axis=1), fall.any(axis=1)
        # the boundary is the edge line's inner side: no track white in the
        # window just outside it (the black line, then floor or whatever lies
        # beyond: the published Straight frames show bright floor far out)
        win = c.boundary_window_px
        white_cum = np.concatenate([np.zeros((n, 1), np.int64), np.cumsum(track_white, axis=1)], axis=1)
        rise_pos = np.nonzero(rise)
        fall_pos = np.nonzero(fall)
        lo = np.clip(rise_pos[1] - 2 - win, 0, width)
        hi = np.clip(rise_pos[1] - 1, 0, width)
        # ... and the black line itself in view (not only its blur at the border)
        lo_d = np.clip(rise_pos[1] - 6, 0, width)
        ok_rise = ((white_cum[rise_pos[0], hi] - white_cum[rise_pos[0], lo] == 0)
                   & (dark_cum[rise_pos[0], hi + 1] - dark_cum[rise_pos[0], lo_d] > 0))
        lo = np.clip(fall_pos[1] + 2, 0, width)
        hi = np.clip(fall_pos[1] + 3 + win, 0, width)
        hi_d = np.clip(fall_pos[1] + 6, 0, width)
        ok_fall = ((white_cum[fall_pos[0], hi] - white_cum[fall_pos[0], lo] == 0)
                   & (dark_cum[fall_pos[0], hi_d] - dark_cum[fall_pos[0], fall_pos[1]] > 0))
        # or a thin dark line (an edge line, <= thin_line_px wide) with the track
        # brighter on its inner side than the floor on its outer side: a floor
        # nearly as bright as the track (Dset-2.0's, whose white is clipped) is
        # not dark, but it is darker than the track
        t_px = c.thin_line_px
        fall_cum = np.concatenate([np.zeros((n, 1), np.int64), np.cumsum(fall, axis=1)], axis=1)
        rise_cum = np.concatenate([np.zeros((n, 1), np.int64), np.cumsum(rise, axis=1)], axis=1)
        level_cum = np.concatenate([np.zeros((n, 1)), np.cumsum(level, axis=1)], axis=1)

        def mean_level(rows, lo, hi):
            lo, hi = np.clip(lo, 0, width), np.clip(hi, 0, width)
            return np.where(hi > lo, (level_cum[rows, hi] - level_cum[rows, lo]) / np.maximum(hi - lo, 1), np.nan)

        q, r = rise_pos
        thin = fall_cum[q, r] - fall_cum[q, np.clip(r - t_px, 0, width)] > 0
        brighter = mean_level(q, r + 2, r + 10) > mean_level(q, r - t_px - 9, r - t_px - 1) + c.thin_line_contrast
        if c.bright_floor_lines:
            # (calibrated) or track white just inside it, whatever lies beyond: a
            # saturated floor is as bright as the track, the black line is the boundary
            brighter |= mean_level(q, r + 1, r + 4) > c.boundary_white_level
        ok_rise |= thin & brighter
        q, f = fall_pos
        thin = rise_cum[q, np.clip(f + t_px + 1, 0, width)] - rise_cum[q, f + 1] > 0
        brighter = mean_level(q, f - 9, f - 1) > mean_level(q, f + t_px + 2, f + t_px + 10) + c.thin_line_contrast
        if c.bright_floor_lines:
            brighter |= mean_level(q, f - 3, f) > c.boundary_white_level
        ok_fall |= thin & brighter
        left_rise = np.full(n, width, dtype=np.int64)
        np.minimum.at(left_rise, rise_pos[0][ok_rise], rise_pos[1][ok_rise])
        right_fall = np.full(n, -1, dtype=np.int64)
        np.maximum.at(right_fall, fall_pos[0][ok_fall], fall_pos[1][ok_fall])
        left_ok = left_rise < width
        right_ok = right_fall >= 0
        if c.min_track_px > 0:
            # (calibrated) the track lies between its boundaries and is wide: a pair
            # closer than min_track_px (or crossed) holds a floor feature (a bright
            # speck, a reflection); the one with less light on its inner side goes.
            # A speck's rise and fall (rise first): the track begins after the speck,
            # at the next rise (or ends before it, at the last fall), if there is one
            clash = left_ok & right_ok & (left_rise + c.min_track_px > right_fall)
            inner_left = level_cum[rows_n, width] - level_cum[rows_n, np.clip(left_rise, 0, width)]
            inner_right = level_cum[rows_n, np.clip(right_fall + 1, 0, width)]
            drop_left = clash & (inner_left < inner_right)
            drop_right = clash & ~drop_left
            speck = clash & (left_rise < right_fall)
            q, r = rise_pos[0][ok_rise], rise_pos[1][ok_rise]
            after = np.full(n, width, dtype=np.int64)  # the first candidate rise after the dropped fall
            later = r > right_fall[q]
            np.minimum.at(after, q[later], r[later])
            q, f = fall_pos[0][ok_fall], fall_pos[1][ok_fall]
            before = np.full(n, -1, dtype=np.int64)  # the last candidate fall before the dropped rise
            earlier = f < left_rise[q]
            np.maximum.at(before, q[earlier], f[earlier])
            left_rise = np.where(drop_left, width, np.where(drop_right & speck & (after < width), after, left_rise))
            right_fall = np.where(drop_right, -1, np.where(drop_left & speck & (before >= 0), before, right_fall))
            left_ok = left_rise < width
            right_ok = right_fall >= 0

        # marking stripes: consecutive fall -> rise pairs with dark inside, white outside
        rows, cols = np.nonzero(rise | fall)
        is_rise = rise[rows, cols]
        narrow = np.zeros(n, dtype=np.int64)
        wide = np.zeros(n, dtype=np.int64)
        stripe_lo = np.full(n, width, dtype=np.int64)
        stripe_hi = np.full(n, -1, dtype=np.int64)
        if rows.size > 1:
            a, b = cols[:-1], cols[1:]
            pair = (rows[:-1] == rows[1:]) & ~is_rise[:-1] & is_rise[1:]
            m = c.white_margin_px
            white_left = np.zeros_like(white)
            white_right = np.zeros_like(white)
            for k in range(1, m + 1):
                white_left |= _shift(white, k, False)  # white within m px to the left of i
                white_right |= _shift(white, -k, False)
            r = rows[:-1]
            ok = (pair & white_left[r, a] & white_right[r, b]
                  & (stripe_dark_cum[r, b + 1] - stripe_dark_cum[r, a] > 0))
            if c.stripes_inside:
                # (calibrated) the markings are on the track: a dark run that ends at the
                # track's boundary is its edge line and the floor beyond (seen between a
                # bright speck and the line), not a stripe
                ok &= ~(left_ok[r] & (b == left_rise[r])) & ~(right_ok[r] & (a == right_fall[r]))
            w = b - a
            is_narrow = ok & (w >= c.narrow_px[0]) & (w <= c.narrow_px[1])
            is_wide = ok & (w >= c.wide_px[0]) & (w <= c.wide_px[1])
            narrow = np.bincount(r[is_narrow], minlength=n)
            wide = np.bincount(r[is_wide], minlength=n)
            stripe = is_narrow | is_wide
            np.minimum.at(stripe_lo, r[stripe], a[stripe])
            np.maximum.at(stripe_hi, r[stripe], b[stripe])

        decision = np.full(n, LOST, dtype=np.int64)
        decision[left_ok & right_ok] = STRAIGHT
        decision[~left_ok & right_ok] = LEFT
        decision[left_ok & ~right_ok] = RIGHT
        uniform = ~has_rise & ~has_fall & (white_dn >= c.min_white_dn)
        decision[uniform] = UNIFORM
        decision[(narrow >= 1) & (narrow <= 2) & (wide == 0)] = UNCLEAR
        decision[(wide >= 1) & (narrow <= 1)] = FINISH
        decision[narrow == 3] = END
        # EndSpeedLimit's 3 stripes are centred on the track (spec: offset -1..0 px);
        # 3 stripes off-centre are the first or last of a StartSpeedLimit's 5
        both = left_ok & right_ok
        offset = (stripe_lo + stripe_hi) / 2 - (left_rise + right_fall) / 2
        decision[(narrow == 3) & both & (np.abs(offset) > c.end_offset_px)] = UNCLEAR
        # StartSpeedLimit nearly fills the interior: with its outer stripes merged
        # into the edge lines its inner 3 look like EndSpeedLimit's, but the white
        # between them and the boundaries is broken by the merged stripes, where
        # EndSpeedLimit leaves ~18 px of clean white on each side
        lo_l, hi_l = np.clip(left_rise, 0, width), np.clip(stripe_lo, 0, width)
        lo_r, hi_r = np.clip(stripe_hi + 1, 0, width), np.clip(right_fall + 1, 0, width)
        clean_l = (white_cum[rows_n, hi_l] - white_cum[rows_n, lo_l]) / np.maximum(hi_l - lo_l, 1)
        clean_r = (white_cum[rows_n, hi_r] - white_cum[rows_n, lo_r]) / np.maximum(hi_r - lo_r, 1)
        broken = (np.maximum(clean_l, clean_r) < c.end_clean_white) & (stripe_hi >= 0)
        decision[(narrow == 3) & both & broken] = START
        decision[narrow >= 4] = START
        decision[white_dn < c.min_white_dn] = LOST

        first = c.first_px
        centre = np.full(n, np.nan)
        centre[both] = (left_rise[both] + right_fall[both]) / 2 + first
        only_r = ~left_ok & right_ok
        centre[only_r] = right_fall[only_r] - c.turn_offset_px + first
        only_l = left_ok & ~right_ok
        centre[only_l] = left_rise[only_l] + c.turn_offset_px + first
        marked = np.isin(decision, _MARKINGS) & ~both & (stripe_hi >= 0)
        centre[marked] = (stripe_lo[marked] + stripe_hi[marked]) / 2 + first
        return FrameAnalysis(decision=decision, centre_px=centre, narrow=narrow, wide=wide, white_dn=white_dn,
                             left_px=np.where(left_ok, left_rise, -1), right_px=right_fall)

    # ------------------------------------------------------------------ streaming

    def update(self, lines: np.ndarray):
        """Feed the next frame of every stream; return ``(states, centres)``.

        ``lines``: ``(streams, 143)`` (or ``(143,)`` when ``streams == 1``,
        then scalars are returned). States are indices of
        :data:`tinydrive.states.STATES`; before the first readable frame the
        expert says Straight. Centres are output pixel positions, NaN when the
        expert does not see the track.

        Raises:
            SimError: lines of the wrong shape.
        """
        lines = np.asarray(lines)
        single = lines.ndim == 1
        if single:
            lines = lines[None, :]
        if lines.shape != (self.streams, LINE_WIDTH):
            raise SimError(f"lines have shape {lines.shape}: expected ({self.streams}, {LINE_WIDTH})"
                           + (" or (143,)" if self.streams == 1 else ""))
        return self.step(self.analyse(lines), single=single)

    def step(self, fa: FrameAnalysis, single: bool = False):
        """The temporal stage (step 5 of the module docstring) on the per-frame analysis of every stream's next
        frame (:meth:`analyse` of ``(streams, 143)`` lines); returns what :meth:`update` returns."""
        dec = fa.decision.copy()
        prev = self.output
        on_track = np.isin(prev, _TRACK) if self.config.crossing_after_turns else prev == STRAIGHT
        self.since_straight = np.where(on_track, 0, self.since_straight + 1)
        self.crossing_frames = np.where(prev == CROSSING, self.crossing_frames + 1, 0)
        crossing_ok = ((self.since_straight <= self.config.crossing_memory_frames) | (prev == CROSSING)
                       | (prev == LOST)) & (self.crossing_frames < self.config.crossing_max_frames)
        dec = np.where(dec == UNIFORM, np.where(crossing_ok, CROSSING, LOST), dec)
        dec = np.where(dec == UNCLEAR, LOST, dec)
        self.history = np.roll(self.history, -1, axis=1)
        self.history[:, -1] = dec
        voted = _majority(self.history)
        # between Straight and the turns the boundaries alone decide, frame by
        # frame: they do not flicker, and a vote would only add lag
        direct = np.isin(dec, _TRACK) & np.isin(prev, _TRACK)
        voted = np.where(direct, dec, voted)
        out = np.where(voted == LOST, prev, voted)
        # a crossing that goes on too long is not one: the track is lost
        out = np.where((out == CROSSING) & (self.crossing_frames >= self.config.crossing_max_frames), LOST, out)
        # latch: a marking stays until its stripes have been out of view for a few frames
        # ... while at least half of its stripes are in view (3 of 5, 2 of 3, 1 of 2)
        stripes = np.where(self.latched == FINISH, fa.wide >= 1,
                           np.where(self.latched == START, fa.narrow >= 3, fa.narrow >= 2))
        self.latch_missing = np.where(stripes, 0, self.latch_missing + 1)
        holding = np.isin(self.latched, _MARKINGS) & (self.latch_missing < self.config.latch_release_frames)
        new_marking = np.isin(out, _MARKINGS)
        # a latched EndSpeedLimit seen at the start of a StartSpeedLimit (3 of its
        # 5 stripes in view) gives way when the per-frame stage sees >= 4 stripes
        upgrade = holding & (self.latched == END) & (fa.decision == START)
        out = np.where(upgrade, START, out)
        new_marking = new_marking | upgrade
        out = np.where(holding & ~new_marking, self.latched, out)
        self.latched = np.where(new_marking, out, np.where(holding, self.latched, LOST))
        self.latch_missing = np.where(new_marking, 0, self.latch_missing)
        self.output = out
        self.centre_px = fa.centre_px
        states = np.where(out == LOST, STRAIGHT, out)
        if single:
            return int(states[0]), float(fa.centre_px[0])
        return states, fa.centre_px.copy()


def run_streams(config: CVAConfig, gain: np.ndarray, streams: list[np.ndarray]) -> list[np.ndarray]:
    """The states the expert gives on each of ``streams`` (each ``(frames, 143)``, one recording), all from their
    start, with the flat field ``gain`` (``(width,)``, as :meth:`CVA.calibrate` measures it).

    The same as feeding each stream to its own :class:`CVA` frame by frame (:meth:`CVA.update`), faster: the
    per-frame stage runs on every frame at once, the temporal stage on the streams in lockstep.
    """
    streams = [np.asarray(s) for s in streams if len(s)]
    if not streams:
        return []
    lengths = [len(s) for s in streams]
    one = CVA(1, config)
    one.gain = np.asarray(gain, dtype=np.float32).reshape(1, -1)
    fa = one.analyse(np.concatenate(streams))
    starts = np.concatenate([[0], np.cumsum(lengths)[:-1]])
    cva = CVA(len(streams), config)
    out = np.zeros((len(streams), max(lengths)), dtype=np.int64)
    lengths = np.asarray(lengths)
    for t in range(max(lengths)):
        rows = starts + np.minimum(t, lengths - 1)  # a stream that has ended repeats its last frame
        frame = FrameAnalysis(**{k: getattr(fa, k)[rows] for k in fa.__dataclass_fields__})
        out[:, t] = cva.step(frame)[0]
    return [out[i, :n] for i, n in enumerate(lengths)]


def _majority(history: np.ndarray) -> np.ndarray:
    """Most frequent state per row, ignoring LOST; ties go to the most recent; all LOST gives LOST."""
    n, v = history.shape
    counts = np.zeros((n, NUM_STATES), dtype=np.int64)
    for j in range(v):
        h = history[:, j]
        ok = h >= 0
        # later frames weigh a little more, so that ties go to the most recent
        np.add.at(counts, (np.flatnonzero(ok), h[ok]), v + 1 + j)
    best = counts.argmax(axis=1)
    return np.where(counts.max(axis=1) > 0, best, LOST)

