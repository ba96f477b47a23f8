"""The simulator's randomisation ranges, as a user sees and overrides them (``tinydrive sim generate``).

Every per-car / per-session range is a field of :class:`~tinydrive.sim.camera.SceneRanges`, with its
unit, physical limits and what it models in the field's metadata (:func:`~tinydrive.sim.camera.range_fields`).
This module reads overrides of them, from the command line and from a YAML file, and prints them::

    camera = with_ranges(CameraConfig(), file="car.yaml", options={"--camera-height-cm": "15:35"})
    print(format_ranges(camera))

A ranges file is a YAML mapping of :class:`SceneRanges` field names to ``[low, high]`` (or one number: a
fixed value; a number for the rates such as ``shadow_probability``), with an optional ``camera:``
mapping of fixed :class:`CameraConfig` fields (``focal_mm``, ``centre_px``, ...)::

    camera_height_m: [0.15, 0.35]
    camera_roll_deg: [-3, 3]
    black_level_dn: 4
    shadow_probability: 0.5
    camera:
      focal_mm: 3.0

Options are applied after the file. Every error is a :class:`~tinydrive.errors.ConfigError` naming the
option or the file and field, the value, and what was expected.
"""

from __future__ import annotations

import math
from dataclasses import fields, replace
from pathlib import Path
from typing import Any, Mapping

from tinydrive.errors import ConfigError
from tinydrive.sim.camera import CameraConfig, RangeField, SceneRanges, range_fields
from tinydrive.validate import finite_number, parse_yaml

#: A ranges file is a few dozen lines; anything much larger is not one.
MAX_RANGES_FILE_BYTES = 64 << 10

#: ``sim generate`` option -> the SceneRanges field it overrides (derived from the fields' metadata).
RANGE_OPTIONS: dict[str, str] = {f.metadata["option"]: f.name for f in fields(SceneRanges) if f.metadata["option"]}

_CAMERA_FIELDS = {f.name: f for f in fields(CameraConfig) if f.name != "scene"}


def _field_info(name: str) -> Any:
    return next(f for f in fields(SceneRanges) if f.name == name)


def _is_range(name: str) -> bool:
    default = _field_info(name).default
    return default is None or isinstance(default, tuple)


def parse_span(text: str, option: str) -> tuple[float, float]:
    """Return the range ``option`` (one of :data:`RANGE_OPTIONS`) gives as ``LO:HI`` (or one number: fixed), in
    its field's unit (``--camera-height-cm 15:35`` -> ``(0.15, 0.35)`` m).

    Raises:
        ConfigError: not ``LO:HI`` or a number, LO > HI, or outside the field's physical limits; the message
            names the option, the value and what was expected, in the option's unit.
    """
    if option not in RANGE_OPTIONS:
        raise ConfigError(f"{option}: not a range option: expected one of {', '.join(sorted(RANGE_OPTIONS))}")
    meta = _field_info(RANGE_OPTIONS[option]).metadata
    unit, scale = meta["option_unit"], meta["option_scale"]
    lo_limit, hi_limit = (v / scale for v in meta["limits"])
    shown = f"{option} {text!r}"
    separator = ":" if ":" in text else "," if option == "--light" and "," in text else None
    parts = text.split(separator) if separator else [text]
    try:
        values = [float(p) for p in parts]
    except ValueError:
        values = []
    if len(values) not in (1, 2) or not all(math.isfinite(v) for v in values):
        raise ConfigError(f"{shown}: expected LO:HI (or one number, fixed) in {unit}, e.g. "
                          f"{_example(lo_limit, hi_limit)}")
    low, high = values[0], values[-1]
    if low > high:
        raise ConfigError(f"{shown}: low {low:g} > high {high:g}: expected LO:HI with LO <= HI ({unit})")
    if not (_le(lo_limit, low) and _le(high, hi_limit)):
        raise ConfigError(f"{shown}: outside the physical limits {lo_limit:g}..{hi_limit:g} {unit} of "
                          f"SceneRanges.{RANGE_OPTIONS[option]} ({meta['models']})")
    return (_clean(low * scale), _clean(high * scale))


def _le(a: float, b: float) -> bool:
    """a <= b, forgiving the rounding of a unit conversion (5 cm -> 0.05 m)."""
    return a <= b + 1e-9 * max(1.0, abs(b))


def _clean(value: float) -> float:
    """A converted value without the unit conversion's last-digit noise (15 cm -> 0.15 m, not 0.15000000000000002)."""
    return float(f"{value:.12g}")


def _example(lo: float, hi: float) -> str:
    mid = (lo + hi) / 2
    return f"{_clean(mid - (hi - lo) / 8):g}:{_clean(mid + (hi - lo) / 8):g}"


def load_ranges_file(path: str | Path) -> tuple[dict[str, Any], dict[str, Any]]:
    """Read a ranges file (see the module docstring): ``(SceneRanges changes, CameraConfig changes)``.

    Raises:
        ConfigError: the file is missing, too large or not YAML; a key that is no SceneRanges field (nor
            ``camera``) or no CameraConfig field; a value of the wrong kind, LO > HI, or outside the field's
            physical limits. The message names the file, the field and the value.
    """
    path = Path(path)
    where = str(path)
    try:
        if path.stat().st_size > MAX_RANGES_FILE_BYTES:
            raise ConfigError(f"{where}: {path.stat().st_size:,} bytes: expected a ranges file of at most "
                              f"{MAX_RANGES_FILE_BYTES:,} bytes")
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{where}: cannot read the ranges file ({exc})") from None
    data = parse_yaml(text, where, ConfigError)
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ConfigError(f"{where}: a {type(data).__name__}: expected a mapping of SceneRanges fields to "
                          "[low, high]")
    scene_names = [f.name for f in fields(SceneRanges)]
    scene: dict[str, Any] = {}
    camera: dict[str, Any] = {}
    for key, value in data.items():
        if key == "camera":
            camera = _camera_changes(value, where)
        elif key not in scene_names:
            raise ConfigError(f"{where}: unknown field {key!r}: expected a SceneRanges field ({', '.join(scene_names)}) "
                              "or 'camera'")
        else:
            scene[key] = _scene_value(key, value, where)
    return scene, camera


def _scene_value(name: str, value: Any, where: str) -> Any:
    meta = _field_info(name).metadata
    lo, hi = meta["limits"]
    unit = "" if meta["unit"] in ("1", "probability") else f" {meta['unit']}"
    if not _is_range(name):
        if not finite_number(value, lo, hi):
            raise ConfigError(f"{where}: field {name!r} = {value!r}: expected a number from {lo:g} to {hi:g}{unit}")
        return float(value)
    if value is None and _field_info(name).default is None:
        return None
    span = [value, value] if finite_number(value) else value
    if not (isinstance(span, list) and len(span) == 2 and all(finite_number(v) for v in span)):
        raise ConfigError(f"{where}: field {name!r} = {value!r}: expected [low, high] (or one number) in "
                          f"{meta['unit']}")
    low, high = float(span[0]), float(span[1])
    if low > high:
        raise ConfigError(f"{where}: field {name!r} = {value!r}: low {low:g} > high {high:g}: expected low <= high")
    if not (lo <= low and high <= hi):
        raise ConfigError(f"{where}: field {name!r} = {value!r}: outside the physical limits {lo:g}..{hi:g}{unit} "
                          f"({meta['models']})")
    return (low, high)


def _camera_changes(value: Any, where: str) -> dict[str, Any]:
    if not isinstance(value, dict):
        raise ConfigError(f"{where}: field 'camera' = {value!r}: expected a mapping of CameraConfig fields")
    changes = {}
    for key, v in value.items():
        if key not in _CAMERA_FIELDS:
            raise ConfigError(f"{where}: unknown field camera.{key!r}: expected a CameraConfig field "
                              f"({', '.join(_CAMERA_FIELDS)})")
        integer = _CAMERA_FIELDS[key].type in ("int", int)
        if integer and (isinstance(v, bool) or not isinstance(v, int)) or not finite_number(v):
            raise ConfigError(f"{where}: field camera.{key!r} = {v!r}: expected {'an integer' if integer else 'a number'}")
        changes[key] = v if integer else float(v)
    return changes


def with_ranges(camera: CameraConfig, file: str | Path | None = None,
                options: Mapping[str, str | None] | None = None) -> CameraConfig:
    """Return ``camera`` with its ranges overridden by a ranges ``file`` and then by ``options``
    (``{"--camera-height-cm": "15:35", ...}``, None values ignored; see :func:`parse_span`).

    Raises:
        ConfigError: a bad file, option or value (see :func:`load_ranges_file`, :func:`parse_span`), or a
            combination the camera refuses (a roll that lifts the line off the floor), named by field.
    """
    scene_changes: dict[str, Any] = {}
    camera_changes: dict[str, Any] = {}
    if file is not None:
        scene_changes, camera_changes = load_ranges_file(file)
    for option, text in (options or {}).items():
        if text is not None:
            scene_changes[RANGE_OPTIONS.get(option, option)] = parse_span(text, option)
    where = f"{file}: " if file is not None and not options else ""
    try:
        scene = replace(camera.scene, **scene_changes)
        return replace(camera, **camera_changes, scene=scene)
    except ConfigError as exc:
        raise ConfigError(f"{where}{exc}") from None


def format_ranges(camera: CameraConfig | None = None) -> str:
    """Return every range of ``camera.scene`` as a plain table: name, low, high, unit, how it is drawn, the
    option that overrides it, and what it models."""
    rows = range_fields(camera)
    header = ("name", "low", "high", "unit", "drawn", "option", "models")
    body = [(r.name, _number(r.low), _number(r.high), r.unit, _drawn(r), r.option or "-", r.models) for r in rows]
    widths = [max(len(str(row[i])) for row in [header, *body]) for i in range(len(header) - 1)]
    lines = []
    for row in [header, *body]:
        cells = [str(c).rjust(w) if i in (1, 2) else str(c).ljust(w) for i, (c, w) in enumerate(zip(row, widths))]
        lines.append("  ".join(cells + [row[-1]]))
    return "\n".join(lines)


def _drawn(row: RangeField) -> str:
    return {"range": "per car", "fixed": "fixed", "rate": "rate"}[row.source]


def _number(value: float) -> str:
    return f"{value:.4g}"


__all__ = ["RANGE_OPTIONS", "format_ranges", "load_ranges_file", "parse_span", "with_ranges"]
