"""What the closed loop does, as one object a user can replace: the environments and the points.

The paper's scenario (Section III-D/E, Fig. 3A): a student trained on a
short-exposure set recorded in one session is deployed where it was never
trained; the expert labels the frames where the two disagree; the student is
retrained from scratch on everything so far, phase after phase.

- :class:`Environment`: a world the cars drive in, as *changes* to the
  simulator's defaults (circuit, light, shadows, spot lights, floor and tape,
  speed, camera mounting). :meth:`Environment.world` builds the
  :class:`~tinydrive.sim.world.WorldConfig`.
- :class:`Point`: one point of Fig. 3A's x-axis: ``initial`` (train on the
  initial set), ``dset-all`` (train on simulated Dset-2.0 + 1.5 + 1.0) or
  ``collect`` (deploy, keep samples until they reach ``target`` times the
  initial set, retrain).
- :class:`LoopSchedule`: the initial session, the deployment environment, the
  points; :func:`load_schedule` reads one from YAML or JSON, naming the file
  and field of every mistake: every field's type, finite numbers, and bounds
  on what the loop can do (:data:`MAX_COLLECT_TARGET`, :data:`MAX_POINTS`, the
  initial set's size as ``sim generate``'s, the simulator's ranges), all checked
  before anything is generated.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field, fields, replace
from pathlib import Path
from typing import Any

from tinydrive.errors import ConfigError, printable
from tinydrive.car.generate import MAX_PER_CLASS
from tinydrive.sim.camera import SceneRanges
from tinydrive.sim.track import circuit_by_name
from tinydrive.sim.world import WorldConfig
from tinydrive.storage import read_document
from tinydrive.validate import Fields, check_int, finite_number

#: The kinds of point a schedule may hold.
POINT_KINDS = ("initial", "dset-all", "collect")

#: The largest collect target, in initial sets. Every point retrains every network from scratch on the initial
#: set and all samples kept so far, so a phase to ``target`` costs about (1 + target) initial sets of training
#: (VNN4: about 15 s per initial set's worth, docs/loop.md) and leaves target x the initial set in the sample
#: store. The paper's phases go to +100 % (1.0); ten initial sets is ten times further and still minutes per
#: network at the default 1,000 lines per state, while a typo (1e9) would collect for ever.
MAX_COLLECT_TARGET = 10.0
#: Each point trains every network x seed from scratch (minutes per point): more points is days, a typo.
MAX_POINTS = 100
#: A point's name is its folder's name and its column in the report.
MAX_NAME_CHARS = 100
#: A schedule file is a few kilobytes (the default as YAML: 2.5 KB); MAX_POINTS points with every environment
#: field are about 50 KB. PyYAML reads dense YAML at about 50 KB/s, so this bounds the reading to seconds.
MAX_SCHEDULE_FILE_BYTES = 256 << 10

Span = tuple[float, float]


@dataclass(frozen=True)
class Environment:
    """A world for the loop, as changes to the simulator's defaults (None keeps the default).

    Attributes:
        circuit: a built-in circuit name or a circuit file.
        light_dn_per_ms: the light level range (a fixed level: low == high).
        light_step_per_frame: chance per frame of an abrupt light change.
        shadow_probability, shadow_depth: sessions with a drifting soft shadow, and how deep.
        spot_probability, spot_gain: sessions with a drifting spot light, and how bright.
        floor_reflectance, tape_reflectance: the floor and the tape, relative to white track.
        speed_m_s: the car's speed outside speed-limit zones (half of it inside).
        camera_height_m, lookahead_m: camera mounting across the fleet (height, pitch).
    """

    circuit: str | None = None
    light_dn_per_ms: Span | None = None
    light_step_per_frame: float | None = None
    shadow_probability: float | None = None
    shadow_depth: Span | None = None
    spot_probability: float | None = None
    spot_gain: Span | None = None
    floor_reflectance: Span | None = None
    tape_reflectance: Span | None = None
    speed_m_s: float | None = None
    camera_height_m: Span | None = None
    lookahead_m: Span | None = None

    def changes(self) -> dict[str, Any]:
        """Return the fields that change the default world."""
        return {k: v for k, v in asdict(self).items() if v is not None}

    def world(self, base: WorldConfig | None = None) -> WorldConfig:
        """Return the world these changes make of ``base`` (default: the simulator's defaults).

        Raises:
            ConfigError: a value the simulator refuses (it names the field).
        """
        base = base or WorldConfig()
        scene_changes = {k: v for k, v in self.changes().items() if k in SceneRanges.__dataclass_fields__}
        world = base.with_scene(replace(base.scene, **scene_changes))
        if self.circuit is not None:
            world = replace(world, circuit=self.circuit)
        if self.speed_m_s is not None:
            world = replace(world, vehicle=replace(world.vehicle, speed_m_s=self.speed_m_s,
                                                   limited_speed_m_s=self.speed_m_s / 2))
        return world

    def merged(self, other: "Environment") -> "Environment":
        """Return these changes overridden by ``other``'s (for a phase that alters its environment)."""
        return replace(self, **other.changes())

    def shifts(self) -> dict[str, "Environment"]:
        """Return each group of changes alone (circuit, light, shadows, ...), to measure them one by one."""
        groups = {
            "circuit": ("circuit",),
            "light": ("light_dn_per_ms", "light_step_per_frame"),
            "shadows": ("shadow_probability", "shadow_depth"),
            "spot lights": ("spot_probability", "spot_gain"),
            "floor and tape": ("floor_reflectance", "tape_reflectance"),
            "speed": ("speed_m_s",),
            "camera mounting": ("camera_height_m", "lookahead_m"),
        }
        mine = self.changes()
        return {name: Environment(**{k: mine[k] for k in keys if k in mine})
                for name, keys in groups.items() if any(k in mine for k in keys)}


#: The initial session: one circuit, one light level, one speed, one camera mounting, a floor of one kind.
INITIAL_SESSION = Environment(light_dn_per_ms=(100.0, 100.0), light_step_per_frame=0.0, shadow_probability=0.0,
                              floor_reflectance=(0.45, 0.55))

#: Where the students are deployed: another circuit, a dim venue with changing light, shadows, another floor
#: and tape, a faster car, cameras mounted differently across the fleet. Light is the shift that neither
#: tinydrive's augmentation nor the initial session's 1.5 and 2.0 ms sets cover: at the student's fixed 1 ms
#: the line is dark and loses contrast, while the expert's PID lengthens its exposure (docs/loop.md).
#: Spot lights are left out: the expert itself drops to 95 % under them, and it labels what the loop keeps.
DEPLOYMENT = Environment(circuit="deployment", light_dn_per_ms=(20.0, 45.0), light_step_per_frame=0.002,
                         shadow_probability=0.5, shadow_depth=(0.2, 0.6), floor_reflectance=(0.2, 0.6),
                         tape_reflectance=(0.03, 0.08), speed_m_s=1.3, camera_height_m=(0.21, 0.29),
                         lookahead_m=(0.35, 0.45))

#: The last phase alters the lighting heavily (the paper: "heavily altering the lighting conditions"): a
#: bright venue, where at 1 ms the floor passes the lookup table's knee and the line saturates.
HEAVY_LIGHT = Environment(light_dn_per_ms=(150.0, 400.0), light_step_per_frame=0.005)


@dataclass(frozen=True)
class Point:
    """One point of the loop (Fig. 3A's x-axis).

    Attributes:
        name: shown in reports and used for the point's folder.
        kind: ``initial``, ``dset-all`` or ``collect``.
        target: for ``collect``: the samples collected so far (all phases)
            reach ``target`` x the initial set's training lines.
        environment: for ``collect``: changes to the deployment environment in this phase.
    """

    name: str
    kind: str
    target: float = 0.0
    environment: Environment = field(default_factory=Environment)

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not 1 <= len(self.name) <= MAX_NAME_CHARS:
            raise ConfigError(f"point name {printable(repr(self.name))[:80]}: expected a string of 1 to "
                              f"{MAX_NAME_CHARS} characters")
        if self.kind not in POINT_KINDS:
            raise ConfigError(f"point {self.name!r}: kind {self.kind!r}: expected one of {', '.join(POINT_KINDS)}")
        if self.kind == "collect" and not 0 < self.target <= MAX_COLLECT_TARGET:
            raise ConfigError(f"point {self.name!r}: target = {self.target!r}: expected a fraction of the initial "
                              f"set above 0 and at most {MAX_COLLECT_TARGET:g} (MAX_COLLECT_TARGET)")
        if self.kind != "collect" and (self.target != 0 or self.environment.changes()):
            raise ConfigError(f"point {self.name!r}: kind {self.kind} collects nothing: target and environment "
                              "apply only to collect points")


@dataclass(frozen=True)
class LoopSchedule:
    """The whole scenario: initial session, deployment environment, points (see the module docstring).

    Attributes:
        initial: the environment of the initial recording session.
        initial_exposure_ms: Cam-VNN's exposure in the initial set (and always for the student).
        initial_per_class: training lines per state of the initial set (7,000 lines in all, as Dset-1.0).
        deployment: the deployment environment.
        points: in order; collect targets must increase.
    """

    initial: Environment = INITIAL_SESSION
    initial_exposure_ms: float = 1.0
    initial_per_class: int = 1000
    deployment: Environment = DEPLOYMENT
    points: tuple[Point, ...] = (
        Point("initial", "initial"),
        Point("dset-all", "dset-all"),
        Point("+25%", "collect", 0.25),
        Point("+50%", "collect", 0.50),
        Point("+100%", "collect", 1.00, HEAVY_LIGHT),
    )

    def __post_init__(self) -> None:
        check_int(self.initial_per_class, "schedule: initial_per_class", 1, MAX_PER_CLASS)  # as sim generate's
        try:
            WorldConfig(student_exposure_ms=self.initial_exposure_ms)  # the sensor's integration range
        except (ConfigError, TypeError) as exc:
            raise ConfigError(f"schedule: initial_exposure_ms: {exc}") from None
        if not self.points:
            raise ConfigError("schedule: points: expected at least one point")
        if len(self.points) > MAX_POINTS:
            raise ConfigError(f"schedule: points: {len(self.points):,} points: expected at most {MAX_POINTS} "
                              "(MAX_POINTS; each trains every network from scratch)")
        names = [p.name for p in self.points]
        if len(set(names)) != len(names):
            raise ConfigError(f"schedule: points: names must be distinct, got {names}")
        targets = [p.target for p in self.points if p.kind == "collect"]
        for before, after in zip(targets, targets[1:]):
            if not after > before:
                raise ConfigError(f"schedule: points: collect targets must increase, got {targets}")
        if self.points[0].kind == "collect":
            raise ConfigError("schedule: points: the first point must train a student (initial or dset-all) "
                              "before anything is deployed")

    def environment_of(self, point: Point) -> Environment:
        """Return where ``point`` collects: the deployment environment with the point's changes."""
        return self.deployment.merged(point.environment)

    def to_json(self) -> dict[str, Any]:
        """Return the schedule as JSON-ready data (what :func:`schedule_from_json` reads)."""
        return json.loads(json.dumps(asdict(self)))


#: The environment fields that are a range ``[low, high]``; the others but ``circuit`` are one number.
_SPANS = tuple(f.name for f in fields(Environment) if f.type.startswith("Span"))


def _environment(data: Any, where: str) -> Environment:
    if data is None:
        return Environment()
    if not isinstance(data, dict):
        raise ConfigError(f"{where}: expected a mapping of environment fields, got {type(data).__name__}")
    checked = Fields(data, where, ConfigError)
    known = [f.name for f in fields(Environment)]
    values: dict[str, Any] = {}
    for key, value in data.items():
        if key not in known:
            raise ConfigError(f"{where}: unknown field {printable(repr(key))[:80]}; expected one of {', '.join(known)}")
        if value is None:  # the simulator's default (what to_json writes for an unchanged field)
            continue
        if key == "circuit":
            value = checked.text(key)
            if not 1 <= len(value) <= 4096:  # PATH_MAX
                raise checked.fail(key, value, "a built-in circuit name or a circuit file (1 to 4,096 characters)")
        elif key in _SPANS:
            if not isinstance(value, list) or len(value) != 2 or not all(finite_number(v) for v in value):
                raise checked.fail(key, value, "[low, high], two finite numbers")
            value = (float(value[0]), float(value[1]))
        else:
            value = checked.number(key)
        values[key] = value
    environment = Environment(**values)
    try:
        environment.world()  # the simulator checks every value's range and names the field
        if environment.circuit is not None:
            circuit_by_name(environment.circuit)
    except ConfigError as exc:
        raise ConfigError(f"{where}: {exc}") from None
    return environment


def schedule_from_json(data: Any, where: str = "schedule") -> LoopSchedule:
    """Return the schedule described by ``data`` (a mapping; missing fields take the defaults).

    Every field is checked before anything runs: its type, finite numbers, the simulator's ranges, the
    bounds of :class:`Point` and :class:`LoopSchedule`.

    Raises:
        ConfigError: an unknown field, a value of the wrong type, out of range or not finite, a point of an
            unknown kind, targets that do not increase; the message names ``where`` and the field.
    """
    if not isinstance(data, dict):
        raise ConfigError(f"{where}: expected a mapping, got {type(data).__name__}")
    known = {f.name for f in fields(LoopSchedule)}
    for key in data:
        if key not in known:
            raise ConfigError(f"{where}: unknown field {printable(repr(key))[:80]}; expected one of "
                              f"{', '.join(sorted(known))}")
    checked = Fields(data, where, ConfigError)
    default = LoopSchedule()
    values: dict[str, Any] = {}
    for key in ("initial", "deployment"):
        if key in data:
            values[key] = _environment(data[key], f"{where}: {key}")
    if "initial_exposure_ms" in data:
        values["initial_exposure_ms"] = checked.number("initial_exposure_ms")
    if "initial_per_class" in data:
        count = data["initial_per_class"]
        values["initial_per_class"] = int(count) if isinstance(count, float) and count.is_integer() else count
    if "points" in data:
        raw = data["points"]
        if not isinstance(raw, list):
            raise checked.fail("points", raw, "a list of points")
        if len(raw) > MAX_POINTS:
            raise ConfigError(f"{where}: points: {len(raw):,} points: expected at most {MAX_POINTS} (MAX_POINTS; "
                              "each trains every network from scratch)")
        points = []
        for i, item in enumerate(raw):
            at = f"{where}: points[{i}]"
            if not isinstance(item, dict) or "name" not in item or "kind" not in item:
                raise ConfigError(f"{at}: expected a mapping with 'name' and 'kind'")
            unknown = set(item) - {"name", "kind", "target", "environment"}
            if unknown:
                raise ConfigError(f"{at}: unknown field(s) {printable(', '.join(sorted(map(str, unknown))))[:80]}; "
                                  "expected name, kind, target, environment")
            point = Fields(item, at, ConfigError)
            try:
                points.append(Point(point.text("name"), point.text("kind"), point.number("target", default=0.0),
                                    _environment(item.get("environment"), f"{at}.environment")))
            except ConfigError as exc:
                raise ConfigError(str(exc) if str(exc).startswith(at) else f"{at}: {exc}") from None
        values["points"] = tuple(points)
    try:
        return replace(default, **values)
    except ConfigError as exc:
        message = str(exc).removeprefix("schedule: ")
        raise ConfigError(f"{where}: {message}") from None


def load_schedule(path: str | Path) -> LoopSchedule:
    """Read a schedule from a ``.yaml``/``.yml`` or ``.json`` file (through :func:`tinydrive.storage.read_document`:
    at most MAX_SCHEDULE_FILE_BYTES, aliases that would expand it past a bound refused before they are expanded).

    Raises:
        ConfigError: missing, unreadable, too large, not YAML/JSON, or an invalid schedule (file and field named).
    """
    data = read_document(path, MAX_SCHEDULE_FILE_BYTES, "schedule", ConfigError)
    return schedule_from_json(data, printable(str(path)))
