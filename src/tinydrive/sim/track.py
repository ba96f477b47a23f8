"""Circuits built from track pieces, their floor map, and where a point lies on them.

A circuit is a chain of pieces laid end to end from a start pose, NXP Cup
style (reference/track-camera-expert.md section 1-2): a white surface of
width ``track_width_m`` (61 cm, 24") bounded by black edge lines of
``line_width_m`` (2.54 cm, 1") on a grey floor. Piece types:

============================  ======================================  ==================
type                          fields                                  state it shows
============================  ======================================  ==================
``straight``                  ``length_m``                            Straight
``left_arc`` / ``right_arc``  ``radius_m`` (centreline), ``angle_deg``  LeftTurn / RightTurn
``crossing``                  ``length_m`` (default: track width)     Crossing
``start_speed_limit``         ``length_m`` (default 0.5)              StartSpeedLimit
``end_speed_limit``           ``length_m`` (default 0.5)              EndSpeedLimit
``finish_line``               ``length_m`` (default 0.5)              FinishLine
============================  ======================================  ==================

The markings are lengthwise black stripes over the whole piece, as measured
on the published recordings (spec section 2): StartSpeedLimit 5 stripes of
5.8 cm with 6 cm gaps, EndSpeedLimit 3 of 5.8 cm with 6.5 cm gaps,
FinishLine 2 of 11 cm with a 10 cm gap, all centred. A crossing is a white
square without edge lines; a figure-eight passes it twice, at right angles.

Every piece may also say where it starts (``at: {x_m, y_m, heading_deg}``);
a piece that does not start where the previous one ended is a gap error.
The chain must close on the start pose, and pieces may not overlap (except two
crossing pieces on the same square at right angles).

A circuit file (YAML or JSON)::

    name: my-track
    track_width_m: 0.61       # optional, these are the defaults
    line_width_m: 0.0254
    start: {x_m: 0, y_m: 0, heading_deg: 0}
    pieces:
      - {type: straight, length_m: 1.0}
      - {type: left_arc, radius_m: 0.7, angle_deg: 180}
      ...
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import cached_property
from importlib import resources
from pathlib import Path
from typing import Any, Iterator

import numpy as np

from tinydrive.errors import TrackError
from tinydrive.states import STATE_INDEX
from tinydrive.storage import read_document

#: Material codes of the floor map.
FLOOR, WHITE, BLACK = 0, 1, 2

#: Piece type -> state shown while the scan line is on it.
PIECE_STATES: dict[str, str] = {
    "straight": "Straight",
    "left_arc": "LeftTurn",
    "right_arc": "RightTurn",
    "crossing": "Crossing",
    "start_speed_limit": "StartSpeedLimit",
    "end_speed_limit": "EndSpeedLimit",
    "finish_line": "FinishLine",
}

#: Lengthwise stripes of the marking pieces: (stripe width m, gap m, count),
#: reconstructed from the published frames at 0.72 cm/px (spec section 2:
#: Start 5 x 8 px (IQR 7-9) with 8-9 px gaps, spanning 72 px of the 78 px
#: interior, so that an outer stripe often merges with an edge line; End
#: 3 x 8 px with 8-10 px gaps; Finish 2 x 15 px with a 12-16 px gap).
#: Re-measured on the training splits: Start stripes 8 px, gaps 8-9 px,
#: span 72-74 px (Dset-1.5 / Dset-2.0).
STRIPES: dict[str, tuple[float, float, int]] = {
    "start_speed_limit": (0.058, 0.060, 5),
    "end_speed_limit": (0.058, 0.065, 3),
    "finish_line": (0.11, 0.10, 2),
}

#: Codes of the marking types in :attr:`Circuit.stripe_map` (high nibble).
MARKING_CODES: dict[str, int] = {"start_speed_limit": 1, "end_speed_limit": 2, "finish_line": 3}

_FIELDS: dict[str, dict[str, Any]] = {
    "straight": {"length_m": None},
    "left_arc": {"radius_m": None, "angle_deg": None},
    "right_arc": {"radius_m": None, "angle_deg": None},
    "crossing": {"length_m": "width"},
    "start_speed_limit": {"length_m": 0.5},
    "end_speed_limit": {"length_m": 0.5},
    "finish_line": {"length_m": 0.5},
}
_COMMON_FIELDS = {"type", "at"}
_MAX_LENGTH_M = 50.0
#: A circuit of more pieces than this is not a track one drives (an NXP Cup track has a few dozen).
MAX_PIECES = 1000
#: The floor map is rasterised at ``resolution_m`` (2.5 mm: 400 cells per metre, 6 bytes per cell);
#: a side longer than this (8,000 cells, ~0.4 GB for the map) is refused before it is drawn.
MAX_MAP_SIDE_M = 20.0
#: A circuit file is a few kilobytes; anything larger is not one.
MAX_CIRCUIT_FILE_BYTES = 1 << 20
_CLOSE_POSITION_M = 0.01
_CLOSE_HEADING_DEG = 1.0


def stripe_intervals(piece_type: str) -> list[tuple[float, float]]:
    """Return the lateral intervals (left-positive metres from the centreline) of a marking's stripes."""
    if piece_type not in STRIPES:
        return []
    width, gap, count = STRIPES[piece_type]
    span = count * width + (count - 1) * gap
    left = -span / 2
    return [(left + k * (width + gap), left + k * (width + gap) + width) for k in range(count)]


@dataclass(frozen=True)
class Pose:
    """A position in metres and a heading in radians (counter-clockwise from +x)."""

    x_m: float
    y_m: float
    heading_rad: float


@dataclass(frozen=True)
class Piece:
    """One piece of the chain: where it starts, how long it is and how it bends.

    ``curvature`` is signed, positive to the left (1 / centreline radius);
    ``length_m`` is measured along the centreline.
    """

    index: int
    type: str
    start: Pose
    length_m: float
    curvature: float

    @property
    def state(self) -> str:
        """The state the scan line shows on this piece."""
        return PIECE_STATES[self.type]

    def pose_at(self, s_m: float) -> Pose:
        """Return the centreline pose at ``s_m`` metres along the piece."""
        x0, y0, h0 = self.start.x_m, self.start.y_m, self.start.heading_rad
        k = self.curvature
        if k == 0.0:
            return Pose(x0 + s_m * math.cos(h0), y0 + s_m * math.sin(h0), h0)
        h = h0 + k * s_m
        return Pose(x0 + (math.sin(h) - math.sin(h0)) / k, y0 - (math.cos(h) - math.cos(h0)) / k, h)

    @property
    def end(self) -> Pose:
        """The pose at the end of the piece (the next piece's start)."""
        return self.pose_at(self.length_m)


@dataclass(frozen=True)
class Circuit:
    """A closed chain of pieces with its floor map (see the module docstring).

    Build one with :func:`load_circuit`, :func:`default_circuit` or
    :func:`build_circuit`; all validate the description.
    """

    name: str
    pieces: tuple[Piece, ...]
    track_width_m: float = 0.61
    line_width_m: float = 0.0254
    resolution_m: float = 0.0025
    margin_m: float = 1.0
    source: str = "<memory>"
    description: dict = field(default_factory=dict, compare=False, repr=False)

    @property
    def length_m(self) -> float:
        """Centreline length of one lap."""
        return float(sum(p.length_m for p in self.pieces))

    @cached_property
    def arrays(self) -> dict[str, np.ndarray]:
        """Per-piece arrays for vectorized projection: start x, y, heading, length, curvature, state index."""
        p = self.pieces
        return {
            "x0": np.array([q.start.x_m for q in p]),
            "y0": np.array([q.start.y_m for q in p]),
            "h0": np.array([q.start.heading_rad for q in p]),
            "length": np.array([q.length_m for q in p]),
            "curvature": np.array([q.curvature for q in p]),
            "state": np.array([STATE_INDEX[q.state] for q in p], dtype=np.int64),
            "cum_s": np.concatenate([[0.0], np.cumsum([q.length_m for q in p])]),
            "speed_limited": self._speed_limited_mask(),
        }

    def _speed_limited_mask(self) -> np.ndarray:
        """Pieces between a StartSpeedLimit and the next EndSpeedLimit (around the lap)."""
        n = len(self.pieces)
        limited = np.zeros(n, dtype=bool)
        types = [p.type for p in self.pieces]
        if "start_speed_limit" not in types:
            return limited
        inside = False
        # two passes so a zone wrapping over the lap end is marked
        for _ in range(2):
            for i, t in enumerate(types):
                if t == "start_speed_limit":
                    inside = True
                elif t == "end_speed_limit":
                    inside = False
                    limited[i] = True
                    continue
                if inside:
                    limited[i] = True
        return limited

    # ------------------------------------------------------------------ projection

    def local(self, piece: np.ndarray, x_m: np.ndarray, y_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Coordinates of points relative to given pieces: (along-piece s, left-positive lateral d).

        ``piece`` holds piece indices, broadcastable with the point arrays. ``s``
        may be negative or beyond the piece length when the point lies before
        or after it.
        """
        a = self.arrays
        x0, y0, h0, k = a["x0"][piece], a["y0"][piece], a["h0"][piece], a["curvature"][piece]
        dx, dy = x_m - x0, y_m - y0
        c, s_ = np.cos(h0), np.sin(h0)
        along = dx * c + dy * s_
        lateral = -dx * s_ + dy * c
        curved = k != 0.0
        if not np.any(curved):
            return along, lateral
        ks = np.where(curved, k, 1.0)
        radius = 1.0 / np.abs(ks)
        # centre of the arc sits at lateral +1/k (left for left arcs)
        cx, cy = along, lateral - 1.0 / ks
        r = np.hypot(cx, cy)
        # angle swept from the start radius, measured in the direction of travel
        ang = np.arctan2(cx, -cy * np.sign(ks))  # 0 at the start point
        half = a["length"][piece] * np.abs(ks) / 2
        ang = np.mod(ang - half + math.pi, 2 * math.pi) - math.pi + half
        s_arc = ang * radius
        d_arc = np.sign(ks) * (radius - r)
        return np.where(curved, s_arc, along), np.where(curved, d_arc, lateral)

    def advance(self, piece: np.ndarray, x_m: np.ndarray, y_m: np.ndarray, steps: int = 3
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Move each point's piece index forward/back along the chain until the point lies on it.

        Returns ``(piece, s, d)`` after at most ``steps`` moves each way.
        """
        n = len(self.pieces)
        piece = np.asarray(piece).copy()
        s, d = self.local(piece, x_m, y_m)
        length = self.arrays["length"]
        for _ in range(steps):
            fwd = s >= length[piece]
            back = s < 0
            if not (np.any(fwd) or np.any(back)):
                break
            piece = np.where(fwd, (piece + 1) % n, np.where(back, (piece - 1) % n, piece))
            s, d = self.local(piece, x_m, y_m)
        return piece, s, d

    # ------------------------------------------------------------------ floor map

    @cached_property
    def extent(self) -> tuple[float, float, float, float]:
        """``(x_min, y_min, x_max, y_max)`` of the floor map in metres (track plus margin)."""
        pts = []
        half = self.track_width_m / 2
        for p in self.pieces:
            for s in np.linspace(0, p.length_m, max(2, int(p.length_m / 0.05) + 1)):
                q = p.pose_at(float(s))
                for d in (-half, half):
                    pts.append((q.x_m - d * math.sin(q.heading_rad), q.y_m + d * math.cos(q.heading_rad)))
        pts = np.array(pts)
        lo = pts.min(axis=0) - self.margin_m
        hi = pts.max(axis=0) + self.margin_m
        return float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1])

    @cached_property
    def floor_map(self) -> np.ndarray:
        """Material raster (``FLOOR``/``WHITE``/``BLACK``, uint8) of shape (rows=y, cols=x).

        Cell (r, c) covers ``x = x_min + (c + 0.5) * resolution``; crossings are
        drawn last so that they stay white where two passes meet.
        """
        return self._raster[0]

    @cached_property
    def stripe_map(self) -> np.ndarray:
        """Which marking stripe each cell belongs to (uint8, same shape as :attr:`floor_map`).

        0 off the stripes, else ``(MARKING_CODES[type] << 4) | (stripe number + 1)``.
        """
        return self._raster[2]

    def _cells(self, piece: Piece, pad_m: float) -> Iterator[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]]:
        """Raster cells near a piece with their (s, d) relative to it, in bands of rows.

        Bands of at most ~1M cells keep the memory bounded for pieces whose
        bounding box is large (a wide arc).
        """
        x_min, y_min, x_max, y_max = self.extent
        res = self.resolution_m
        half = self.track_width_m / 2 + pad_m
        xs, ys = [], []
        for s in np.linspace(0, piece.length_m, max(2, int(piece.length_m / 0.02) + 1)):
            q = piece.pose_at(float(s))
            for d in (-half, half):
                xs.append(q.x_m - d * math.sin(q.heading_rad))
                ys.append(q.y_m + d * math.cos(q.heading_rad))
        c0 = max(0, int((min(xs) - x_min) / res) - 2)
        c1 = min(self.shape[1], int((max(xs) - x_min) / res) + 3)
        r0 = max(0, int((min(ys) - y_min) / res) - 2)
        r1 = min(self.shape[0], int((max(ys) - y_min) / res) + 3)
        cols = np.arange(c0, c1)
        band = max(1, (1 << 20) // max(1, c1 - c0))
        for start in range(r0, r1, band):
            cc, rr = np.meshgrid(cols, np.arange(start, min(r1, start + band)))
            x = x_min + (cc + 0.5) * res
            y = y_min + (rr + 0.5) * res
            s, d = self.local(np.full(x.shape, piece.index), x, y)
            yield rr, cc, s, d

    @cached_property
    def shape(self) -> tuple[int, int]:
        """Floor map shape (rows, cols)."""
        x_min, y_min, x_max, y_max = self.extent
        return (int(math.ceil((y_max - y_min) / self.resolution_m)),
                int(math.ceil((x_max - x_min) / self.resolution_m)))

    @cached_property
    def _raster(self) -> tuple[np.ndarray, list[tuple[int, int, int]], np.ndarray]:
        """Draw the floor map and stripe map, and collect overlaps between pieces (piece i, piece j, cells)."""
        grid = np.full(self.shape, FLOOR, dtype=np.uint8)
        stripes = np.zeros(self.shape, dtype=np.uint8)
        owner = np.full(self.shape, -1, dtype=np.int32)
        overlaps: dict[tuple[int, int], int] = {}
        half = self.track_width_m / 2
        inner = half - self.line_width_m
        eps = 2.5 * self.resolution_m
        order = [p for p in self.pieces if p.type != "crossing"] + [p for p in self.pieces if p.type == "crossing"]
        for p in order:
            for rr, cc, s, d in self._cells(p, pad_m=0.0):
                on = (s >= 0) & (s < p.length_m) & (np.abs(d) <= half)
                material = np.where(np.abs(d) < inner, WHITE, BLACK).astype(np.uint8)
                if p.type == "crossing":
                    material[:] = WHITE
                stripe_id = np.zeros(material.shape, dtype=np.uint8)
                for k, (lo, hi) in enumerate(stripe_intervals(p.type)):
                    inside = (d >= lo) & (d < hi)
                    material[inside] = BLACK
                    stripe_id[inside] = (MARKING_CODES[p.type] << 4) | (k + 1)
                grid[rr[on], cc[on]] = material[on]
                stripes[rr[on], cc[on]] = stripe_id[on]
                # overlap bookkeeping on the footprint shrunk by a few cells, so that
                # neighbours that only touch along a boundary do not count
                core = (s >= eps) & (s < p.length_m - eps) & (np.abs(d) <= half - eps)
                prev = owner[rr[core], cc[core]]
                for j in np.unique(prev[prev >= 0]):
                    key = (int(j), p.index)
                    overlaps[key] = overlaps.get(key, 0) + int(np.sum(prev == j))
                owner[rr[core], cc[core]] = p.index
        found = [(i, j, n) for (i, j), n in overlaps.items() if not self._allowed_overlap(i, j)]
        return grid, found, stripes

    def _allowed_overlap(self, i: int, j: int) -> bool:
        a, b = self.pieces[i], self.pieces[j]
        if a.type != "crossing" or b.type != "crossing":
            return False
        ca, cb = a.pose_at(a.length_m / 2), b.pose_at(b.length_m / 2)
        same_centre = math.hypot(ca.x_m - cb.x_m, ca.y_m - cb.y_m) < 0.02
        angle = abs(math.remainder(a.start.heading_rad - b.start.heading_rad, math.pi))
        return same_centre and abs(angle - math.pi / 2) < math.radians(2) and abs(a.length_m - b.length_m) < 1e-6

    def overlaps(self) -> list[tuple[int, int, int]]:
        """Pairs of pieces that overlap where they may not: ``(piece i, piece j, cells)``."""
        return self._raster[1]

    def material_at(self, x_m: np.ndarray, y_m: np.ndarray) -> np.ndarray:
        """Material code at world points (nearest cell; outside the map is floor)."""
        x_min, y_min, _, _ = self.extent
        rows, cols = self.shape
        c = ((np.asarray(x_m) - x_min) / self.resolution_m).astype(np.int64)
        r = ((np.asarray(y_m) - y_min) / self.resolution_m).astype(np.int64)
        inside = (c >= 0) & (c < cols) & (r >= 0) & (r < rows)
        flat = np.where(inside, r * cols + c, 0)
        return np.where(inside, self.floor_map.ravel()[flat], FLOOR)

    def to_json(self) -> dict:
        """The circuit description (as loaded), with the derived lap length and piece count."""
        return {"name": self.name, "source": self.source, "length_m": round(self.length_m, 4),
                "pieces": len(self.pieces), "track_width_m": self.track_width_m,
                "line_width_m": self.line_width_m, "description": self.description}


# ---------------------------------------------------------------------- building


def _number(where: str, name: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise TrackError(f"{where}: field '{name}' = {value!r} is not a finite number")
    return float(value)


def _check_range(where: str, name: str, value: float, lo: float, hi: float, why: str = "",
                 lo_open: bool = True) -> None:
    ok = (value > lo if lo_open else value >= lo) and value <= hi
    if not ok:
        bracket = "<" if lo_open else "<="
        raise TrackError(f"{where}: field '{name}' = {value:g} is out of range: expected {lo:g} {bracket} {name} "
                         f"<= {hi:g}{why}")


def build_circuit(description: dict, source: str = "<memory>", resolution_m: float = 0.0025) -> Circuit:
    """Build and validate a circuit from its description (the parsed YAML/JSON).

    Raises:
        TrackError: naming the file, piece index and type, and field, for an
            unknown piece type or field, a missing or out-of-range dimension,
            a gap between pieces, a circuit that does not close, or pieces
            that overlap.
    """
    if not isinstance(description, dict):
        raise TrackError(f"{source}: expected a mapping with 'pieces', got {type(description).__name__}")
    known_top = {"name", "track_width_m", "line_width_m", "start", "pieces"}
    for key in description:
        if key not in known_top:
            raise TrackError(f"{source}: unknown field '{key}'; expected one of {sorted(known_top)}")
    width = _number(f"{source}", "track_width_m", description.get("track_width_m", 0.61))
    _check_range(source, "track_width_m", width, 0.2, 2.0)
    line = _number(f"{source}", "line_width_m", description.get("line_width_m", 0.0254))
    _check_range(source, "line_width_m", line, 0.0, width / 4, " (a quarter of the track width)")
    start = _pose(source, "start", description.get("start", {"x_m": 0, "y_m": 0, "heading_deg": 0}))
    raw = description.get("pieces")
    if not isinstance(raw, list) or not raw:
        raise TrackError(f"{source}: field 'pieces' must be a non-empty list of pieces")
    if len(raw) > MAX_PIECES:
        raise TrackError(f"{source}: field 'pieces' holds {len(raw):,} pieces: expected at most {MAX_PIECES:,}")
    pieces: list[Piece] = []
    pose = start
    for i, item in enumerate(raw):
        where = f"{source}: piece {i}"
        if not isinstance(item, dict) or "type" not in item:
            raise TrackError(f"{where}: expected a mapping with a 'type' field, got {item!r}")
        ptype = item["type"]
        if ptype not in _FIELDS:
            raise TrackError(f"{where}: unknown piece type {ptype!r}; expected one of {sorted(_FIELDS)}")
        where = f"{where} ({ptype})"
        for key in item:
            if key not in _FIELDS[ptype] and key not in _COMMON_FIELDS:
                raise TrackError(f"{where}: unknown field '{key}'; a {ptype} piece takes "
                                 f"{sorted(_FIELDS[ptype])} (and optionally 'at')")
        if "at" in item:
            at = _pose(where, "at", item["at"])
            gap = math.hypot(at.x_m - pose.x_m, at.y_m - pose.y_m)
            turn = abs(math.degrees(math.remainder(at.heading_rad - pose.heading_rad, 2 * math.pi)))
            if gap > _CLOSE_POSITION_M or turn > _CLOSE_HEADING_DEG:
                raise TrackError(f"{where}: field 'at' puts the piece at ({at.x_m:g}, {at.y_m:g}) heading "
                                 f"{math.degrees(at.heading_rad):g} deg, but the previous piece ends at "
                                 f"({pose.x_m:.3f}, {pose.y_m:.3f}) heading {math.degrees(pose.heading_rad):.1f} "
                                 f"deg: a gap of {gap:.3f} m and {turn:.1f} deg between pieces")
        values = {}
        for key, default in _FIELDS[ptype].items():
            if key not in item:
                if default is None:
                    raise TrackError(f"{where}: missing field '{key}'")
                values[key] = width if default == "width" else default
            else:
                values[key] = _number(where, key, item[key])
        if ptype in ("left_arc", "right_arc"):
            radius, angle = values["radius_m"], values["angle_deg"]
            _check_range(where, "radius_m", radius, width / 2 + 0.05, _MAX_LENGTH_M,
                         f" (the inner edge needs a radius above half the track width {width / 2:g} m + 5 cm)")
            _check_range(where, "angle_deg", angle, 0.0, 360.0)
            length = radius * math.radians(angle)
            curvature = (1.0 if ptype == "left_arc" else -1.0) / radius
        else:
            length = values["length_m"]
            if ptype == "crossing":
                _check_range(where, "length_m", length, width, _MAX_LENGTH_M,
                             f" (a crossing is at least the track width {width:g} m long)", lo_open=False)
            else:
                _check_range(where, "length_m", length, 0.0, _MAX_LENGTH_M)
            curvature = 0.0
        piece = Piece(i, ptype, pose, float(length), float(curvature))
        pieces.append(piece)
        pose = piece.end
    gap = math.hypot(pose.x_m - start.x_m, pose.y_m - start.y_m)
    turn = abs(math.degrees(math.remainder(pose.heading_rad - start.heading_rad, 2 * math.pi)))
    if gap > _CLOSE_POSITION_M or turn > _CLOSE_HEADING_DEG:
        last = pieces[-1]
        raise TrackError(f"{source}: the circuit does not close: piece {last.index} ({last.type}) ends at "
                         f"({pose.x_m:.3f}, {pose.y_m:.3f}) heading {math.degrees(pose.heading_rad):.1f} deg, "
                         f"{gap:.3f} m and {turn:.1f} deg away from the start pose of piece 0")
    circuit = Circuit(name=str(description.get("name", Path(source).stem)), pieces=tuple(pieces),
                      track_width_m=width, line_width_m=line, resolution_m=resolution_m, source=source,
                      description=description)
    x_min, y_min, x_max, y_max = circuit.extent
    if max(x_max - x_min, y_max - y_min) > MAX_MAP_SIDE_M:
        raise TrackError(f"{source}: the circuit spans {x_max - x_min:.1f} m x {y_max - y_min:.1f} m (with its "
                         f"margin): expected at most {MAX_MAP_SIDE_M:g} m a side (the floor map is drawn at "
                         f"{resolution_m * 1000:g} mm per cell)")
    bad = circuit.overlaps()
    if bad:
        i, j, n = bad[0]
        more = f" (and {len(bad) - 1} more pairs)" if len(bad) > 1 else ""
        raise TrackError(f"{source}: piece {j} ({pieces[j].type}) overlaps piece {i} ({pieces[i].type}) over "
                         f"{n * resolution_m ** 2 * 1e4:.0f} cm^2{more}; only two crossing pieces on the same "
                         f"square at right angles may overlap")
    return circuit


def _pose(where: str, name: str, value: Any) -> Pose:
    if not isinstance(value, dict):
        raise TrackError(f"{where}: field '{name}' must be a mapping {{x_m, y_m, heading_deg}}, got {value!r}")
    for key in value:
        if key not in ("x_m", "y_m", "heading_deg"):
            raise TrackError(f"{where}: field '{name}.{key}' is unknown; expected x_m, y_m, heading_deg")
    x = _number(where, f"{name}.x_m", value.get("x_m", 0.0))
    y = _number(where, f"{name}.y_m", value.get("y_m", 0.0))
    h = _number(where, f"{name}.heading_deg", value.get("heading_deg", 0.0))
    return Pose(x, y, math.radians(h))


def load_circuit(path: str | Path, resolution_m: float = 0.0025) -> Circuit:
    """Read a circuit from a YAML (``.yaml``/``.yml``) or JSON (``.json``) file and validate it.

    The file is read by :func:`tinydrive.storage.read_document` (at most MAX_CIRCUIT_FILE_BYTES; YAML 1.2
    numbers such as ``5e-1``; aliases that would expand it past a bound refused before they are expanded).

    Raises:
        TrackError: the file is missing, unreadable, too large, not YAML/JSON, or the
            circuit is invalid (see :func:`build_circuit`).
    """
    description = read_document(path, MAX_CIRCUIT_FILE_BYTES, "circuit file", TrackError)
    return build_circuit(description, source=str(path), resolution_m=resolution_m)


#: Name of the circuit that ships with the package.
DEFAULT_CIRCUIT = "figure-eight"


def default_circuit(resolution_m: float = 0.0025) -> Circuit:
    """The built-in figure-eight circuit with every state (``circuits/figure-eight.yaml``)."""
    return circuit_by_name(DEFAULT_CIRCUIT, resolution_m)


def circuit_by_name(name_or_path: str | Path, resolution_m: float = 0.0025) -> Circuit:
    """A built-in circuit by name (``figure-eight``), or a circuit file by path."""
    text = str(name_or_path)
    if not text.endswith((".yaml", ".yml", ".json")):
        ref = resources.files("tinydrive.sim") / "circuits" / f"{text}.yaml"
        if not ref.is_file():
            known = sorted(p.name.rsplit(".", 1)[0] for p in (resources.files("tinydrive.sim") / "circuits").iterdir()
                           if p.name.endswith(".yaml"))
            raise TrackError(f"unknown circuit {text!r}: expected a built-in name ({', '.join(known)}) or a "
                             f".yaml/.json file")
        with resources.as_file(ref) as path:
            return load_circuit(path, resolution_m)
    return load_circuit(text, resolution_m)
