"""Read the published layout from a folder or straight from a .tar.gz.

Layout (data README): ``ROOT/{training|traning|test}/<State>/<n>Image.jpeg``,
each file an 8-bit grayscale JPEG of 143 x 1 pixels. ``PATH`` may be the
``ROOT`` folder itself, a folder holding exactly one ``ROOT``, or an archive
(``.tar``, ``.tar.gz``, ``.tgz``) whose members start with ``ROOT/``.

Reading happens in two steps: :func:`scan` decodes every file it can and
records every problem it meets (it never stops at the first), and
:func:`load_dataset` turns a scan into a :class:`~tinydrive.data.dataset.Dataset`,
refusing any problem unless ``skip_bad`` is set, in which case every skipped
file is kept in ``Dataset.skipped`` with its reason. Scans are cached by the
content's SHA-256, so a second load reads one ``.npz`` instead of decoding.
"""

from __future__ import annotations

import hashlib
import io
import json
import os
import tarfile
import tempfile
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterable

import numpy as np
from PIL import Image, UnidentifiedImageError

from tinydrive.data.dataset import (
    SPLIT_ALIASES,
    SPLITS,
    Dataset,
    Split,
    frame_number,
    name_metadata,
)
from tinydrive.errors import DatasetError, Problem
from tinydrive.paths import cache_dir
from tinydrive.states import LINE_WIDTH, STATE_INDEX, STATES

#: Bump when the scan result's meaning or the cache format changes.
SCAN_FORMAT = 1
EXPECTED_IMAGE = f"an 8-bit grayscale {LINE_WIDTH}x1 JPEG"
EXPECTED_LAYOUT = "ROOT/{training|traning|test}/<State>/<n>Image.jpeg"
ARCHIVE_SUFFIXES = (".tar.gz", ".tgz", ".tar")


@dataclass
class LoadConfig:
    """How datasets are read.

    Attributes:
        skip_bad: load the good files and list the bad ones in
            ``Dataset.skipped`` instead of raising.
        cache: reuse (and write) decoded scans keyed by content hash.
        cache_dir: where cached scans live; default ``$TINYDRIVE_CACHE`` or
            ``~/.cache/tinydrive``.
    """

    skip_bad: bool = False
    cache: bool = True
    cache_dir: Path | None = None

    def resolved_cache_dir(self) -> Path:
        """Return the cache folder this configuration uses."""
        return Path(self.cache_dir) if self.cache_dir is not None else cache_dir()


@dataclass
class ScanResult:
    """Everything one pass over a source found: decoded rows and problems.

    ``rows`` maps canonical split name to a :class:`Split` of the files that
    decoded; ``problems`` are bad files (skippable); ``tree_problems`` are
    faults of the layout as a whole (a state missing from one split, ...),
    which no option skips.
    """

    name: str
    sha256: str
    kind: str
    split_folders: dict[str, str]
    rows: dict[str, Split]
    problems: list[Problem] = field(default_factory=list)
    tree_problems: list[Problem] = field(default_factory=list)
    path: str = ""


# --------------------------------------------------------------------------
# sources


def _archive_stem(path: Path) -> str:
    name = path.name
    for suffix in ARCHIVE_SUFFIXES:
        if name.lower().endswith(suffix):
            return name[: -len(suffix)]
    return path.stem


def _is_archive(path: Path) -> bool:
    return path.is_file() and (path.name.lower().endswith(ARCHIVE_SUFFIXES) or tarfile.is_tarfile(path))


def _file_sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            digest.update(chunk)
    return digest.hexdigest()


def _read_folder(path: Path) -> tuple[list[tuple[str, bytes]], list[Problem]]:
    """Return (relative posix path, bytes) of every file under ``path``, sorted."""
    entries: list[tuple[str, bytes]] = []
    problems: list[Problem] = []
    for dirpath, dirnames, filenames in os.walk(path):
        dirnames.sort()
        rel_dir = Path(dirpath).relative_to(path).as_posix()
        for fname in sorted(filenames):
            rel = fname if rel_dir == "." else f"{rel_dir}/{fname}"
            full = Path(dirpath) / fname
            try:
                entries.append((rel, full.read_bytes()))
            except OSError as exc:
                problems.append(Problem(str(full), f"cannot be read ({exc.strerror or exc})"))
    return entries, problems


def _read_archive(path: Path) -> tuple[list[tuple[str, bytes]], list[Problem]]:
    """Return (member name, bytes) of every regular file in a tar archive."""
    entries: list[tuple[str, bytes]] = []
    problems: list[Problem] = []
    try:
        with tarfile.open(path, "r:*") as tf:
            for member in tf:
                name = member.name.removeprefix("./")
                if member.isdir():
                    continue
                if not member.isfile():
                    problems.append(Problem(f"{path}:{name}", "not a regular file (link or device) in the archive"))
                    continue
                fh = tf.extractfile(member)
                entries.append((name, fh.read() if fh else b""))
    except (tarfile.TarError, EOFError, zlib.error, OSError) as exc:
        raise DatasetError(
            f"{path}: the archive is corrupt or truncated ({exc}); expected a .tar or .tar.gz "
            f"holding {EXPECTED_LAYOUT}"
        ) from exc
    entries.sort(key=lambda e: e[0])
    return entries, problems


def _content_sha256(entries: Iterable[tuple[str, bytes]]) -> str:
    digest = hashlib.sha256()
    for rel, data in entries:
        digest.update(rel.encode())
        digest.update(b"\0")
        digest.update(len(data).to_bytes(8, "little"))
        digest.update(data)
    return digest.hexdigest()


# --------------------------------------------------------------------------
# decoding


def decode_line(data: bytes) -> np.ndarray:
    """Decode one published image file into a ``(143,)`` uint8 line.

    Raises:
        ValueError: with the reason the bytes are not an 8-bit grayscale
            143x1 JPEG (empty, not an image, wrong format, mode or size,
            corrupt or truncated).
    """
    if not data:
        raise ValueError(f"empty file (0 bytes): expected {EXPECTED_IMAGE}")
    try:
        image = Image.open(io.BytesIO(data))
    except UnidentifiedImageError:
        raise ValueError(f"not an image file: expected {EXPECTED_IMAGE}") from None
    except OSError as exc:
        raise ValueError(f"corrupt image header ({exc}): expected {EXPECTED_IMAGE}") from None
    if image.format != "JPEG":
        raise ValueError(f"{image.format} image: expected {EXPECTED_IMAGE}")
    if image.mode != "L":
        bands = len(image.getbands())
        raise ValueError(f"mode {image.mode} ({bands} channels): expected 8-bit grayscale (mode L)")
    width, height = image.size
    if (width, height) != (LINE_WIDTH, 1):
        raise ValueError(f"size {width}x{height} (width x height): expected {LINE_WIDTH}x1")
    try:
        image.load()
    except (OSError, SyntaxError, ValueError) as exc:
        raise ValueError(f"corrupt or truncated JPEG ({exc})") from None
    return np.asarray(image, dtype=np.uint8).reshape(LINE_WIDTH)


# --------------------------------------------------------------------------
# scanning


def _find_root(entries: list[tuple[str, bytes]], path: Path, kind: str) -> tuple[str, list[tuple[str, bytes]], bool]:
    """Return the root name, the entries as ``ROOT/...`` paths, and whether ROOT was added.

    ROOT is added when ``path`` is the dataset root itself (or an archive
    whose members start with the split folders).
    """
    if not entries:
        raise DatasetError(f"{path}: holds no files; expected {EXPECTED_LAYOUT}")
    first = {rel.split("/", 1)[0] for rel, _ in entries if "/" in rel}
    if first & set(SPLIT_ALIASES):
        name = path.name if kind == "folder" else _archive_stem(path)
        return name, [(f"{name}/{rel}", data) for rel, data in entries], True
    top = {rel.split("/", 1)[0] for rel, _ in entries}
    if len(top) == 1 and first:
        (name,) = top
        second = {rel.split("/")[1] for rel, _ in entries if rel.count("/") >= 2}
        if second & set(SPLIT_ALIASES):
            return name, entries, False
    raise DatasetError(
        f"{path}: no split folder (training, traning or test) found; holds {', '.join(sorted(top)[:8])}; "
        f"expected {EXPECTED_LAYOUT}"
    )


#: Files a dataset root may hold beside its split folders; they are not images.
SIDECAR_FILES = frozenset({"manifest.csv", "generate.json", "README.md", "README.txt", "README"})


def _scan_entries(entries: list[tuple[str, bytes]], name: str, locate: Callable[[str], str]) -> ScanResult:
    """Decode every entry ``ROOT/split/State/file`` and collect every problem.

    ``locate`` turns a ``ROOT/...`` path into the name a user finds the file
    by (its path on disk, or ``archive:member``).
    """
    problems: list[Problem] = []
    split_folders: dict[str, str] = {}
    columns: dict[str, tuple[list, list, list, list]] = {}
    for rel, data in entries:
        parts = rel.split("/")
        if len(parts) == 2 and parts[1] in SIDECAR_FILES:
            continue  # the dataset's own description (tinydrive sim generate writes these)
        if len(parts) != 4:
            problems.append(Problem(locate(rel), f"file outside a state folder: expected {EXPECTED_LAYOUT}"))
            continue
        _, split_folder, state_folder, fname = parts
        split = SPLIT_ALIASES.get(split_folder)
        if split is None:
            problems.append(
                Problem(locate(rel), f"unknown split folder {split_folder!r}: expected training (or traning), "
                        "validation or test")
            )
            continue
        if split_folders.setdefault(split, split_folder) != split_folder:
            problems.append(
                Problem(locate(rel), f"split {split!r} appears twice, as {split_folders[split]!r} and "
                        f"{split_folder!r}: expected one folder per split")
            )
            continue
        if state_folder not in STATE_INDEX:
            problems.append(
                Problem(locate(rel), f"unknown state folder {state_folder!r}: expected one of {', '.join(STATES)}")
            )
            continue
        try:
            line = decode_line(data)
        except ValueError as exc:
            problems.append(Problem(locate(rel), str(exc)))
            continue
        cols = columns.setdefault(split, ([], [], [], []))
        cols[0].append(line)
        cols[1].append(STATE_INDEX[state_folder])
        cols[2].append(rel)
        cols[3].append(frame_number(fname))

    rows = {}
    for split in SPLITS:
        if split in columns:
            lines, states, files, frames = columns[split]
            rows[split] = Split(np.stack(lines), np.array(states), files, np.array(frames))
    return ScanResult(name=name, sha256="", kind="", split_folders=split_folders, rows=rows, problems=problems)


def _tree_problems(scan: ScanResult, locate: Callable[[str], str]) -> list[Problem]:
    """Return the layout faults: no images, or splits that disagree on their states."""
    if not any(len(s) for s in scan.rows.values()):
        return [Problem(locate(scan.name), f"no readable images; expected {EXPECTED_LAYOUT}")]
    present = {split: set(split_rows.counts()) for split, split_rows in scan.rows.items()}
    every = set().union(*present.values())
    found: list[Problem] = []
    for split, states in present.items():
        for state in sorted(every - states, key=STATE_INDEX.get):
            others = ", ".join(
                f"{scan.rows[o].counts()[state]} in {o}" for o in present if state in present[o]
            )
            folder = f"{scan.name}/{scan.split_folders[split]}/{state}"
            found.append(
                Problem(locate(folder), f"state {state} has no images in split {split} but {others}: "
                        "every split must hold the same states")
            )
    return found


def scan(path: str | Path, config: LoadConfig | None = None) -> ScanResult:
    """Decode every image under ``path`` and record every problem found.

    Uses (and fills) the content-hash cache when ``config.cache`` is set;
    only scans without any problem are cached.

    Raises:
        DatasetError: only when ``path`` cannot be read as a dataset at all
            (missing, not a folder or archive, corrupt archive, no split
            folders); bad files are reported in the result instead.
    """
    config = config or LoadConfig()
    path = Path(path)
    if not path.exists():
        raise DatasetError(f"{path}: no such file or folder; expected a dataset folder or .tar.gz archive")
    entries: list[tuple[str, bytes]] | None
    if path.is_dir():
        kind = "folder"
        entries, read_problems = _read_folder(path)
        sha = _content_sha256(entries)
    elif _is_archive(path):
        kind = "archive"
        sha = _file_sha256(path)
        entries, read_problems = None, []
    else:
        raise DatasetError(f"{path}: neither a folder nor a .tar/.tar.gz archive; expected {EXPECTED_LAYOUT}")

    cache_file = config.resolved_cache_dir() / f"scan-v{SCAN_FORMAT}-{sha}.npz" if config.cache else None
    result = _read_cache(cache_file) if cache_file and not read_problems else None
    if result is None:
        if entries is None:
            entries, read_problems = _read_archive(path)
        name, rooted, added = _find_root(entries, path, kind)
        if kind == "archive":
            def locate(rel: str) -> str:
                return f"{path}:{rel}"
        else:
            base = path.parent if added else path

            def locate(rel: str) -> str:
                return str(base / rel)
        result = _scan_entries(rooted, name, locate)
        result.problems = read_problems + result.problems
        result.sha256, result.kind = sha, kind
        result.tree_problems = _tree_problems(result, locate)
        if cache_file and not result.problems and not result.tree_problems:
            _write_cache(cache_file, result)
    result.path = str(path)
    return result


# --------------------------------------------------------------------------
# cache (numpy .npz, loaded with allow_pickle=False: no pickle anywhere)


def _write_cache(cache_file: Path, result: ScanResult) -> None:
    splits = list(result.rows)
    meta = {
        "format": SCAN_FORMAT,
        "name": result.name,
        "sha256": result.sha256,
        "kind": result.kind,
        "split_folders": result.split_folders,
        "splits": splits,
        "sizes": [len(result.rows[s]) for s in splits],
        "files": [f for s in splits for f in result.rows[s].files],
    }
    arrays = {
        "lines": np.concatenate([result.rows[s].lines for s in splits]),
        "states": np.concatenate([result.rows[s].states for s in splits]),
        "frames": np.concatenate([result.rows[s].frames for s in splits]),
        "meta": np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8),
    }
    try:
        cache_file.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=cache_file.parent, suffix=".tmp")
        with os.fdopen(fd, "wb") as fh:
            np.savez(fh, **arrays)
        os.replace(tmp, cache_file)
    except OSError:
        # A read-only or full cache folder must not break loading.
        pass


def _read_cache(cache_file: Path) -> ScanResult | None:
    if not cache_file.is_file():
        return None
    try:
        with np.load(cache_file, allow_pickle=False) as npz:
            meta = json.loads(npz["meta"].tobytes().decode())
            lines, states, frames = npz["lines"], npz["states"], npz["frames"]
        if meta.get("format") != SCAN_FORMAT:
            return None
        rows, start = {}, 0
        for split, size in zip(meta["splits"], meta["sizes"]):
            sl = slice(start, start + size)
            rows[split] = Split(lines[sl], states[sl], meta["files"][sl], frames[sl])
            start += size
        return ScanResult(
            name=meta["name"],
            sha256=meta["sha256"],
            kind=meta["kind"],
            split_folders=meta["split_folders"],
            rows=rows,
        )
    except (OSError, ValueError, KeyError, json.JSONDecodeError):
        return None  # a damaged cache entry is rebuilt, never trusted


# --------------------------------------------------------------------------
# loading


def load_dataset(path: str | Path, config: LoadConfig | None = None) -> Dataset:
    """Load one dataset (folder or archive) in the published layout.

    Returns:
        a :class:`Dataset` whose ``sources`` record the path, content
        SHA-256, split folder names and what the name tells (acquisition
        time, imitation phase).

    Raises:
        DatasetError: listing every bad file (unless ``config.skip_bad``)
            and every layout fault (always).
    """
    config = config or LoadConfig()
    result = scan(path, config)
    if result.problems and not config.skip_bad:
        raise DatasetError(
            f"{path}: {len(result.problems)} bad file(s) (use --skip-bad to load the rest)", result.problems
        )
    if result.tree_problems:
        raise DatasetError(f"{path}: the splits do not fit together", result.tree_problems)
    source: dict[str, Any] = {
        "path": str(Path(path).resolve()),
        "name": result.name,
        "kind": result.kind,
        "sha256": result.sha256,
        "split_folders": result.split_folders,
        "rows": {s: len(r) for s, r in result.rows.items()},
        **name_metadata(result.name),
    }
    return Dataset(name=result.name, splits=result.rows, sources=[source], skipped=list(result.problems))


def load_datasets(paths: list[str | Path], config: LoadConfig | None = None, name: str | None = None) -> Dataset:
    """Load several datasets and combine them split by split (the paper's Dset-All).

    Raises:
        DatasetError: as :func:`load_dataset`, for the first path that fails.
    """
    from tinydrive.data.dataset import combine

    return combine([load_dataset(p, config) for p in paths], name=name)
