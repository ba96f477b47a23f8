"""In-memory line-scan datasets: a split is a uint8 matrix plus labels.

A :class:`Dataset` is one recording set in the published layout (for example
Dset-1.0) or a combination of several (the paper's Dset-All). Each split holds

- ``lines``: ``(N, 143)`` uint8, one line scan per row, as stored;
- ``states``: ``(N,)`` int64 class indices (:data:`tinydrive.states.STATES`);
- ``files``: the file each row came from, relative to the dataset's parent
  folder (``Dset-1.0/test/Crossing/1430Image.jpeg``), as in the archives;
- ``frames``: the frame number in the file name (``-1`` where it has none),
  the order of the recording within its state.
"""

from __future__ import annotations

import hashlib
import re
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from tinydrive.errors import ConfigError, DatasetError, Problem
from tinydrive.states import LINE_WIDTH, NUM_STATES, STATES

#: Split folder names found in the published archives, and what they mean.
#: "traning" (sic) is how the Dset-2.0+I* archives spell it.
SPLIT_ALIASES: dict[str, str] = {
    "training": "training",
    "traning": "training",
    "train": "training",
    "test": "test",
    "validation": "validation",
    "val": "validation",
}
SPLITS: tuple[str, ...] = ("training", "validation", "test")

_DSET_NAME = re.compile(r"Dset-(?P<ms>\d+(?:\.\d+)?)(?:\+I(?P<phase>\d+))?", re.IGNORECASE)
_FRAME = re.compile(r"(\d+)Image\.jpe?g$", re.IGNORECASE)


def frame_number(filename: str) -> int:
    """Return the frame number in a published file name, or -1 if it has none.

    ``1430Image.jpeg`` -> 1430, ``1_0_3000Image.jpeg`` -> 3000,
    ``nullImage.jpeg`` -> -1.
    """
    match = _FRAME.search(filename)
    return int(match.group(1)) if match else -1


def name_metadata(name: str) -> dict[str, Any]:
    """Return what a dataset's folder name tells: acquisition time and phase.

    ``Dset-1.5`` -> ``{"acquisition_ms": 1.5}``;
    ``Dset-2.0+I2`` -> ``{"acquisition_ms": 2.0, "imitation_phase": 2}``.
    Unknown names give ``{}``.
    """
    match = _DSET_NAME.search(name)
    if not match:
        return {}
    meta: dict[str, Any] = {"acquisition_ms": float(match.group("ms"))}
    if match.group("phase"):
        meta["imitation_phase"] = int(match.group("phase"))
    return meta


def row_hashes(lines: np.ndarray) -> np.ndarray:
    """Return a 64-bit content hash per row (blake2b of the row's bytes).

    Equal rows give equal hashes; used for duplicate detection and for
    dropping test rows that leak from training data.
    """
    lines = np.ascontiguousarray(lines, dtype=np.uint8)
    out = np.empty(len(lines), dtype=np.uint64)
    for i, row in enumerate(lines):
        out[i] = int.from_bytes(hashlib.blake2b(row.tobytes(), digest_size=8).digest(), "little")
    return out


@dataclass
class Split:
    """The rows of one split (training, validation or test)."""

    lines: np.ndarray
    states: np.ndarray
    files: list[str]
    frames: np.ndarray

    def __post_init__(self) -> None:
        self.lines = np.ascontiguousarray(self.lines, dtype=np.uint8)
        self.states = np.asarray(self.states, dtype=np.int64)
        self.frames = np.asarray(self.frames, dtype=np.int64)
        n = len(self.lines)
        if self.lines.ndim != 2 or self.lines.shape[1] != LINE_WIDTH:
            raise ConfigError(f"lines has shape {self.lines.shape}: expected (N, {LINE_WIDTH})")
        if self.states.shape != (n,) or self.frames.shape != (n,) or len(self.files) != n:
            raise ConfigError(
                f"split columns disagree in length: lines {n}, states {len(self.states)}, "
                f"files {len(self.files)}, frames {len(self.frames)}"
            )
        if n and (self.states.min() < 0 or self.states.max() >= NUM_STATES):
            raise ConfigError(f"state indices must lie in 0..{NUM_STATES - 1}")

    def __len__(self) -> int:
        return len(self.lines)

    @classmethod
    def empty(cls) -> "Split":
        """Return a split with no rows."""
        return cls(np.zeros((0, LINE_WIDTH), np.uint8), np.zeros(0, np.int64), [], np.zeros(0, np.int64))

    def counts(self) -> dict[str, int]:
        """Return the number of rows per state name (states with none omitted)."""
        values = np.bincount(self.states, minlength=NUM_STATES)
        return {STATES[i]: int(c) for i, c in enumerate(values) if c}

    def select(self, mask_or_index: np.ndarray) -> "Split":
        """Return the rows chosen by a boolean mask or an index array."""
        idx = np.asarray(mask_or_index)
        if idx.dtype == bool:
            idx = np.flatnonzero(idx)
        return Split(self.lines[idx], self.states[idx], [self.files[i] for i in idx], self.frames[idx])

    def stream_order(self) -> np.ndarray:
        """Return row indices sorted by state, then frame number, then file.

        Frames of one state were recorded as one continuous run, so this is
        the order in which a streaming algorithm (the expert) should see them.
        """
        return np.array(
            sorted(range(len(self)), key=lambda i: (self.states[i], self.frames[i], self.files[i])),
            dtype=np.int64,
        )

    @staticmethod
    def concatenate(parts: list["Split"]) -> "Split":
        """Return the rows of several splits, in order."""
        if not parts:
            return Split.empty()
        return Split(
            np.concatenate([p.lines for p in parts]),
            np.concatenate([p.states for p in parts]),
            [f for p in parts for f in p.files],
            np.concatenate([p.frames for p in parts]),
        )


@dataclass
class Dataset:
    """A line-scan dataset in the published layout (or a combination of them).

    Attributes:
        name: the dataset's root folder name (``Dset-1.0``) or the name given
            to a combination (``Dset-All``).
        splits: canonical split name -> :class:`Split`.
        sources: one entry per loaded source: ``{"path", "name", "sha256",
            "split_folders", ...metadata}``; several for a combination.
        skipped: files left out by ``skip_bad`` loading, each with its reason.
    """

    name: str
    splits: dict[str, Split]
    sources: list[dict[str, Any]] = field(default_factory=list)
    skipped: list[Problem] = field(default_factory=list)

    @property
    def metadata(self) -> dict[str, Any]:
        """Return the metadata of a single-source dataset (``{}`` for a combination)."""
        if len(self.sources) == 1:
            return {k: v for k, v in self.sources[0].items() if k not in ("path", "name")}
        return {}

    def split(self, name: str) -> Split:
        """Return a split by name (``traning`` and ``train`` mean ``training``).

        Raises:
            DatasetError: if the dataset has no such split.
        """
        canonical = SPLIT_ALIASES.get(name, name)
        if canonical not in self.splits:
            where = ", ".join(s["path"] for s in self.sources) or self.name
            raise DatasetError(
                f"{where}: no {name!r} split; it has {', '.join(self.splits) or 'no splits'}"
            )
        return self.splits[canonical]

    def __repr__(self) -> str:
        parts = ", ".join(f"{k}={len(v)}" for k, v in self.splits.items())
        return f"Dataset({self.name!r}, {parts})"


def combine(datasets: list[Dataset], name: str | None = None) -> Dataset:
    """Return one dataset holding the rows of several, split by split.

    This is the paper's Dset-All: ``combine([d20, d15, d10], "Dset-All")``.
    Rows keep their source file names, so their origin stays visible.

    Raises:
        ConfigError: if ``datasets`` is empty.
    """
    if not datasets:
        raise ConfigError("combine needs at least one dataset")
    if len(datasets) == 1 and name is None:
        return datasets[0]
    split_names = [s for s in SPLITS if any(s in d.splits for d in datasets)]
    splits = {s: Split.concatenate([d.splits[s] for d in datasets if s in d.splits]) for s in split_names}
    return Dataset(
        name=name or ",".join(d.name for d in datasets),
        splits=splits,
        sources=[src for d in datasets for src in d.sources],
        skipped=[p for d in datasets for p in d.skipped],
    )


def mix(real: Dataset, sim: Dataset, fraction: float, seed: int = 0) -> Dataset:
    """Return ``real``'s training rows and simulated training rows that make up ``fraction`` of the whole.

    ``fraction`` is the share of simulated rows in the mixed training split: ``round(fraction * n_real /
    (1 - fraction))`` rows of ``sim``'s training split, drawn without replacement by ``seed`` (every row
    once, in whole repeats, when more are needed than it holds). Every real row is kept. The other splits
    are ``real``'s. Each simulated source records ``sim_mix: {fraction, seed, rows}`` (what a resumed
    training mixes again).

    Raises:
        ConfigError: ``fraction`` outside (0, 1), or either set without a training split.
    """
    if not 0.0 < fraction < 1.0:
        raise ConfigError(f"sim-mix fraction {fraction!r}: expected a share strictly between 0 and 1")
    for which, data in (("real", real), ("simulated", sim)):
        if "training" not in data.splits or not len(data.splits["training"]):
            raise ConfigError(f"sim-mix: the {which} data {data.name} has no training rows")
    real_rows, pool = real.splits["training"], sim.splits["training"]
    wanted = int(round(fraction * len(real_rows) / (1.0 - fraction)))
    rng = np.random.default_rng([seed, wanted])
    repeats, rest = divmod(wanted, len(pool))
    index = np.concatenate([np.arange(len(pool))] * repeats + [rng.permutation(len(pool))[:rest]])
    splits = dict(real.splits)
    splits["training"] = Split.concatenate([real_rows, pool.select(np.sort(index))])
    record = {"fraction": float(fraction), "seed": int(seed), "rows": wanted}
    return Dataset(name=f"{real.name}+sim{round(100 * fraction)}%", splits=splits,
                   sources=list(real.sources) + [{**src, "sim_mix": record} for src in sim.sources],
                   skipped=list(real.skipped) + list(sim.skipped))
