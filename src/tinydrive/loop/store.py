"""The sample store of the closed loop: every kept frame, in one SQLite file.

A frame the loop keeps (the paper: Cam-VNN frames where the student and the
expert disagree, labelled by the expert) is a row of ``samples``::

    id             INTEGER PRIMARY KEY   insertion order
    phase          TEXT                  the loop point that collected it ("+25%", ...)
    seed           INTEGER               the collection session's seed
    car            INTEGER               the car of the fleet
    step           INTEGER               the frame number of that car
    line           BLOB                  143 bytes: the Cam-VNN line as stored (uint8)
    expert_state   INTEGER               the expert's state (the label)
    student_state  INTEGER               what the deployed student said
    truth          INTEGER               the map's state (never a label: for reports)
    confidence     REAL                  the student's int8 logit margin (top - second)
    driver         TEXT                  who drove: "expert" or "student"
    exposure_ms    REAL                  Cam-VNN's exposure
    expert_exposure_ms REAL              Cam-CVA's exposure (its PID)
    light_dn_per_ms REAL                 the light level at that frame

Beside them, ``collection`` holds each loop point's position in its
collection (:class:`CollectPosition`: the session and the last frame of it
looked at, the frames visited so far), as JSON::

    phase          TEXT PRIMARY KEY      the loop point
    position       TEXT                  CollectPosition as JSON

The file runs in WAL mode and each batch of samples is one transaction with
the position it brings the collection to: a process killed at any moment
leaves every committed batch intact, no partial one, and a position that
says exactly which frames the committed samples came from, so a resumed
collection continues from there and equals an uninterrupted one sample for
sample. :meth:`SampleStore.check` runs ``PRAGMA integrity_check``.
"""

from __future__ import annotations

import hashlib
import json
import sqlite3
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import Iterable

import numpy as np

from tinydrive.data.dataset import Dataset, Split
from tinydrive.errors import RunError, printable
from tinydrive.states import LINE_WIDTH, NUM_STATES

#: Who may be at the wheel when a frame is collected.
DRIVERS = ("expert", "student")
STORE_FORMAT = "tinydrive-samples/1"

_SCHEMA = """
CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS samples (
    id INTEGER PRIMARY KEY,
    phase TEXT NOT NULL,
    seed INTEGER NOT NULL,
    car INTEGER NOT NULL,
    step INTEGER NOT NULL,
    line BLOB NOT NULL CHECK (length(line) = {width}),
    expert_state INTEGER NOT NULL CHECK (expert_state BETWEEN 0 AND {last}),
    student_state INTEGER NOT NULL CHECK (student_state BETWEEN 0 AND {last}),
    truth INTEGER NOT NULL CHECK (truth BETWEEN 0 AND {last}),
    confidence REAL NOT NULL,
    driver TEXT NOT NULL CHECK (driver IN ('expert', 'student')),
    exposure_ms REAL NOT NULL,
    expert_exposure_ms REAL NOT NULL,
    light_dn_per_ms REAL NOT NULL
);
CREATE INDEX IF NOT EXISTS samples_phase ON samples (phase);
CREATE TABLE IF NOT EXISTS collection (phase TEXT PRIMARY KEY, position TEXT NOT NULL);
""".format(width=LINE_WIDTH, last=NUM_STATES - 1)

_COLUMNS = ("phase", "seed", "car", "step", "line", "expert_state", "student_state", "truth", "confidence",
            "driver", "exposure_ms", "expert_exposure_ms", "light_dn_per_ms")


@dataclass
class CollectPosition:
    """Where a loop point's collection stands, committed with every batch it stores.

    Attributes:
        session: the collection session in progress (0, 1, ...; each one a fresh fleet).
        frame: the last frame of that session looked at (-1: none yet); every frame up to
            it is counted below and its kept samples are in the store.
        visited: frames looked at on track, over all sessions.
        off_track: frames looked at while off the track (never kept).
        student_frames: frames where the student drove (student and DAgger drivers).
    """

    session: int = 0
    frame: int = -1
    visited: int = 0
    off_track: int = 0
    student_frames: int = 0

    @property
    def sessions(self) -> int:
        """The sessions started so far."""
        return self.session + (1 if self.frame >= 0 else 0)

    def to_json(self) -> str:
        """The position as a JSON text."""
        return json.dumps(asdict(self), sort_keys=True)

    @classmethod
    def from_json(cls, text: str, where: str) -> "CollectPosition":
        """Read a position written by :meth:`to_json`.

        Raises:
            RunError: not such a position (``where`` names the store and phase).
        """
        try:
            data = json.loads(text)
            names = {f.name for f in fields(cls)}
            if not isinstance(data, dict) or set(data) != names or not all(
                    type(v) is int for v in data.values()):
                raise ValueError(f"expected integer fields {', '.join(sorted(names))}")
            position = cls(**data)
            if position.session < 0 or position.frame < -1 or min(position.visited, position.off_track,
                                                                   position.student_frames) < 0:
                raise ValueError("expected counts of 0 or more")
        except ValueError as exc:
            raise RunError(f"{where}: not a collection position ({exc})") from None
        return position


@dataclass
class SampleBatch:
    """Frames to keep, as arrays of equal length (one row each); see the module docstring for the fields."""

    lines: np.ndarray
    expert_state: np.ndarray
    student_state: np.ndarray
    truth: np.ndarray
    confidence: np.ndarray
    driver: np.ndarray
    car: np.ndarray
    step: np.ndarray
    exposure_ms: np.ndarray
    expert_exposure_ms: np.ndarray
    light_dn_per_ms: np.ndarray

    def __len__(self) -> int:
        return len(self.lines)

    def select(self, keep: np.ndarray) -> "SampleBatch":
        """Return the rows where ``keep`` is True (or the indices it lists)."""
        return SampleBatch(**{name: np.asarray(value)[keep] for name, value in vars(self).items()})


def samples_batch(received) -> SampleBatch:
    """The SAMPLEs a car's controller sent, each with what the world added (a
    :class:`~tinydrive.car.qemu.ReceivedSample`: the message, its step, truth, light), as a batch."""
    rows = [r.sample for r in received]
    return SampleBatch(lines=np.frombuffer(b"".join(s.pixels for s in rows), dtype=np.uint8).reshape(len(rows), -1),
                       expert_state=np.array([s.expert_state for s in rows], dtype=np.int64),
                       student_state=np.array([s.student_state for s in rows], dtype=np.int64),
                       truth=np.array([r.truth for r in received], dtype=np.int64),
                       confidence=np.array([s.confidence for s in rows], dtype=np.float64),
                       driver=np.array(["student" if s.driver else "expert" for s in rows]),
                       car=np.array([s.car for s in rows], dtype=np.int64),
                       step=np.array([r.step for r in received], dtype=np.int64),
                       exposure_ms=np.array([s.exposure_ms for s in rows], dtype=np.float32),
                       expert_exposure_ms=np.array([s.expert_exposure_ms for s in rows], dtype=np.float32),
                       light_dn_per_ms=np.array([r.light_dn_per_ms for r in received], dtype=np.float32))



@dataclass
class Samples:
    """Rows read back from the store (arrays, in insertion order)."""

    lines: np.ndarray
    expert_state: np.ndarray
    student_state: np.ndarray
    truth: np.ndarray
    phase: list[str]
    driver: list[str]

    def __len__(self) -> int:
        return len(self.lines)

    def split(self) -> Split:
        """Return the rows as a training split labelled by the expert (file names ``<id>Image.jpeg``)."""
        frames = np.arange(len(self))
        return Split(self.lines, self.expert_state, [f"{i}Image.jpeg" for i in frames], frames)


class SampleStore:
    """The loop's samples in one SQLite file (created if absent and ``create`` is True; ``readonly``: opened
    for reading only, never written).

    Raises:
        RunError: the file is missing (``create=False``), is not a sample store, is damaged, or
            cannot be opened.
    """

    def __init__(self, path: str | Path, create: bool = True, readonly: bool = False):
        self.path = Path(path)
        where = printable(str(self.path))
        if (readonly or not create) and not self.path.is_file():
            raise RunError(f"{where}: missing; the run's sample store is gone (every collected sample is in it), "
                           "so nothing can be resumed or exported from it: restore the file, or start a new run")
        try:
            if readonly:  # read, never written (loop export; a copy on read-only media)
                self._db = sqlite3.connect(f"{self.path.resolve().as_uri()}?mode=ro", uri=True,
                                           isolation_level=None, timeout=30.0)
                row = self._db.execute("SELECT value FROM meta WHERE key = 'format'").fetchone()
            else:
                self._db = sqlite3.connect(self.path, isolation_level=None, timeout=30.0)
                self._db.execute("PRAGMA journal_mode=WAL")
                self._db.execute("PRAGMA synchronous=FULL")
                self._db.executescript(_SCHEMA)
                row = self._db.execute("SELECT value FROM meta WHERE key = 'format'").fetchone()
                if row is None:
                    self._db.execute("INSERT INTO meta VALUES ('format', ?)", (STORE_FORMAT,))
            if row is not None and row[0] != STORE_FORMAT:
                raise RunError(f"{where}: format {row[0]!r}, expected {STORE_FORMAT!r}")
        except sqlite3.DatabaseError as exc:
            raise RunError(f"{where}: not a readable sample store ({exc})") from None

    def close(self) -> None:
        """Close the database (committed samples are on disk)."""
        self._db.close()

    def __enter__(self) -> "SampleStore":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def check(self) -> None:
        """Run ``PRAGMA integrity_check``.

        Raises:
            RunError: the file is damaged (the message quotes SQLite's first finding).
        """
        try:
            result = self._db.execute("PRAGMA integrity_check").fetchall()
        except sqlite3.DatabaseError as exc:
            raise RunError(f"{printable(str(self.path))}: damaged ({exc})") from None
        if result != [("ok",)]:
            raise RunError(f"{printable(str(self.path))}: damaged (integrity_check: {result[0][0]})")

    def add(self, phase: str, seed: int, batch: SampleBatch, position: CollectPosition | None = None) -> int:
        """Append a batch and (if given) the collection's new ``position`` in one transaction (all of it or
        nothing); return the rows added.

        Raises:
            RunError: a value is out of range (state, driver, line width) or the disk refused the write.
        """
        if len(batch) == 0:
            if position is not None:
                self.save_position(phase, position)
            return 0
        lines = np.ascontiguousarray(batch.lines, dtype=np.uint8)
        if lines.ndim != 2 or lines.shape[1] != LINE_WIDTH:
            raise RunError(f"{printable(str(self.path))}: lines of shape {lines.shape}, expected (N, {LINE_WIDTH})")
        rows = zip([phase] * len(batch), [int(seed)] * len(batch), map(int, batch.car), map(int, batch.step),
                   (bytes(line) for line in lines), map(int, batch.expert_state), map(int, batch.student_state),
                   map(int, batch.truth), map(float, batch.confidence), map(str, batch.driver),
                   map(float, batch.exposure_ms), map(float, batch.expert_exposure_ms),
                   map(float, batch.light_dn_per_ms))
        try:
            with self._db:  # one transaction
                self._db.execute("BEGIN IMMEDIATE")
                self._db.executemany(f"INSERT INTO samples ({', '.join(_COLUMNS)}) VALUES "
                                     f"({', '.join('?' * len(_COLUMNS))})", rows)
                if position is not None:
                    self._put_position(phase, position)
        except sqlite3.IntegrityError as exc:
            raise RunError(f"{printable(str(self.path))}: refused a sample batch of phase {phase!r} ({exc}); "
                           "nothing of it was stored") from None
        except sqlite3.OperationalError as exc:
            raise RunError(f"{printable(str(self.path))}: could not store a batch of phase {phase!r} ({exc}); "
                           "the samples committed before are intact") from None
        return len(batch)

    def _put_position(self, phase: str, position: CollectPosition) -> None:
        self._db.execute("INSERT INTO collection (phase, position) VALUES (?, ?) ON CONFLICT (phase) "
                         "DO UPDATE SET position = excluded.position", (phase, position.to_json()))

    def save_position(self, phase: str, position: CollectPosition) -> None:
        """Record where ``phase``'s collection stands (its own transaction).

        Raises:
            RunError: the disk refused the write (the position committed before is intact).
        """
        try:
            with self._db:
                self._db.execute("BEGIN IMMEDIATE")
                self._put_position(phase, position)
        except sqlite3.OperationalError as exc:
            raise RunError(f"{printable(str(self.path))}: could not store the collection position of phase "
                           f"{phase!r} ({exc}); the samples committed before are intact") from None

    def position(self, phase: str) -> CollectPosition | None:
        """Return where ``phase``'s collection stands, or None if it never started.

        Raises:
            RunError: the stored position is not one (named).
        """
        try:
            row = self._db.execute("SELECT position FROM collection WHERE phase = ?", (phase,)).fetchone()
        except sqlite3.OperationalError:  # read-only, a store of an older tinydrive (no collection table)
            return None
        if row is None:
            return None
        return CollectPosition.from_json(row[0], f"{printable(str(self.path))}: collection of phase {phase!r}")

    def count(self, phases: Iterable[str] | None = None) -> int:
        """Return the number of samples (of ``phases`` only, if given)."""
        if phases is None:
            return int(self._db.execute("SELECT count(*) FROM samples").fetchone()[0])
        phases = list(phases)
        if not phases:
            return 0
        marks = ", ".join("?" * len(phases))
        return int(self._db.execute(f"SELECT count(*) FROM samples WHERE phase IN ({marks})", phases).fetchone()[0])

    def counts(self) -> dict[str, int]:
        """Return the number of samples per phase."""
        return {p: int(n) for p, n in self._db.execute("SELECT phase, count(*) FROM samples GROUP BY phase")}

    def read(self, phases: Iterable[str] | None = None) -> Samples:
        """Return the samples (of ``phases`` only, if given), in insertion order."""
        query = "SELECT line, expert_state, student_state, truth, phase, driver FROM samples"
        args: list[str] = []
        if phases is not None:
            args = list(phases)
            if not args:
                return Samples(np.zeros((0, LINE_WIDTH), np.uint8), *(np.zeros(0, np.int64),) * 3, [], [])
            query += f" WHERE phase IN ({', '.join('?' * len(args))})"
        rows = self._db.execute(query + " ORDER BY id", args).fetchall()
        if not rows:
            return Samples(np.zeros((0, LINE_WIDTH), np.uint8), *(np.zeros(0, np.int64),) * 3, [], [])
        lines = np.frombuffer(b"".join(r[0] for r in rows), dtype=np.uint8).reshape(-1, LINE_WIDTH).copy()
        ints = np.array([r[1:4] for r in rows], dtype=np.int64)
        return Samples(lines, ints[:, 0], ints[:, 1], ints[:, 2], [r[4] for r in rows], [r[5] for r in rows])

    def dataset(self, phases: Iterable[str] | None = None, name: str = "loop-samples") -> Dataset:
        """Return the samples as a dataset with one training split labelled by the expert.

        Its source's ``sha256`` hashes the lines and labels, so a training on it
        resumes only on the same samples.
        """
        split = self.read(phases).split()
        digest = hashlib.sha256(split.lines.tobytes() + split.states.astype("<i8").tobytes()).hexdigest()
        return Dataset(name=name, splits={"training": split},
                       sources=[{"path": str(self.path), "name": name, "kind": "sample-store", "sha256": digest,
                                 "rows": {"training": len(split)}}])
