"""Datasets from the world, in the published layout: ``tinydrive sim generate``.

A fleet of cars drives the circuit with the expert at the wheel (Cam-CVA
auto-exposed); Cam-VNN records every car's view at the set's fixed exposure
(``--exposure-ms``: 1.0 gives a Dset-1.0-like set). Each state's frames are
kept until its quota is met and written as consecutive file numbers, car by
car in time order, like the published recordings where every state is one
continuous run. The training and test splits come from different sessions
(different cars, lighting and sensors).

Each frame is judged by the row the reader will read back from its file
(after the lookup table and the JPEG round trip, :func:`stored_rows`) and
dropped, without counting towards its state's quota, when that row is

* ``black`` or ``flat`` (degenerate, :func:`degenerate_rows`): no light (its
  brightest pixel at most :data:`BLACK_MAX_DN` DN) or no contrast (its pixels
  span at most :data:`FLAT_SPAN_DN` DN, within the noise: saturated); it carries no state;
* ``repeat``: byte-identical to a row already in the split;
* ``in_training`` (test split): byte-identical to a row of the training split.

So every state holds ``per_class`` / ``test_per_class`` rows, no row repeats
within a split and the test split shares no row with the training split
(what ``tinydrive data audit`` checks). ``generate.json``'s ``dropped``
counts the dropped frames per split, reason and state, and says why.

The output directory (built in a hidden sibling ``.DIR.partial`` and renamed
to ``DIR`` when every file is written, so ``DIR`` is complete or absent; a
partial folder left by a killed run is removed by the next run, which says so)::

    DIR/
      training/<State>/<n>Image.jpeg    143 x 1 grayscale JPEG, quality 75
      test/<State>/<n>Image.jpeg
      manifest.csv                      one row per file: split, state, file, car, step,
                                        time_s, exposure_ms, expert_exposure_ms,
                                        light_dn_per_ms, truth, expert, seed
      generate.json                     the configuration, the counts and the dropped frames

The same configuration and seed give byte-identical files.
"""

from __future__ import annotations

import ast
import csv
import hashlib
import io
import json
import logging
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from tinydrive import __version__
from tinydrive.data.dataset import Dataset, Split
from tinydrive.data.published import default_train_sets, published_sets_available
from tinydrive.data.lut import LUT_CONSTANT_COLUMNS, apply_published_lut
from tinydrive.data.reader import decode_line
from tinydrive.data.writer import encode_line, write_dataset
from tinydrive.errors import ConfigError, SimError
from tinydrive.car.drive import DriveConfig, ExpertDrive
from tinydrive.sim.camera import SceneRanges, range_fields
from tinydrive.sim.track import PIECE_STATES, circuit_by_name
from tinydrive.sim.vehicle import VehicleConfig
from tinydrive.sim.world import MAX_CARS, VectorWorld, WorldConfig
from tinydrive.states import LINE_WIDTH, NUM_STATES, STATES
from tinydrive.storage import require_new_output, staged_directory, write_atomic, write_json
from tinydrive.paths import data_dir
from tinydrive.validate import check_int, check_seed

if TYPE_CHECKING:
    from tinydrive.progress import ProgressCallback

log = logging.getLogger("tinydrive")

_SPLITS = ("training", "test")
#: Upper bounds of the sizes a user types (a set of 7 x 100,000 frames is 700,000 files, ~15 times Dset-All).
MAX_PER_CLASS = 100_000
MAX_STRIDE = 1000
MAX_STEPS = 1_000_000


#: Where the state folders of a generated set come from: the map (truth) or the expert.
LABELS = ("truth", "expert")


@dataclass(frozen=True)
class GenerateConfig:
    """What ``tinydrive sim generate`` makes.

    Attributes:
        exposure_ms: Cam-VNN's fixed exposure for the whole set.
        per_class, test_per_class: frames per state in the training / test split (0: no such split;
            not both).
        seed: everything random derives from it.
        cars: cars driving at once (sessions per split).
        stride: keep every ``stride``-th frame of a car (5 ms frames are nearly identical).
        label: state folder from the map (``"truth"``) or from the expert (``"expert"``).
        published_lut: store lines through the published lookup table, like
            the published files (``False``: raw sensor values).
        max_steps: frames per car before giving up on a state's quota.
        world, drive: the world and how the expert drives.
    """

    exposure_ms: float = 1.0
    per_class: int = 1000
    test_per_class: int = 300
    seed: int = 0
    cars: int = 64
    stride: int = 4
    label: str = "truth"
    published_lut: bool = True
    max_steps: int = 20000
    world: WorldConfig = field(default_factory=WorldConfig)
    drive: DriveConfig = field(default_factory=DriveConfig)

    def __post_init__(self) -> None:
        check_int(self.per_class, "per_class", 0, MAX_PER_CLASS)
        check_int(self.test_per_class, "test_per_class", 0, MAX_PER_CLASS)
        if self.per_class == 0 and self.test_per_class == 0:
            raise ConfigError("per_class = 0 and test_per_class = 0: expected frames in at least one split")
        if self.label not in LABELS:
            raise ConfigError(f"label = {self.label!r}: expected 'truth' or 'expert'")
        check_seed(self.seed, "seed")
        check_int(self.cars, "cars", 1, MAX_CARS)
        check_int(self.stride, "stride", 1, MAX_STRIDE)
        check_int(self.max_steps, "max_steps", 1, MAX_STEPS)
        replace(self.world, student_exposure_ms=self.exposure_ms)  # validates the exposure


def check_circuit_states(config: GenerateConfig) -> None:
    """Refuse, before any simulation, a circuit that has no piece showing some state.

    Raises:
        SimError: naming the circuit, the states it cannot produce and the piece types that would.
    """
    circuit = circuit_by_name(config.world.circuit)
    shown = {piece.state for piece in circuit.pieces}
    lacking = [state for state in STATES if state not in shown]
    if lacking:
        pieces = [t for t, state in PIECE_STATES.items() if state in lacking]
        raise SimError(f"circuit {circuit.name!r} ({circuit.source}) has no piece showing "
                       f"{', '.join(lacking)}, so no car can record it: a set holds all seven states; add "
                       f"{' / '.join(pieces)} piece(s)")


# A frame is degenerate when its stored line carries no state: no contrast, or no light. The two ends of
# the sensor's range differ: at 255 the clip removes the noise, so a saturated line is flat; black sits on
# the 2 DN offset with about 1 DN of noise, so a black line keeps a few DN of span but no bright pixel.
# Both thresholds were chosen on simulated lines (the default world, seed 100, 64 cars driven by the expert,
# every 4th frame, stored through the lookup table and JPEG), never on published data:
#
# * FLAT_SPAN_DN. Noise alone spreads a uniform surface over a median 5-9.5 DN (white-target lines minus
#   each car's mean line, 0.1-1.3 ms). Of 48,000 training-like lines at 2.0 ms, 1,132 (Crossing) are
#   exactly 255, every pixel clipped, and 320 more span 1-10 DN: clipped but for a few pixels a few DN
#   under 255, which the JPEG turns into a handful of rows that recur byte-identical across sessions and
#   sets (the repeats seen at 6-9 DN had 4-6 such pixels). At 1.0 ms, where nothing clips, no line spans
#   less than 13 DN; at 1.0, 1.5 and 2.0 ms (48,000 lines each) one line of a state other than Crossing
#   spans less than 41 DN (a RightTurn at 2.0 ms, 12 DN: a faint floor patch at the border). 10 DN takes
#   what is within the noise of a clipped line and keeps every line that shows something of the scene.
# * BLACK_MAX_DN. Of 12,800 lines at 0.01-0.03 ms (white gives 1-3 DN of signal) the brightest pixel is
#   4-12 DN, offset and noise only; at 0.2 ms, where the white track shows at ~20 DN against its ~2 DN
#   edge lines, it is 16-39 DN. 15 DN lies between.
#: A stored line whose pixels span at most this many DN (max - min) is flat: saturated, or within the noise.
FLAT_SPAN_DN = 10
#: A stored line whose brightest pixel is at most this many DN is black: the sensor's offset and noise.
BLACK_MAX_DN = 15
#: The columns that decide: the pixels the lookup table does not hold at 255 (column 0 is no pixel).
JUDGED_COLUMNS = np.array([c for c in range(LINE_WIDTH) if c not in LUT_CONSTANT_COLUMNS])
#: Why a frame is dropped (the keys of ``generate.json``'s ``dropped``), and what it means.
DROP_REASONS = {
    "black": f"the stored line's brightest pixel is at most {BLACK_MAX_DN} DN: no light, only the sensor's "
             "offset and noise",
    "flat": f"the stored line's pixels span at most {FLAT_SPAN_DN} DN, within the sensor's noise: saturated "
            "(clipped at 255) or otherwise without contrast",
    "repeat": "the stored line is byte-identical to one already in the split",
    "in_training": "the stored line (test split) is byte-identical to one in the training split",
}


def stored_rows(lines: np.ndarray) -> np.ndarray:
    """Return the rows the reader reads back from ``lines`` (N, 143) written as a set's files (uint8).

    Each line goes through the JPEG round trip of :func:`~tinydrive.data.writer.encode_line` and
    :func:`~tinydrive.data.reader.decode_line`, so two lines that differ only in what the JPEG
    rounds away give the same row, as they would in the set.
    """
    lines = np.asarray(lines, np.uint8)
    if not len(lines):
        return np.zeros((0, LINE_WIDTH), np.uint8)
    return np.stack([decode_line(encode_line(line)) for line in lines])


def degenerate_rows(rows: np.ndarray) -> list[str | None]:
    """Return, per stored row (N, 143), why it carries no state (``"black"``, ``"flat"``) or None.

    See :data:`BLACK_MAX_DN` and :data:`FLAT_SPAN_DN` (and the comment above them for how they were chosen).
    """
    pixels = np.asarray(rows)[:, JUDGED_COLUMNS].astype(np.int16)
    brightest = pixels.max(axis=1)
    black = brightest <= BLACK_MAX_DN
    flat = brightest - pixels.min(axis=1) <= FLAT_SPAN_DN
    return ["black" if b else "flat" if f else None for b, f in zip(black, flat)]


@dataclass
class GeneratedSplit:
    """The frames collected for one split, in file order.

    Attributes:
        lines: the lines as written (through the lookup table unless ``published_lut`` is off).
        states: their state folders.
        columns: the manifest's columns.
        rows: the stored rows (what the reader reads back), as bytes, for the next split to avoid.
        dropped: frames dropped per reason (:data:`DROP_REASONS`), counted per state.
    """

    lines: np.ndarray
    states: np.ndarray
    columns: dict[str, np.ndarray]
    rows: set[bytes] = field(default_factory=set)
    dropped: dict[str, np.ndarray] = field(default_factory=dict)

    def dropped_json(self) -> dict[str, dict[str, int]]:
        """Return the dropped frames as ``{reason: {state: count}}`` (states with none left out)."""
        return {reason: {STATES[i]: int(n) for i, n in enumerate(counts) if n}
                for reason, counts in self.dropped.items()}


def collect(config: GenerateConfig, split: str, seed: int, quota: int,
            on_progress: ProgressCallback | None = None, training_rows: set[bytes] | None = None) -> GeneratedSplit:
    """Drive one fleet until every state has ``quota`` kept frames; return them in file order.

    A frame whose stored row is degenerate, repeats a kept row, or is one of
    ``training_rows`` (the training split's, when collecting the test split)
    is dropped and counted, and does not count towards its state's quota.

    Raises:
        SimError: some state did not reach its quota within ``max_steps``
            frames per car (the circuit may lack it, or its lines were dropped);
            names the states, the counts and the dropped frames.
    """
    world = VectorWorld(config.cars, replace(config.world, student_exposure_ms=config.exposure_ms), seed=seed)
    drive = ExpertDrive(world, config.drive)
    step = drive.reset()
    counts = np.zeros(NUM_STATES, dtype=np.int64)
    reasons = [r for r in DROP_REASONS if r != "in_training" or training_rows is not None]
    dropped = {reason: np.zeros(NUM_STATES, dtype=np.int64) for reason in reasons}
    training_rows = training_rows or set()
    rows: set[bytes] = set()
    kept: list[dict[str, np.ndarray]] = []
    for t in range(config.max_steps):
        if t % config.stride == 0:
            f = step.frame
            label = f.truth if config.label == "truth" else step.expert_state
            wanted = np.flatnonzero(counts[label] < quota)  # only these can be kept: judge only their rows
            lines = f.student[wanted]
            if config.published_lut:
                lines = apply_published_lut(lines)
            stored = stored_rows(lines)
            faults = degenerate_rows(stored)
            take = np.zeros(wanted.size, dtype=bool)
            for k, car in enumerate(wanted):  # in car order, so the quota cut is deterministic
                state = label[car]
                if counts[state] >= quota:
                    continue
                row = stored[k].tobytes()
                reason = faults[k] or ("repeat" if row in rows else "in_training" if row in training_rows else None)
                if reason is not None:
                    dropped[reason][state] += 1
                    continue
                rows.add(row)
                counts[state] += 1
                take[k] = True
            if np.any(take):
                idx = wanted[take]
                kept.append({"line": lines[take], "state": label[idx], "car": idx,
                             "step": np.full(idx.size, t), "time_s": np.full(idx.size, f.time_s),
                             "exposure_ms": f.student_exposure_ms[idx],
                             "expert_exposure_ms": f.expert_exposure_ms[idx],
                             "light_dn_per_ms": f.light_dn_per_ms[idx], "truth": f.truth[idx],
                             "expert": step.expert_state[idx]})
            if on_progress is not None:
                on_progress(split, int(counts.sum()), quota * NUM_STATES)
            if np.all(counts >= quota):
                break
        step = drive.step()
    if not np.all(counts >= quota):
        short = ", ".join(f"{STATES[i]} {counts[i]}/{quota}" for i in range(NUM_STATES) if counts[i] < quota)
        lost = ", ".join(f"{int(n.sum())} {reason}" for reason, n in dropped.items() if n.sum())
        raise SimError(f"{split}: after {config.max_steps} frames per car some states are short of their quota "
                       f"({short}; frames dropped: {lost or 'none'}); does the circuit {config.world.circuit!r} "
                       f"contain them, and does the exposure {config.exposure_ms} ms leave their lines "
                       f"any contrast? raise max_steps or cars")
    cols = {k: np.concatenate([b[k] for b in kept]) for k in kept[0]}
    # file order: by state, then car, then time: each car's visit is one continuous run
    order = np.lexsort((cols["step"], cols["car"], cols["state"]))
    cols = {k: v[order] for k, v in cols.items()}
    lines = cols.pop("line")
    return GeneratedSplit(lines=lines, states=cols["state"].astype(np.int64), columns=cols, rows=rows,
                          dropped=dropped)


def generate(config: GenerateConfig, out: str | Path, on_progress: ProgressCallback | None = None) -> dict:
    """Write a dataset from the world into ``out`` (see the module docstring); return its summary.

    ``on_progress(split, kept, wanted)`` is called as frames are kept (``progress`` is its former name).

    Raises:
        RunError: ``out`` already holds something (nothing is overwritten).
        SimError: the circuit lacks a state (before simulating), or a state's quota was not met.
        StorageError: ``out`` is a file or under one, another command is writing it, or the
            disk refuses the files (nothing is left in ``out``).
    """
    out = require_new_output(out)
    check_circuit_states(config)
    with staged_directory(out) as partial:  # claimed from here on: a second writer of ``out`` fails at once
        return _generate_into(config, out.name, partial, on_progress)


def _generate_into(config: GenerateConfig, name: str, folder: Path, on_progress: ProgressCallback | None) -> dict:
    seeds = np.random.SeedSequence(config.seed).spawn(len(_SPLITS))
    quotas = {"training": config.per_class, "test": config.test_per_class}
    splits, generated = {}, {}
    for split_name, ss in zip(_SPLITS, seeds):
        if quotas[split_name] == 0:
            continue
        training = generated.get("training")
        g = collect(config, split_name, int(ss.generate_state(1)[0]), quotas[split_name], on_progress,
                    training_rows=training.rows if training is not None else None)
        generated[split_name] = g
        frames = np.zeros(len(g.states), dtype=np.int64)
        for state in range(NUM_STATES):  # file numbers count up within each state folder
            rows = np.flatnonzero(g.states == state)
            frames[rows] = np.arange(rows.size)
        g.columns["frame"] = frames
        splits[split_name] = Split(g.lines, g.states, [""] * len(g.states), frames)
    summary = {"tinydrive": __version__, "config": asdict(config),
               "counts": {n: s.counts() for n, s in splits.items()},
               "expert_agreement": {n: float(np.mean(generated[n].columns["truth"] == generated[n].columns["expert"]))
                                    for n in splits},
               "files": int(sum(len(s) for s in splits.values())),
               "dropped": {"why": {reason: text for reason, text in DROP_REASONS.items()
                                   if any(reason in generated[n].dropped for n in splits)},
                           **{n: generated[n].dropped_json() for n in splits}}}
    paths = write_dataset(Dataset(name=name, splits=splits), folder, keep_names=False)
    rows = io.StringIO()
    writer = csv.writer(rows, lineterminator="\n")
    writer.writerow(["split", "state", "file", "car", "step", "time_s", "exposure_ms", "expert_exposure_ms",
                     "light_dn_per_ms", "truth", "expert", "seed"])
    k = 0
    for split_name in splits:
        c = generated[split_name].columns
        for i in range(len(generated[split_name].states)):
            writer.writerow([split_name, STATES[c["state"][i]], paths[k].relative_to(folder).as_posix(),
                             int(c["car"][i]), int(c["step"][i]), f"{c['time_s'][i]:.4f}",
                             f"{c['exposure_ms'][i]:.4f}", f"{c['expert_exposure_ms'][i]:.4f}",
                             f"{c['light_dn_per_ms'][i]:.3f}", STATES[c["truth"][i]], STATES[c["expert"][i]],
                             config.seed])
            k += 1
    write_atomic(folder / "manifest.csv", rows.getvalue())
    write_json(folder / "generate.json", summary)  # last: the set's own description
    return summary


#: The simulated stand-ins for the published training sets: (name, exposure ms, seed).
SIM_SETS = (("Dset-2.0", 2.0, 10), ("Dset-1.5", 1.5, 11), ("Dset-1.0", 1.0, 12))

#: The randomisation of the simulated training sets (:func:`default_sim_sets`): the simulator's defaults
#: widened where the published training splits showed the simulator too narrow, each choice validated on
#: those splits (never a test split; docs/sim.md, "The training world"): the FinishLine stripes of a grey
#: material, floors up to 0.9 of white, the lens's stronger and tilted vignetting, markings laid up to 9 cm
#: off the centreline, a lens sharper on its axis and softer at the ends of the line.
TRAINING_SCENE = replace(SceneRanges(), finish_reflectance=(0.03, 0.70), floor_reflectance=(0.25, 0.90),
                         vignetting_quad=(0.12, 0.45), vignetting_tilt=(0.0, 0.15), marking_offset_m=(-0.09, 0.09),
                         psf_sigma_px=(0.4, 0.9), psf_edge_sigma_px=(1.0, 1.8))
#: The car of the simulated training sets: it sways across the lane as much as the published cars (the track
#: centre's std on the Dset-1.5 training split's Straight and marking frames is 12-13 px; 6-9 px with the
#: default 6 px aim sway, 9-11 px with 12 px).
TRAINING_VEHICLE = VehicleConfig(sway_px=12.0)


#: How much the simulated training sets hold: 128 cars (each its own camera, lens, sensor and floor drawn from
#: :data:`TRAINING_SCENE`) and 2,000 lines per state in each set. Chosen on the published training splits
#: (VNN4 trained on the simulated sets alone, 3 seeds; mean of the three splits, two generation seeds):
#: 64 cars x 1,000 lines 97.99 / 96.63 %, 128 x 2,000 98.30 / 98.45 % (its worst seed 97.4 / 97.7 %
#: against 96.3 / 94.9 %); 256 x 1,000 96.46 %, 64 x 2,000 98.02 %, 128 x 4,000 95.71 % (docs/sim.md).
TRAINING_CARS = 128
TRAINING_PER_CLASS = 2000


def training_world() -> WorldConfig:
    """Return the world the simulated training sets are generated in (:data:`TRAINING_SCENE`,
    :data:`TRAINING_VEHICLE`)."""
    return WorldConfig(vehicle=TRAINING_VEHICLE).with_scene(TRAINING_SCENE)


def training_configs() -> list[GenerateConfig]:
    """Return the configurations of the simulated training sets, in :data:`SIM_SETS` order."""
    return [GenerateConfig(exposure_ms=exposure, seed=seed, world=training_world(), cars=TRAINING_CARS,
                           per_class=TRAINING_PER_CLASS) for _, exposure, seed in SIM_SETS]


#: The module whose import closure decides what a generated set holds (:func:`generation_sources`).
GENERATOR = "tinydrive.car.generate"


def _imported_modules(path: Path, package: Path) -> set[str]:
    """The tinydrive modules the file ``path`` imports anywhere (also inside functions), except for type
    checkers (``if TYPE_CHECKING:`` never runs); ``from package import module`` names the module."""
    found: set[str] = set()

    def visit(node: ast.AST) -> None:
        if isinstance(node, ast.If) and getattr(node.test, "id", getattr(node.test, "attr", None)) == "TYPE_CHECKING":
            for child in node.orelse:
                visit(child)
            return
        if isinstance(node, ast.ImportFrom) and node.module and node.module.split(".")[0] == "tinydrive":
            names = {f"{node.module}.{alias.name}" for alias in node.names}
            submodules = {name for name in names if _module_file(name, package)}
            found.update(submodules)
            if len(submodules) < len(node.names):
                found.add(node.module)
        elif isinstance(node, ast.Import):
            found.update(a.name for a in node.names if a.name.split(".")[0] == "tinydrive")
        for child in ast.iter_child_nodes(node):
            visit(child)

    visit(ast.parse(path.read_bytes()))
    return found


def _module_file(module: str, package: Path) -> Path | None:
    """The file of a tinydrive module in the source folder ``package`` (None when it is not one)."""
    rel = Path(*module.split(".")[1:])
    for candidate in (package / rel / "__init__.py", package / f"{rel}.py" if rel.parts else None):
        if candidate is not None and candidate.is_file():
            return candidate
    return None


def generation_sources(package: Path | None = None) -> list[Path]:
    """Return the files whose content decides what a generated set holds, relative to ``package``.

    Derived, never typed: every module of the import closure of :data:`GENERATOR` (the modules it imports,
    theirs, and so on, with the packages they live in), and the data files (``.yaml``, ``.json``) in those
    modules' folders and their data sub-folders (the circuits). A module the generator starts to import
    joins the key by itself. ``package``: the tinydrive source folder (default: this installation's).
    """
    package = Path(package) if package is not None else Path(__file__).resolve().parents[1]
    seen: set[str] = set()
    todo = [GENERATOR]
    while todo:
        module = todo.pop()
        parts = module.split(".")
        for depth in range(1, len(parts) + 1):  # importing a.b.c runs a and a.b first
            name = ".".join(parts[:depth])
            file = _module_file(name, package)
            if file is not None and name not in seen:
                seen.add(name)
                todo.extend(_imported_modules(file, package))
    files = {_module_file(name, package) for name in seen}
    for folder in {file.parent for file in files}:
        for data in folder.rglob("*"):
            inside = data.relative_to(folder).parts[:-1]
            if data.suffix in (".yaml", ".json") and data.is_file() and not any(
                    (folder.joinpath(*inside[:i + 1]) / "__init__.py").is_file() for i in range(len(inside))):
                files.add(data)  # a data folder's file, not another package's
    return sorted(file.relative_to(package) for file in files)


def sim_sets_key(configs: list[GenerateConfig], package: Path | None = None) -> str:
    """Return the cache key of simulated sets: a hash of their configurations and of the generating code.

    Any change to the world, the cameras, the expert or the writer (a new
    camera model, another circuit file, a module the generator starts to
    import) gives a new key, so a cached set is never one an older simulator
    made (:func:`generation_sources`). ``package``: the tinydrive source
    folder to hash (default: this installation's).
    """
    package = Path(package) if package is not None else Path(__file__).resolve().parents[1]
    digest = hashlib.sha256()
    digest.update(json.dumps([asdict(c) for c in configs], sort_keys=True, default=str).encode())
    for file in generation_sources(package):
        digest.update(file.as_posix().encode() + b"\0" + (package / file).read_bytes() + b"\0")
    return digest.hexdigest()[:16]


def default_sim_sets(root: str | Path | None = None, on_progress: ProgressCallback | None = None,
                     configs: list[GenerateConfig] | None = None) -> list[Path]:
    """Simulated Dset-2.0/1.5/1.0-like sets with the default configuration, generated once and cached.

    They live under ``root`` (default ``$TINYDRIVE_CACHE/sim-sets/<key>``,
    :func:`sim_sets_key`: a hash of the configurations and of the code that
    generates them); each is generated like ``tinydrive sim generate`` (into
    a hidden sibling, renamed when complete), so an interrupted run never
    leaves half a set behind. ``configs``: other configurations, in
    :data:`SIM_SETS` order (default :func:`training_configs`). Returns their folders.
    """
    from tinydrive.paths import cache_dir

    configs = training_configs() if configs is None else configs
    base = Path(root) if root is not None else cache_dir() / "sim-sets" / sim_sets_key(configs)
    paths = []
    for (name, _, _), config in zip(SIM_SETS, configs):
        final = base / name
        if not (final / "generate.json").is_file():
            generate(config, final, on_progress=on_progress)
        paths.append(final)
    return paths


def default_training_sets(sim: bool = False, on_progress: ProgressCallback | None = None) -> list[Path]:
    """Return the training sets ``tinydrive train`` uses without ``--data``.

    ``on_progress`` follows the generation of simulated sets (``progress`` is its former name).

    The published Dset-2.0, Dset-1.5 and Dset-1.0 from :func:`tinydrive.paths.data_dir`
    when they are all there and ``sim`` is False; else the simulated
    stand-ins of :func:`default_sim_sets` (saying why on the ``tinydrive`` logger).
    """
    if not sim:
        if published_sets_available():
            return default_train_sets()
        log.warning("the published datasets are not in %s (set TINYDRIVE_DATA): training on simulated "
                    "Dset-2.0/1.5/1.0-like sets from the built-in track world instead", data_dir())
    return default_sim_sets(on_progress=on_progress)


# ---------------------------------------------------------------------------------------------- other cars


@dataclass(frozen=True)
class OtherCar:
    """Another team's car: the camera mounting, lens or sensor that differ from the training sets'.

    Attributes:
        name: how the car is called (``"high-mast"``).
        what: what is different, in words.
        scene: :class:`~tinydrive.sim.camera.SceneRanges` fields (``name: (low, high)``) that replace the
            training scene's; each lies outside the range the training sets draw
            (:func:`outside_training`).
    """

    name: str
    what: str
    scene: tuple[tuple[str, tuple[float, float]], ...]

    def world(self, base: WorldConfig | None = None) -> WorldConfig:
        """Return the world of this car: ``base`` (default :func:`training_world`) with its scene changes."""
        base = base or training_world()
        return base.with_scene(replace(base.scene, **dict(self.scene)))


#: The simulated other cars of :func:`other_car_sets`, each outside the training ranges on one axis (the
#: physical sources of the values: docs/sim.md, "Other cars").
OTHER_CARS: tuple[OtherCar, ...] = (
    OtherCar("high-mast", "camera 34-36 cm above the floor (the tall end of NXP Cup masts)",
             (("camera_height_m", (0.34, 0.36)),)),
    OtherCar("low-mast", "camera 14-16 cm above the floor (a short mast)", (("camera_height_m", (0.14, 0.16)),)),
    OtherCar("far-pitch", "pitched up: the line meets the floor 60-70 cm ahead", (("lookahead_m", (0.60, 0.70)),)),
    OtherCar("near-pitch", "pitched down: the line meets the floor 26-30 cm ahead",
             (("lookahead_m", (0.26, 0.30)),)),
    OtherCar("tilted", "camera rolled 4-6 deg about its axis: the line crosses the track at a slant",
             (("camera_roll_deg", (4.0, 6.0)),)),
    OtherCar("off-axis", "camera 6-8 cm left of the car's axis", (("camera_offset_m", (0.06, 0.08)),)),
    OtherCar("soft-lens", "a lens out of focus: PSF sigma 2.0-2.4 px across the line",
             (("psf_sigma_px", (2.0, 2.4)), ("psf_edge_sigma_px", (2.0, 2.4)))),
    OtherCar("vignetted", "a lens that vignettes hard: 55-65 % lost at the ends, more on the right",
             (("vignetting_quad", (0.55, 0.65)), ("vignetting_tilt", (0.20, 0.25)))),
    OtherCar("dark-sensor", "half the sensor gain: 0.45-0.55 x the signal (and its shot noise)",
             (("sensor_gain", (0.45, 0.55)),)),
    OtherCar("lifted-black", "a black level of 15-25 DN (another ADC reference, stray light)",
             (("black_level_dn", (15.0, 25.0)),)),
    OtherCar("noisy-sensor", "read noise of 4-6 DN rms (a noisier sensor and ADC)", (("read_noise_dn", (4.0, 6.0)),)),
)
#: The names of :data:`OTHER_CARS`, in order.
OTHER_CAR_NAMES = tuple(car.name for car in OTHER_CARS)


def outside_training(car: OtherCar, training: SceneRanges | None = None) -> dict[str, bool]:
    """Return, per field the car changes, whether its range lies wholly outside the one the training sets
    draw (a None training range is the camera's fixed value, :func:`~tinydrive.sim.camera.range_fields`)."""
    camera = replace(training_world().camera, scene=training or TRAINING_SCENE)
    drawn = {row.name: (row.low, row.high) for row in range_fields(camera)}
    return {name: span[0] > drawn[name][1] or span[1] < drawn[name][0] for name, span in car.scene}


def other_car_configs(cars: tuple[str, ...] | list[str] | None = None, per_state: int = 300,
                      exposure_ms: float = 1.0, seed: int = 20) -> dict[str, GenerateConfig]:
    """Return the :class:`GenerateConfig` of each named car's test set (see :func:`other_car_sets`).

    Raises:
        ConfigError: an unknown car name (the names are listed), or a bad ``per_state`` / ``exposure_ms`` / ``seed``.
    """
    names = OTHER_CAR_NAMES if cars is None else tuple(cars)
    unknown = [n for n in names if n not in OTHER_CAR_NAMES]
    if unknown or not names:
        raise ConfigError(f"cars = {list(names)!r}: expected names from {', '.join(OTHER_CAR_NAMES)}")
    check_int(per_state, "per_state", 1, MAX_PER_CLASS)
    by_name = {car.name: car for car in OTHER_CARS}
    # the map labels every frame and drives the car: a soft lens or a dark sensor would blind the expert
    drive = DriveConfig(steer_by="truth")
    return {name: GenerateConfig(exposure_ms=exposure_ms, per_class=0, test_per_class=per_state,
                                 seed=seed + i, world=by_name[name].world(), drive=drive)
            for i, name in enumerate(names)}


def other_car_sets(root: str | Path | None = None, cars: tuple[str, ...] | list[str] | None = None,
                   per_state: int = 300, exposure_ms: float = 1.0, seed: int = 20,
                   on_progress: ProgressCallback | None = None) -> dict[str, Path]:
    """Simulated test sets seen through other cars' cameras, outside the training ranges; generated once, cached.

    Each car is the training world (:func:`training_world`: the light, floor, tape and track of the
    simulated training sets) with one camera axis moved out of the range the training sets draw
    (:func:`outside_training` holds for each). The cars (:data:`OTHER_CARS`):

    ============  =========================================================================
    high-mast     camera height 0.34-0.36 m (training: 0.25 m)
    low-mast      camera height 0.14-0.16 m
    far-pitch     look-ahead 0.60-0.70 m, i.e. pitched up (training: 0.40 m)
    near-pitch    look-ahead 0.26-0.30 m, pitched down
    tilted        roll 4-6 deg about the optical axis (training: 0)
    off-axis      camera 6-8 cm left of the car's axis (training: 0)
    soft-lens     PSF sigma 2.0-2.4 px across the line (training: 0.4-0.9 on the axis, 1.0-1.8 at the ends)
    vignetted     vignetting a 0.55-0.65, tilt 0.20-0.25 (training: 0.12-0.45, 0-0.15)
    dark-sensor   analog gain x0.45-0.55 (training: x1)
    lifted-black  black level 15-25 DN (training: 2 DN)
    noisy-sensor  read noise 4-6 DN rms (training: 0.8 DN)
    ============  =========================================================================

    Every set has a ``test`` split only: ``per_state`` frames of each state at Cam-VNN's fixed
    ``exposure_ms`` (1.0 ms: the Dset-1.0 setup), labelled from the map, the car steered along the true
    centreline (the expert would be blinded by some of these cameras), stored like the published files
    (lookup table, JPEG); car ``i`` of ``cars`` uses seed ``seed + i``. 300 frames per state take about
    6 s a car on one core (docs/sim.md).

    Args:
        root: where the sets go (``root/<car>``); default ``$TINYDRIVE_CACHE/other-cars/<key>``, the key a
            hash of the configurations and of the generating code (:func:`sim_sets_key`).
        cars: names from :data:`OTHER_CAR_NAMES` (default: all, in that order).
        per_state, exposure_ms, seed: as above.
        on_progress: ``on_progress(label, kept, wanted)`` as frames are kept, ``label`` = ``"<car> test"``.

    Returns:
        ``{car name: dataset folder}`` in the order of ``cars``; load one with
        :func:`tinydrive.data.load_dataset` and evaluate its ``test`` split.

    Raises:
        ConfigError: an unknown car or a bad argument. SimError, StorageError: as :func:`generate`.
    """
    from tinydrive.paths import cache_dir

    configs = other_car_configs(cars, per_state, exposure_ms, seed)
    base = Path(root) if root is not None else cache_dir() / "other-cars" / sim_sets_key(list(configs.values()))
    paths = {}
    for name, config in configs.items():
        final = base / name
        if not (final / "generate.json").is_file():
            progress = None if on_progress is None else (
                lambda split, kept, wanted, name=name: on_progress(f"{name} {split}", kept, wanted))
            generate(config, final, on_progress=progress)
        paths[name] = final
    return paths
