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
from tinydrive.errors import DatasetError, Problem, TinydriveError, printable
from tinydrive.paths import cache_dir
from tinydrive.states import LINE_WIDTH, STATE_INDEX, STATES
from tinydrive.storage import INCOMPLETE_MARKER, discard, file_sha256, os_reason, verified, write_verified

#: Bump when the scan result's meaning or the cache format changes.
SCAN_FORMAT = 2
EXPECTED_IMAGE = f"an 8-bit grayscale {LINE_WIDTH}x1 JPEG"
EXPECTED_LAYOUT = "ROOT/{training|traning|test}/<State>/<n>Image.jpeg"
#: The largest image file read: a 143x1 JPEG is a few hundred bytes, so anything near this is not one,
#: and refusing it by its size keeps a hostile archive from filling the memory.
MAX_IMAGE_BYTES = 1 << 20
#: The largest sidecar file (``manifest.csv`` of a generated set: about 100 bytes per image).
MAX_SIDECAR_BYTES = 256 << 20
ARCHIVE_SUFFIXES = (".tar.gz", ".tgz", ".tar")
#: Files a dataset root may hold beside its split folders; they are not images.
SIDECAR_FILES = frozenset({"manifest.csv", "generate.json", "README.md", "README.txt", "README"})


@dataclass
class LoadConfig:
    """How datasets are read.

    Attributes:
        skip_bad: load the good files and list the bad ones in
            ``Dataset.skipped`` instead of raising.
        cache: reuse (and write) decoded scans keyed by content hash.
        cache_dir: where cached scans live; default ``$TINYDRIVE_CACHE`` or
            ``~/.cache/tinydrive``.
        allow_missing_states: load a set whose splits lack some of the
            seven states (recorded in its source as ``missing_states``)
            instead of raising.
    """

    skip_bad: bool = False
    cache: bool = True
    cache_dir: Path | None = None
    allow_missing_states: bool = False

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
    root_added: bool = False
    locate: Callable[[str], str] | None = field(default=None, repr=False)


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


def _utf8(name: str) -> bool:
    """True when a file name (as the OS gave it, surrogate-escaped) is valid UTF-8."""
    try:
        name.encode("utf-8")
        return True
    except UnicodeEncodeError:
        return False


def _size_limit(rel: str) -> int:
    """The largest file accepted at ``rel``: an image, or a sidecar at the root."""
    return MAX_SIDECAR_BYTES if rel.count("/") <= 1 and rel.rsplit("/", 1)[-1] in SIDECAR_FILES else MAX_IMAGE_BYTES


def _too_large(size: int, limit: int) -> str:
    return (f"{size:,} bytes: larger than the {limit:,} bytes accepted (a {LINE_WIDTH}x1 JPEG is a few hundred "
            "bytes); not read")


def _read_folder(path: Path) -> tuple[list[tuple[str, bytes]], list[Problem], list[Problem]]:
    """Return (relative posix path, bytes) of every file under ``path``, sorted; bad files; symlink loops.

    Symbolic links to folders are followed like folders (a link back to a
    folder on the way down is a loop, reported and not entered); a link
    that leads nowhere, an unreadable or oversized file and a name that is
    not UTF-8 are bad files, named with their reason.
    """
    entries: list[tuple[str, bytes]] = []
    problems: list[Problem] = []
    loops: list[Problem] = []

    def visit(folder: Path, rel_dir: str, ancestors: dict[tuple[int, int], Path]) -> None:
        try:
            items = sorted(os.scandir(folder), key=lambda e: e.name)
        except OSError as exc:
            problems.append(Problem(printable(str(folder)), f"folder cannot be listed ({os_reason(exc)})"))
            return
        for item in items:
            full = folder / item.name
            rel = item.name if not rel_dir else f"{rel_dir}/{item.name}"
            if not _utf8(item.name):
                problems.append(Problem(printable(str(full)), "file name is not valid UTF-8: rename it"))
                continue
            try:
                is_dir = item.is_dir(follow_symlinks=True)
            except OSError:
                is_dir = False
            if is_dir:
                try:
                    st = os.stat(full)
                except OSError as exc:
                    problems.append(Problem(str(full), f"folder cannot be read ({os_reason(exc)})"))
                    continue
                key = (st.st_dev, st.st_ino)
                if key in ancestors:
                    loops.append(Problem(str(full), f"symbolic link loop: leads back to {ancestors[key]}, which "
                                         "holds it; not followed"))
                    continue
                visit(full, rel, {**ancestors, key: full})
                continue
            try:
                size = os.stat(full).st_size
            except FileNotFoundError:
                target = os.readlink(full) if item.is_symlink() else "?"
                problems.append(Problem(str(full), f"symbolic link to {target}, which does not exist"))
                continue
            except OSError as exc:
                problems.append(Problem(str(full), f"cannot be read ({os_reason(exc)})"))
                continue
            limit = _size_limit(rel)
            if size > limit:
                problems.append(Problem(str(full), _too_large(size, limit)))
                continue
            try:
                entries.append((rel, full.read_bytes()))
            except OSError as exc:
                problems.append(Problem(str(full), f"cannot be read ({os_reason(exc)})"))

    root = os.stat(path)
    visit(path, "", {(root.st_dev, root.st_ino): path})
    return entries, problems, loops


def _read_archive(path: Path) -> tuple[list[tuple[str, bytes]], list[Problem]]:
    """Return (member name, bytes) of every regular file in a tar archive.

    A member larger than an image can be is refused by its header's size,
    before any of it is read.
    """
    entries: list[tuple[str, bytes]] = []
    problems: list[Problem] = []
    try:
        with tarfile.open(path, "r:*") as tf:
            for member in tf:
                name = member.name.removeprefix("./")
                where = f"{path}:{printable(name)}"
                if member.isdir():
                    continue
                if not _utf8(name):
                    problems.append(Problem(where, "member name is not valid UTF-8"))
                    continue
                if not member.isfile():
                    problems.append(Problem(where, "not a regular file (link or device) in the archive"))
                    continue
                limit = _size_limit(name)
                if member.size > limit:
                    problems.append(Problem(where, _too_large(member.size, limit)))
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
        digest.update(rel.encode("utf-8", "surrogateescape"))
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
    """Return the layout faults no option skips: a set without a single readable image."""
    if not any(len(s) for s in scan.rows.values()):
        return [Problem(locate(scan.name), f"no readable images; expected {EXPECTED_LAYOUT}")]
    return []


def missing_states(scan: ScanResult) -> dict[str, list[str]]:
    """Return, per split, the states of the seven it holds no image of (splits with all seven omitted)."""
    out = {}
    for split, rows in scan.rows.items():
        have = rows.counts()
        lacking = [state for state in STATES if state not in have]
        if lacking:
            out[split] = lacking
    return out


def state_problems(scan: ScanResult) -> list[Problem]:
    """Return one problem per state a split lacks, naming the folder and what the other splits hold."""
    found: list[Problem] = []
    locate = scan.locate or (lambda rel: rel)
    for split, lacking in missing_states(scan).items():
        for state in lacking:
            others = ", ".join(f"{scan.rows[o].counts()[state]} in {o}" for o in scan.rows
                               if state in scan.rows[o].counts())
            folder = locate(f"{scan.name}/{scan.split_folders.get(split, split)}/{state}")
            if others:
                reason = f"state {state} has no images in split {split} but {others}: every split must hold the same states"
            else:
                reason = f"state {state} has no images in split {split}: a set holds all seven states"
            found.append(Problem(folder, reason))
    return found


def _locator(path: Path, kind: str, added: bool) -> Callable[[str], str]:
    """Return the function naming a ``ROOT/...`` entry as the user finds it (disk path or ``archive:member``)."""
    if kind == "archive":
        def locate(rel: str) -> str:
            return f"{path}:{rel.split('/', 1)[1] if added and '/' in rel else rel}"
    else:
        base = path.parent if added else path

        def locate(rel: str) -> str:
            return str(base / rel)
    return locate


def scan(path: str | Path, config: LoadConfig | None = None) -> ScanResult:
    """Decode every image under ``path`` and record every problem found.

    Uses (and fills) the content-hash cache when ``config.cache`` is set;
    only scans without any bad file are cached, and a cache entry is used
    only when its size and SHA-256 match what was recorded beside it (a
    damaged entry is rebuilt).

    Raises:
        DatasetError: only when ``path`` cannot be read as a dataset at all
            (missing, not a folder or archive, corrupt archive, no split
            folders, a set still being written); bad files are reported in
            the result instead.
    """
    config = config or LoadConfig()
    path = Path(path)
    if not path.exists():
        raise DatasetError(f"{printable(str(path))}: no such file or folder; expected a dataset folder or "
                           ".tar.gz archive")
    entries: list[tuple[str, bytes]] | None
    loops: list[Problem] = []
    if path.is_dir():
        kind = "folder"
        entries, read_problems, loops = _read_folder(path)
        sha = _content_sha256(entries)
    elif _is_archive(path):
        kind = "archive"
        sha = file_sha256(path)
        entries, read_problems = None, []
    else:
        raise DatasetError(f"{printable(str(path))}: neither a folder nor a .tar/.tar.gz archive; expected "
                           f"{EXPECTED_LAYOUT}")

    cache_file = config.resolved_cache_dir() / f"scan-v{SCAN_FORMAT}-{sha}.npz" if config.cache else None
    result = _read_cache(cache_file) if cache_file and not read_problems and not loops else None
    if result is None:
        if entries is None:
            entries, read_problems = _read_archive(path)
        _refuse_incomplete(entries, path)
        name, rooted, added = _find_root(entries, path, kind)
        locate = _locator(path, kind, added)
        result = _scan_entries(rooted, name, locate)
        result.problems = read_problems + result.problems
        result.sha256, result.kind, result.root_added = sha, kind, added
        result.tree_problems = loops + _tree_problems(result, locate)
        if cache_file and not result.problems and not result.tree_problems:
            _write_cache(cache_file, result)
    result.path = str(path)
    result.locate = _locator(path, result.kind, result.root_added)
    return result


def _refuse_incomplete(entries: list[tuple[str, bytes]], path: Path) -> None:
    """Refuse a set that ``tinydrive sim generate`` (or another staged writer) has not finished."""
    for rel, _ in entries:
        if rel.count("/") <= 1 and rel.rsplit("/", 1)[-1] == INCOMPLETE_MARKER:
            raise DatasetError(f"{printable(str(path))}: an incomplete set (its writer is still running or was "
                               "interrupted; it holds the marker " + INCOMPLETE_MARKER + "); rerun the command "
                               "that writes it to finish it")


# --------------------------------------------------------------------------
# cache (numpy .npz, loaded with allow_pickle=False: no pickle anywhere)


def _write_cache(cache_file: Path, result: ScanResult) -> None:
    splits = list(result.rows)
    meta = {
        "format": SCAN_FORMAT,
        "name": result.name,
        "sha256": result.sha256,
        "kind": result.kind,
        "root_added": result.root_added,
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
    buffer = io.BytesIO()
    np.savez(buffer, **arrays)
    try:
        write_verified(cache_file, buffer.getvalue())
    except TinydriveError:
        pass  # a read-only or full cache folder must not break loading: the scan is simply not cached


def _read_cache(cache_file: Path) -> ScanResult | None:
    """Return a cached scan, or None when there is none or it is damaged (then it is removed and rebuilt)."""
    if not cache_file.is_file():
        return None
    if not verified(cache_file):
        discard(cache_file)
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
            root_added=bool(meta["root_added"]),
        )
    except Exception:  # noqa: BLE001 - zip, zlib, numpy and JSON all raise their own: never trust, rebuild
        discard(cache_file)
        return None


# --------------------------------------------------------------------------
# loading


def load_dataset(path: str | Path, config: LoadConfig | None = None) -> Dataset:
    """Load one dataset (folder or archive) in the published layout.

    Returns:
        a :class:`Dataset` whose ``sources`` record the path, content
        SHA-256, split folder names, what the name tells (acquisition time,
        imitation phase) and, when ``config.allow_missing_states`` let a set
        lacking states through, ``missing_states`` per split.

    Raises:
        DatasetError: listing every bad file (unless ``config.skip_bad``),
            every layout fault (always), and every state a split lacks
            (unless ``config.allow_missing_states``).
    """
    config = config or LoadConfig()
    result = scan(path, config)
    shown = printable(str(path))
    if result.problems and not config.skip_bad:
        raise DatasetError(
            f"{shown}: {len(result.problems)} bad file(s) (use --skip-bad to load the rest)", result.problems
        )
    if result.tree_problems:
        raise DatasetError(f"{shown}: the folders cannot be read as a set", result.tree_problems)
    gaps = state_problems(result)
    if gaps and not config.allow_missing_states:
        raise DatasetError(f"{shown}: states are missing (pass --allow-missing-states to use the set anyway)",
                           gaps)
    source: dict[str, Any] = {
        "path": str(Path(path).resolve()),
        "name": result.name,
        "kind": result.kind,
        "sha256": result.sha256,
        "split_folders": result.split_folders,
        "rows": {s: len(r) for s, r in result.rows.items()},
        **name_metadata(result.name),
    }
    if gaps:
        source["missing_states"] = missing_states(result)
    return Dataset(name=result.name, splits=result.rows, sources=[source], skipped=list(result.problems))


def load_datasets(paths: list[str | Path], config: LoadConfig | None = None, name: str | None = None) -> Dataset:
    """Load several datasets and combine them split by split (the paper's Dset-All).

    Raises:
        DatasetError: as :func:`load_dataset`, for the first path that fails.
    """
    from tinydrive.data.dataset import combine

    return combine([load_dataset(p, config) for p in paths], name=name)


def load_each(paths: list[str | Path], config: LoadConfig | None = None) -> list[Dataset]:
    """Load every dataset of ``paths``, in order, saying on the ``tinydrive`` logger what was let through.

    Every file skipped under ``skip_bad`` and every split lacking states under
    ``allow_missing_states`` is one warning line naming the path, so nothing is dropped silently.

    Raises:
        DatasetError: as :func:`load_dataset`, for the first path that fails.
    """
    import logging

    log = logging.getLogger("tinydrive")
    loaded = []
    for path in paths:
        dataset = load_dataset(path, config)
        for problem in dataset.skipped:
            log.warning("skipped %s", problem)
        for split, states in dataset.sources[0].get("missing_states", {}).items():
            log.warning("%s: split %s has no images of %s (allowed by --allow-missing-states)",
                        printable(str(path)), split, ", ".join(states))
        loaded.append(dataset)
    return loaded


def load_combined(paths: list[str | Path], config: LoadConfig | None = None) -> Dataset:
    """Load ``paths`` as :func:`load_each` does and combine them split by split into one dataset.

    One path gives its dataset unchanged; several are named by their names joined with ``+``.

    Raises:
        DatasetError: as :func:`load_dataset`; ConfigError: ``paths`` is empty.
    """
    from tinydrive.data.dataset import combine

    loaded = load_each(paths, config)
    return combine(loaded, name="+".join(d.name for d in loaded) if len(loaded) > 1 else None)
