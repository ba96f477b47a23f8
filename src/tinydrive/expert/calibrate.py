"""Fit the expert's calibration on a team's own recordings: ``tinydrive expert calibrate``.

The CVA's rules are physical (a black edge line, stripes on the track, a white
surface); its numbers are the camera's and the track's. :func:`fit_calibration`
measures them on a labelled training split in the published layout
(``<split>/<State>/<n>Image.jpeg``, each state one continuous run in
file-number order) and returns a :class:`CVAConfig` with the calibrated rules
switched on (module docstring of :mod:`tinydrive.expert.cva`):

=====================  ================================================  ==========================
what                   measured on                                       sets
=====================  ================================================  ==========================
field of view          every frame: the columns at both ends that the     ``first_px``, ``last_px``
                       median profile steps down from into the image by
                       more than ``halo_step_dn`` (the JPEG halo of the
                       published constant columns; a camera's dead ends)
flat field             Crossing (uniform white): per-pixel p90 / mean     ``flat_field``
edge gate              Crossing: the p99 of the largest ``|d|`` of a      ``edge_contrast``,
                       white line (noise, flat-field residue; lines       ``edge_threshold_dn``
                       with a far stronger edge left out), times
                       ``edge_margin``; relative to white, and in DN
track width            Straight: the median distance between the two      ``min_track_px``,
                       boundaries (first pass, without the width rule)    ``half_width_px``; the
                                                                          stripe widths and turn
                                                                          offset scale with it
=====================  ================================================  ==========================

The rules switched on take no number from the data: a thin black line with
track white inside it is a boundary (``bright_floor_lines``), a dark run that
ends at a track boundary is not a stripe (``stripes_inside``), a stripe is found
by its edges and need only be darker than track white (``stripe_dark_level =
boundary_white_level``), and a crossing may follow a turn
(``crossing_after_turns``). The file records the training accuracy with each
calibrated rule (:data:`RULES`) switched off alone: a team can see which ones
its recordings lean on (and switch one off in the file).

The file :func:`write_calibration` writes holds the configuration (``"cva"``,
read back by :meth:`CVAConfig.from_json`), what was measured and the
training-split accuracy before and after, per recording.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from tinydrive.data.dataset import Split
from tinydrive.errors import ConfigError, DatasetError, printable
from tinydrive.expert.cva import CALIBRATION_FORMAT, CALIBRATION_VERSION, CVA, CVAConfig, STRAIGHT
from tinydrive.expert.evaluate import ExpertScore, crossing_flat_field, split_accuracy
from tinydrive.states import LINE_WIDTH, STATE_INDEX


@dataclass(frozen=True)
class CalibrationSettings:
    """How :func:`fit_calibration` turns measurements into thresholds (chosen on the published training splits,
    docs/expert.md).

    Attributes:
        halo_step_dn: a column whose median value exceeds its inner neighbour's by more than this (DN) is
            part of a bright border (the published files' constant columns, spread by JPEG).
        halo_search_px: how far in from each end the border is looked for.
        halo_margin_px: columns kept clear of the last bright-border column.
        edge_margin: the edge gate is at least this many times the strongest edge of a uniform white line.
        edge_contrast_grid: the edge gates (fractions of white) tried, from the white line's floor up (a
            saturated white shows no noise, so its floor alone may be too low for the floor's texture); the one
            kept is the lowest within ``plateau_tolerance`` of the best training accuracy, one step up when that
            one is within it too (the accuracy falls fast below the plateau, slowly above it).
        noise_percentile: which of the white lines' strongest edges (percentile over frames) sets the gate.
        noise_outlier_factor: white lines with an edge this many times the median's see something (left out).
        min_track_fraction: boundaries closer than this fraction of the measured track width are inconsistent.
    """

    halo_step_dn: float = 4.0
    halo_search_px: int = 12
    halo_margin_px: int = 1
    edge_margin: float = 1.5
    noise_percentile: float = 99.0
    noise_outlier_factor: float = 3.0
    min_track_fraction: float = 0.5
    edge_contrast_grid: tuple[float, ...] = (0.06, 0.08, 0.10, 0.12, 0.14, 0.17, 0.20, 0.24, 0.28)
    plateau_tolerance: float = 0.0025


@dataclass
class Calibration:
    """A fitted configuration and what it was fitted from."""

    config: CVAConfig
    measured: dict = field(default_factory=dict)
    before: list[dict] = field(default_factory=list)  # per recording: the default expert's training score
    after: list[dict] = field(default_factory=list)  # per recording: the calibrated expert's
    sources: list[str] = field(default_factory=list)

    def to_json(self) -> dict:
        """The calibration file's contents (:func:`write_calibration`)."""
        return {"format": CALIBRATION_FORMAT, "version": CALIBRATION_VERSION, "cva": self.config.to_json(),
                "measured": self.measured, "fitted_on": self.sources,
                "training_accuracy": [{"data": s, "before": b, "after": a}
                                      for s, b, a in zip(self.sources, self.before, self.after)]}


def bright_border(lines: np.ndarray, input: str, settings: CalibrationSettings | None = None) -> tuple[int, int]:
    """The first and last column of the field of view: inside the bright border at both ends, if any.

    A border column is one brighter than its inner neighbour by more than ``halo_step_dn`` on most frames (the
    median step over all ``lines``, raw values): in the published files, the constant columns 0, 1 and 142 spread
    into their neighbours by the JPEG blocks; a camera's own dead ends would do the same. Without one, the
    expert's default columns for ``input``.
    """
    settings = settings or CalibrationSettings()
    default = CVAConfig(input=input)
    raw = CVA(1, replace(default, first_px=0, last_px=LINE_WIDTH - 1))._inner(np.asarray(lines))
    step_in = np.median(raw[:, :-1] - raw[:, 1:], axis=0)  # column c minus column c + 1, frame by frame
    k, lo, hi = settings.halo_search_px, default.first_px, default.last_px  # the columns that may be pixels
    left = [c for c in range(lo, lo + k) if step_in[c] > settings.halo_step_dn]
    right = [c for c in range(hi - k + 1, hi + 1) if -step_in[c - 1] > settings.halo_step_dn]
    first = max(default.first_px, max(left) + 1 + settings.halo_margin_px) if left else default.first_px
    last = min(default.last_px, min(right) - 1 - settings.halo_margin_px) if right else default.last_px
    return int(first), int(last)


def white_edge_noise(white_lines: np.ndarray, config: CVAConfig, percentile: float = 99.0,
                     outlier_factor: float = 3.0) -> dict:
    """The strongest edge ``|d|`` of uniform white lines, with ``config``'s flat field: what the edge gate must
    clear. Each line's largest ``|d|`` relative to its white level; lines whose largest is more than
    ``outlier_factor`` times the median are not uniform (a crossing's recording may show its edge lines) and
    are left out; the ``percentile`` of the rest, relative (``"relative"``) and in DN (``"dn"``), with how many
    lines were used and left out."""
    s, white_dn, d = CVA(1, config).profile(np.asarray(white_lines))
    strongest = np.abs(d).max(axis=1)
    relative = strongest / np.maximum(white_dn, 1.0)
    uniform = relative <= outlier_factor * np.median(relative)
    return {"relative": float(np.percentile(relative[uniform], percentile)),
            "dn": float(np.percentile(strongest[uniform], percentile)),
            "percentile": percentile, "frames": int(uniform.sum()), "left_out": int((~uniform).sum())}


def _training(recordings: list[tuple[str, Split]], state: str) -> np.ndarray:
    return np.concatenate([split.lines[split.states == STATE_INDEX[state]] for _name, split in recordings])


def lines_kind_warning(recordings: list[tuple[str, Split]], input: str) -> str | None:
    """A warning when the recordings' lines do not look like ``input`` (``"raw"`` or ``"published"``,
    :func:`~tinydrive.data.lut.looks_through_table`): a calibration fitted on the wrong kind is poor. None when
    they do."""
    from tinydrive.data.lut import looks_through_table

    for name, split in recordings:
        through = looks_through_table(split.lines)
        if input == "published" and not through:
            return (f"warning: {printable(name)}: its lines look raw (sensor values, not through the published "
                    "table); if they are, fit with --raw")
        if input == "raw" and through:
            return (f"warning: {printable(name)}: its lines look passed through the published table; if they "
                    "are, fit without --raw")
    return None


def fit_calibration(recordings: list[tuple[str, Split]], input: str = "published",
                    settings: CalibrationSettings | None = None) -> Calibration:
    """Fit the expert's calibration (module docstring) on labelled recordings ``[(name, split), ...]``.

    Every recording contributes its frames to the measurements (one car, one camera); the accuracies before
    (the default expert, flat field from the recording's Crossing frames) and after are per recording.

    Raises:
        DatasetError: no recordings, or together no Crossing or no Straight frames (what the flat field, the
            edge gate and the track width are measured on).
    """
    settings = settings or CalibrationSettings()
    if not recordings:
        raise DatasetError("no recordings to calibrate the expert on")
    names = ", ".join(name for name, _split in recordings)
    white = _training(recordings, "Crossing")
    straight = _training(recordings, "Straight")
    for state, lines in (("Crossing", white), ("Straight", straight)):
        if len(lines) == 0:
            raise DatasetError(f"{names}: no {state} frames; the expert's calibration needs a recording of each "
                               f"state, {state} included (Crossing: the flat field and the edge gate; Straight: "
                               f"the track width)")
    every = np.concatenate([split.lines for _name, split in recordings])
    base = CVAConfig(input=input)
    first, last = bright_border(every, input, settings)
    config = replace(base, first_px=first, last_px=last)
    cva = CVA(1, config)
    cva.calibrate(white)
    config = replace(config, flat_field=tuple(float(g) for g in cva.gain[0]),
                     bright_floor_lines=True, stripes_inside=True, crossing_after_turns=True,
                     stripe_dark_level=base.boundary_white_level)
    noise = white_edge_noise(white, config, settings.noise_percentile, settings.noise_outlier_factor)
    floor = settings.edge_margin * noise["relative"]
    gates = [g for g in settings.edge_contrast_grid if g >= floor] or [min(0.5, floor)]
    dn_gate = max(1.0, settings.edge_margin * noise["dn"])
    search = []
    for gate in gates:
        candidate, widths = _with_track_width(replace(config, edge_contrast=gate, edge_threshold_dn=dn_gate),
                                              straight, base, settings, names)
        confusion = sum(split_accuracy(split, candidate).confusion for _name, split in recordings)
        search.append((gate, ExpertScore(confusion).accuracy, candidate, widths))
    # below the plateau the accuracy falls fast (noise edges), above it slowly (faint
    # stripes lost): the lowest gate near the best, one step up if that is near the best too
    best = max(acc for _g, acc, _c, _w in search)
    plateau = [i for i, row in enumerate(search) if row[1] >= best - settings.plateau_tolerance]
    chosen = plateau[0] + 1 if plateau[0] + 1 in plateau else plateau[0]
    gate, _acc, config, widths = search[chosen]
    # what each rule does on these recordings (each switched off alone): a diagnostic,
    # not a choice; one recording of one car is too narrow a sample to drop a rule on
    # (on a simulated car's, rules that cost 0.3 point there gained on the stream)
    score = search[chosen][1]
    rules = [{"rule": rule, "on": score, "off": ExpertScore(sum(
        split_accuracy(split, replace(config, **_rule_off(rule, base))).confusion
        for _name, split in recordings)).accuracy} for rule in RULES]
    track_px = 2 * config.half_width_px
    measured = {
        "field_of_view_px": [first, last],
        "crossing_frames": int(len(white)),
        "white_dn_median": float(np.median(CVA(1, config).profile(white)[1])),
        "white_edge_noise": noise,
        "edge_contrast_search": [{"edge_contrast": g, "training_accuracy": acc} for g, acc, _c, _w in search],
        "edge_contrast": gate,
        "rules": rules,
        "straight_frames": int(len(straight)),
        "track_width_px": {"median": track_px, "p10": float(np.percentile(widths, 10)),
                           "p90": float(np.percentile(widths, 90)), "frames": int(len(widths))},
        "scale_vs_default": track_px / (2 * base.half_width_px),
        "settings": {k: getattr(settings, k) for k in settings.__dataclass_fields__},
    }
    before, after = [], []
    for name, split in recordings:
        if not (split.states == STATE_INDEX["Crossing"]).any():
            before.append(None)
        else:
            before.append(_score(split_accuracy(split, base, crossing_flat_field(split, base, name))))
        after.append(_score(split_accuracy(split, config)))
    return Calibration(config, measured, before, after, [name for name, _split in recordings])


#: The calibrated rules (what :func:`fit_calibration` reports each one's effect of).
RULES = ("edge_contrast", "bright_floor_lines", "min_track_px", "stripes_inside", "stripe_dark_level",
         "crossing_after_turns")


def _rule_off(rule: str, base: CVAConfig) -> dict:
    """The fields that switch ``rule`` off: back to ``base``'s (the relative edge gate takes the DN gate with it)."""
    if rule == "edge_contrast":
        return {"edge_contrast": base.edge_contrast, "edge_threshold_dn": base.edge_threshold_dn}
    return {rule: getattr(base, rule)}


def _with_track_width(config: CVAConfig, straight: np.ndarray, base: CVAConfig, settings: CalibrationSettings,
                      names: str) -> tuple[CVAConfig, np.ndarray]:
    """``config`` with what follows from the track width measured on the Straight frames (with every rule but
    the one that needs it): the consistency width, the half width, and the stripe widths and turn offset of
    ``base`` scaled by it; and the widths measured.

    Raises:
        DatasetError: the expert finds both boundaries on none of the Straight frames.
    """
    fa = CVA(1, replace(config, min_track_px=0)).analyse(straight)
    both = (fa.left_px >= 0) & (fa.right_px > fa.left_px) & (fa.decision == STRAIGHT)
    if not both.any():
        raise DatasetError(f"{names}: the expert finds both track boundaries on none of the {len(straight)} "
                           f"Straight frames; the track width cannot be measured")
    widths = (fa.right_px - fa.left_px)[both]
    track_px = float(np.median(widths))
    scale = track_px / (2 * base.half_width_px)
    return replace(config, min_track_px=int(round(settings.min_track_fraction * track_px)),
                   # the firmware reports centres in half pixels: an offset it can represent
                   half_width_px=track_px / 2, turn_offset_px=round(2 * base.turn_offset_px * scale) / 2,
                   narrow_px=_scaled(base.narrow_px, scale), wide_px=_scaled(base.wide_px, scale)), widths


def _scaled(px: tuple[int, int], scale: float) -> tuple[int, int]:
    lo, hi = (max(1, int(round(v * scale))) for v in px)
    return lo, max(lo, hi)


def _score(score: ExpertScore) -> dict:
    return {"accuracy": score.accuracy, "frames": score.frames, "per_state": score.per_state()}


def write_calibration(calibration: Calibration, path: str | Path) -> Path:
    """Write ``calibration`` as JSON to ``path`` (atomically); return the path.

    Raises:
        StorageError: the file cannot be written.
    """
    from tinydrive.storage import write_json

    return write_json(path, {**calibration.to_json(), "written": time.strftime("%Y-%m-%dT%H:%M:%S%z")})


def load_calibration(path: str | Path) -> CVAConfig:
    """The expert's configuration in a calibration file (:meth:`CVAConfig.from_json`).

    Raises:
        ConfigError: the file is missing, not JSON, or a field is wrong (named with the file).
    """
    return CVAConfig.from_json(Path(path))


def _wrapped(path: str | Path) -> bool:
    """Whether the configuration file at ``path`` (already read once) is a calibration file, its configuration
    under ``"cva"``, rather than a bare configuration."""
    try:
        source = json.loads(Path(path).read_bytes())
    except (OSError, ValueError):
        return False
    return isinstance(source, dict) and "cva" in source


def expert_config(calibration: str | Path | None, input: str) -> CVAConfig:
    """The expert's configuration for lines of ``input`` (``"raw"`` or ``"published"``): the calibration file's,
    or the defaults without one.

    Raises:
        ConfigError: a bad calibration file (named with the field), or one fitted on the other kind of lines.
    """
    if calibration is None:
        return CVAConfig(input=input)
    config = load_calibration(calibration)
    if config.input != input:
        what = {"raw": "raw sensor values (fit the calibration on such lines, with --raw)",
                "published": "lines through the published lookup table (fit the calibration without --raw)"}
        field = "cva.input" if _wrapped(calibration) else "input"
        raise ConfigError(f"{printable(str(calibration))}: field '{field}' = {config.input!r}: expected "
                          f"{input!r}, the lines here are {what[input]}")
    return config
