"""Files on disk: atomic writes, exclusive claims on outputs, staged folders, verified cache entries.

Every file a command leaves behind goes through :func:`write_atomic`: the
bytes go to a temporary file beside the target (``.NAME.tmp-XXXXXXXX``),
which is renamed over the target when complete and removed when anything
fails (a full or read-only disk, an interrupt). A reader therefore sees the
old file or the new one, never half of one. Files get the user's umask
(``0666 & ~umask``), like any other program's.

Commands that write an output folder hold an exclusive claim on it for
their whole run (:func:`claim`, an ``fcntl.flock`` lock that the kernel
drops when the process dies, even by SIGKILL): a second command writing the
same output fails at once with one line naming the first one's pid.

Outputs written in one go (a generated dataset, a quantized run) are built
in a hidden sibling ``.NAME.partial`` and renamed into place when complete
(:func:`staged_directory`); a partial folder carries a marker file that
the dataset reader refuses, and one left by a killed run is removed (and
said so) by the next run into the same output.

Cache entries that are loaded without further checks (compiled kernels,
decoded scans) are written with a sidecar ``NAME.sha256`` holding their size
and SHA-256 (:func:`write_verified`); :func:`verified` checks both before
the entry is used, so a truncated or altered entry is rebuilt, never loaded.

A command that continues its run folder (a training, a loop, a replay, a
sweep, a demo) opens it with :func:`open_run_folder`: a new or empty folder
is started, a folder of the same kind and configuration resumed, anything
else refused, naming each differing field (``stored epochs 1, now 2``) or
what the folder holds.
"""

from __future__ import annotations

import errno
import fcntl
import hashlib
import json
import logging
import os
import re
import secrets
import shutil
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Iterator

from tinydrive.errors import RunError, StorageError, TinydriveError, printable

log = logging.getLogger("tinydrive")

#: Infix of the temporary files :func:`write_atomic` makes (``.NAME.tmp-1a2b3c4d``).
TEMP_INFIX = ".tmp-"
#: Marker file inside a folder that :func:`staged_directory` is still filling.
INCOMPLETE_MARKER = ".tinydrive-incomplete"
#: Lock file inside an output folder that a command writes in place (train, export).
LOCK_NAME = ".tinydrive.lock"

_REASONS = {
    errno.ENOSPC: "no space left on device",
    errno.EDQUOT: "disk quota exceeded",
    errno.EROFS: "read-only file system",
    errno.EACCES: "permission denied",
    errno.EPERM: "operation not permitted",
    errno.EFBIG: "file too large (a size limit of the file system or the process)",
    errno.ENOTDIR: "a part of the path is a file, not a folder",
    errno.EISDIR: "is a folder",
}


def os_reason(exc: OSError) -> str:
    """Return a short human reason for an OS error (``no space left on device``, ...)."""
    return _REASONS.get(exc.errno or -1, exc.strerror or str(exc))


def storage_error(path: str | Path, action: str, exc: OSError) -> StorageError:
    """Return the one-line error for an OS failure on ``path`` (``action`` is "write", "create", ...)."""
    return StorageError(f"{printable(str(path))}: cannot {action} ({os_reason(exc)})")


# --------------------------------------------------------------------------
# output paths


def check_output_path(out: str | Path, option: str = "--out") -> Path:
    """Refuse an output folder that is a file or lies under a file; return it as a Path.

    Raises:
        StorageError: naming the file in the way.
    """
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise StorageError(f"{option} {printable(str(out))}: exists and is not a folder; expected a folder "
                           "(or a path that does not exist yet)")
    for parent in out.parents:
        if parent.exists():
            if not parent.is_dir():
                raise StorageError(f"{option} {printable(str(out))}: {printable(str(parent))} is a file, "
                                   "not a folder")
            break
    return out


def ensure_directory(folder: str | Path) -> Path:
    """Create ``folder`` (and its parents) if needed; return it.

    Raises:
        StorageError: the folder cannot be created (read-only, full, a file in the way).
    """
    folder = Path(folder)
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except FileExistsError:
        raise StorageError(f"{printable(str(folder))}: exists and is not a folder") from None
    except OSError as exc:
        raise storage_error(folder, "create the folder", exc) from None
    return folder


# --------------------------------------------------------------------------
# atomic writes


def write_atomic(path: str | Path, data: bytes | str, durable: bool = True) -> Path:
    """Write ``data`` to ``path`` through a temporary file and a rename; return the path.

    The file gets the user's umask. On any failure the temporary file is
    removed and an existing ``path`` is left as it was. ``durable`` flushes
    the file to the disk before the rename (off for the thousands of small
    files of a dataset written into a staged folder, which is made durable
    as a whole by its final rename).

    Raises:
        StorageError: the disk is full or read-only, or the folder cannot be made.
    """
    path = Path(path)
    ensure_directory(path.parent)
    payload = data.encode() if isinstance(data, str) else bytes(data)
    tmp = path.parent / f".{path.name}{TEMP_INFIX}{secrets.token_hex(4)}"
    try:
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)  # the kernel applies the umask
        try:
            view = memoryview(payload)
            while view:
                view = view[os.write(fd, view):]
            if durable:
                os.fsync(fd)
        finally:
            os.close(fd)
        os.replace(tmp, path)
    except BaseException as exc:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        if isinstance(exc, OSError):
            raise storage_error(path, "write", exc) from None
        raise
    return path


def read_format_json(path: str | Path, expected_format: str, missing: str,
                     error: type[TinydriveError] = RunError) -> dict[str, Any]:
    """Read a manifest written by :func:`write_json` whose field ``format`` must be ``expected_format``.

    Raises:
        error: ``missing`` when there is no file; the file named when it is unreadable, not JSON, nested deeper
            than :data:`tinydrive.validate.MAX_NESTING`, or another format.
    """
    from tinydrive.validate import parse_json

    path = Path(path)
    where = printable(str(path))
    if not path.is_file():
        raise error(missing)
    try:
        text = path.read_bytes()
    except OSError as exc:
        raise error(f"{where}: cannot be read ({os_reason(exc)})") from None
    data = parse_json(text, where, error)
    found = data.get("format") if isinstance(data, dict) else None
    if found != expected_format:
        raise error(f"{where}: field 'format' is {found!r}, expected {expected_format!r}")
    return data


def write_json(path: str | Path, data: Any) -> Path:
    """Write ``data`` as indented JSON (atomically, see :func:`write_atomic`); return the path."""
    return write_atomic(path, json.dumps(data, indent=1) + "\n")


def save_safetensors(path: str | Path, tensors: dict[str, Any], metadata: dict[str, str] | None = None) -> Path:
    """Write numpy arrays or torch tensors as a safetensors file (atomically); return the path.

    Metadata must be UTF-8 text: a value holding a file name that is not (surrogate escapes) is stored
    with ``\\xNN`` escapes.
    """
    metadata = {k: printable(v) for k, v in (metadata or {}).items()} or None
    first = next(iter(tensors.values()), None)
    if first is not None and type(first).__module__.startswith("torch"):
        from safetensors.torch import save

        payload = save({k: v.detach().contiguous() for k, v in tensors.items()}, metadata=metadata)
    else:
        import numpy as np
        from safetensors.numpy import save

        payload = save({k: np.ascontiguousarray(v) for k, v in tensors.items()}, metadata=metadata)
    return write_atomic(path, payload)


#: The largest safetensors file read (a LeNet5 checkpoint of 10 seeds is about 6 MB).
MAX_SAFETENSORS_BYTES = 256 << 20
#: The largest safetensors header read: tinydrive's are a few kilobytes (an int8 VNN1 with its structure 3.4 KB,
#: a checkpoint with its RNG states under 1 KB); the format allows 100 MB, which is not ours.
MAX_SAFETENSORS_HEADER_BYTES = 1 << 20


def read_safetensors(path: str | Path, error: type[TinydriveError],
                     what: str = "file") -> tuple[dict[str, Any], dict[str, str]]:
    """Return the numpy arrays and the string metadata of a safetensors file.

    The file is read here (any file name, also one that is not UTF-8, which the
    safetensors library refuses) and parsed from memory.

    Raises:
        ``error``: the file is missing, larger than MAX_SAFETENSORS_BYTES, truncated, its header larger than
            MAX_SAFETENSORS_HEADER_BYTES or nested deeper than :data:`tinydrive.validate.MAX_NESTING`, or not
            safetensors ("not a safetensors ``what``").
    """
    from safetensors import SafetensorError
    from safetensors.numpy import load

    from tinydrive.validate import parse_json

    where = printable(str(path))
    data = read_bounded(path, MAX_SAFETENSORS_BYTES, "safetensors file", error)
    size = int.from_bytes(data[:8], "little") if len(data) >= 8 else -1
    if size < 0 or 8 + size > len(data):
        raise error(f"{where}: not a safetensors {what} (truncated: {len(data):,} bytes)")
    if size > MAX_SAFETENSORS_HEADER_BYTES:
        raise error(f"{where}: not a safetensors {what} of tinydrive (a header of {size:,} bytes; expected at most "
                    f"{MAX_SAFETENSORS_HEADER_BYTES:,})")
    header = parse_json(data[8:8 + size], f"{where}: not a safetensors {what}: its header", error)
    try:
        metadata = header.get("__metadata__") or {}
        tensors = load(data)
    except (ValueError, AttributeError, SafetensorError) as exc:
        raise error(f"{where}: not a safetensors {what} ({exc})") from None
    if not isinstance(metadata, dict) or not all(isinstance(v, str) for v in metadata.values()):
        raise error(f"{where}: not a safetensors {what} (its metadata is not a mapping of strings)")
    return tensors, metadata


def is_temp_name(name: str) -> bool:
    """True for the name of a temporary file :func:`write_atomic` makes (``.NAME.tmp-XXXXXXXX``)."""
    return name.startswith(".") and TEMP_INFIX in name


def remove_stale_temps(folder: str | Path) -> list[Path]:
    """Delete the temporary files an interrupted :func:`write_atomic` left in ``folder``; return them.

    Only call this while holding the folder's claim: then no one else is writing there.
    """
    folder = Path(folder)
    removed = []
    if folder.is_dir():
        for entry in folder.iterdir():
            if is_temp_name(entry.name) and entry.is_file():
                try:
                    entry.unlink()
                    removed.append(entry)
                except OSError:
                    pass
    return removed


# --------------------------------------------------------------------------
# claims


class Claim:
    """An exclusive claim on an output, held until :meth:`release` (see :func:`claim`)."""

    def __init__(self, lock_path: Path, fd: int):
        self.lock_path, self._fd = lock_path, fd

    def release(self) -> None:
        """Give the claim up and remove the lock file."""
        if self._fd < 0:
            return
        try:
            os.unlink(self.lock_path)  # while still locked: a waiting opener re-checks the inode
        except OSError:
            pass
        os.close(self._fd)
        self._fd = -1

    def __enter__(self) -> "Claim":
        return self

    def __del__(self) -> None:
        self.release()

    def __exit__(self, *exc) -> None:
        self.release()


def claim(lock_path: str | Path, target: str | Path) -> Claim:
    """Take the exclusive lock ``lock_path`` guarding ``target``, without waiting.

    The lock is an ``flock`` on the lock file, which the kernel releases when
    the holder exits for any reason, so a killed command never leaves a stale
    claim (its lock file may stay; it is reused).

    Raises:
        StorageError: another process holds it (the message gives its pid),
            or the lock file cannot be created.
    """
    lock_path, target = Path(lock_path), Path(target)
    while True:
        try:
            fd = os.open(lock_path, os.O_RDWR | os.O_CREAT, 0o666)
        except OSError as exc:
            raise StorageError(f"{printable(str(target))}: cannot write there ({os_reason(exc)}: the lock file "
                               f"{printable(str(lock_path))} cannot be created)") from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            try:
                holder = os.read(fd, 32).decode(errors="replace").strip() or "?"
            except OSError:
                holder = "?"
            os.close(fd)
            raise StorageError(f"{printable(str(target))}: another tinydrive command (pid {holder}) is writing "
                               "it; wait for it to finish or choose another --out") from None
        # A holder that released unlinks the file: the inode we locked must still be the one at the path.
        try:
            current = os.stat(lock_path)
        except FileNotFoundError:
            os.close(fd)
            continue
        mine = os.fstat(fd)
        if (mine.st_dev, mine.st_ino) != (current.st_dev, current.st_ino):
            os.close(fd)
            continue
        try:
            os.ftruncate(fd, 0)
            os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        except OSError:
            pass  # the pid is only for the message of a loser
        return Claim(lock_path, fd)


def claim_folder(out: str | Path) -> Claim:
    """Create the output folder ``out`` if needed and claim it (lock file inside it).

    Raises:
        StorageError: ``out`` is a file or under one, cannot be created, or is
            being written by another command.
    """
    out = ensure_directory(check_output_path(out))
    return claim(out / LOCK_NAME, out)


def _known_contents(names: set[str]) -> str | None:
    """What a folder holding ``names`` is, when it is an output tinydrive writes in one go; else None."""
    if "run.json" in names:
        return "a training run (run.json)"
    if "quant.json" in names:
        return "a quantized run (quant.json)"
    if "generate.json" in names or "manifest.csv" in names:
        return "a generated dataset (generate.json)"
    return None


def _first_names(names: list[str] | set[str]) -> str:
    """``a, b, c, ...``: the first three of ``names`` (sorted), printable."""
    names = sorted(names)
    return ", ".join(printable(n) for n in names[:3]) + (", ..." if len(names) > 3 else "")


def describe_contents(folder: Path) -> str:
    """Say what an existing output folder holds (a training run, a quantized run, a dataset, files)."""
    names = {p.name for p in folder.iterdir()}
    return _known_contents(names) or f"{len(names)} file(s) or folder(s) ({_first_names(names)})"


def require_new_output(out: str | Path) -> Path:
    """Refuse an ``out`` that is a file, under a file, or a folder that already holds something.

    Call it before expensive work; :func:`staged_directory` checks again under its claim.

    Raises:
        RunError: ``out`` holds something (named); StorageError: a file is in the way.
    """
    out = check_output_path(out)
    if out.is_dir() and any(out.iterdir()):
        raise RunError(f"{printable(str(out))}: already holds {describe_contents(out)}; choose a new --out "
                       "(nothing was written)")
    return out


# --------------------------------------------------------------------------
# run folders: resume the same configuration or refuse


@dataclass(frozen=True)
class RunFolder:
    """A kind of run folder that a command resumes: the state file it keeps, that file's ``format``, and what
    the folder is called in messages (``RunFolder("loop.json", "tinydrive-loop/1", "loop run")``)."""

    state: str
    format: str
    what: str


def _shown(value: Any) -> str:
    """A configuration value in a message: strings quoted, SHA-256 digests cut to their first 12 digits."""
    text = repr(value) if isinstance(value, str) else str(value)
    return re.sub(r"\b([0-9a-f]{12})[0-9a-f]{52}\b", r"\1...", text)


#: A field one side of :func:`differences` lacks.
_ABSENT = object()


def differences(stored: dict[str, Any], now: dict[str, Any], was: str = "stored",
                show: Callable[[Any], str] = _shown) -> list[str]:
    """Return ``"stored epochs 1, now 2"`` for every field in which two configurations differ.

    Fields of ``now`` come first, in its order, then those only ``stored`` has; a field that is a mapping on
    both sides is compared field by field (``stored schedule.epochs 1, now 2``); a missing field shows as
    ``none``. ``was`` names the first side (``"stored"``, ``"first"``).
    """
    found: list[str] = []

    def walk(old_fields: dict[str, Any], new_fields: dict[str, Any], prefix: str) -> None:
        for key in [*new_fields, *(k for k in old_fields if k not in new_fields)]:
            old, new = old_fields.get(key, _ABSENT), new_fields.get(key, _ABSENT)
            if isinstance(old, dict) and isinstance(new, dict):
                walk(old, new, f"{prefix}{key}.")
            elif old != new:
                found.append(f"{was} {prefix}{key} {'none' if old is _ABSENT else show(old)}, "
                             f"now {'none' if new is _ABSENT else show(new)}")

    walk(stored, now, "")
    return found


def open_run_folder(folder: str | Path, kind: RunFolder, configuration: dict[str, Any], *,
                    resume: bool | None = None, initial: dict[str, Any] | None = None,
                    read: Callable[[Path], dict[str, Any]] | None = None,
                    stored: Callable[[dict[str, Any]], dict[str, Any]] | None = None,
                    leftovers: tuple[str, ...] = (),
                    error: type[TinydriveError] = RunError) -> tuple[dict[str, Any] | None, bool]:
    """Resume the run folder ``folder`` of ``kind`` made with ``configuration``, start it when new, or refuse it.

    The one place that decides whether a command may write into a run folder (a training, a loop, a replay,
    a sweep, a demo). Call it while holding the folder's claim (:func:`claim_folder`):

    - the folder holds the state file ``kind.state``: it is read (``read(folder)``, by default
      :func:`read_format_json`, which checks ``kind.format``) and resumed when its configuration
      (``stored(state)``, by default the state's fields named by ``configuration``) equals ``configuration``
      (compared as JSON: tuples are lists); temporary files an interrupted write left are removed;
    - the folder is missing or holds only hidden files and ``leftovers`` (files a start killed before its
      first state leaves, removed here with a warning): a new run; with ``initial`` the state
      ``{"format", "tinydrive_version", **configuration, **initial}`` is written and returned, without it
      the caller writes its own (the returned state is then None).

    ``resume``: True requires a stored run, False refuses one (``--resume`` not given), None resumes one when
    there is one.

    Returns:
        ``(state, resumed)``.

    Raises:
        error: the folder holds a run and ``resume`` is False; it holds a run of another configuration (each
            differing field named: ``stored epochs 1, now 2``); it holds something else (named); or ``resume``
            is True and it holds no run.
    """
    from tinydrive import __version__

    folder = Path(folder)
    path = folder / kind.state
    where = printable(str(folder))
    if path.is_file():
        if resume is False:
            try:
                status = (read(folder) if read else json.loads(path.read_text())).get("status")
            except (TinydriveError, OSError, ValueError, AttributeError):
                status = None
            shown = f" (status {status!r})" if isinstance(status, str) else ""
            raise error(f"{where}: already holds a {kind.what}{shown}; pass --resume to continue it, or choose "
                        "another --out")
        state = read(folder) if read else read_format_json(path, kind.format, f"{where}: no {kind.state}", error)
        mine = json.loads(json.dumps(configuration))
        before = stored(state) if stored else {key: state.get(key) for key in mine}
        changed = differences(before, mine)
        if changed:
            raise error(f"{printable(str(path))}: holds a {kind.what} of another configuration: "
                        f"{'; '.join(changed)}; resume it with its own configuration, or choose another --out")
        for temp in remove_stale_temps(folder):
            log.warning("%s: removed a temporary file an interrupted write left behind", printable(str(temp)))
        return state, True
    names = {p.name for p in folder.iterdir()} if folder.is_dir() else set()
    ours = sorted(n for n in names if n in leftovers)
    others = {n for n in names if not n.startswith(".") and n not in leftovers}
    if others:
        known = _known_contents(others)
        raise error(f"{where}: already holds {known} and no {kind.what}; choose a new --out (nothing was written)"
                    if known else f"{where}: is not empty ({_first_names(others)}) and holds no {kind.what}; "
                    "choose a new --out (nothing was written)")
    if resume:
        hint = (f": the {kind.what} started there was interrupted before its first record; start it again "
                "without --resume") if ours else ""
        raise error(f"{where}: no {kind.what} to resume (no {kind.state}){hint}")
    if ours:
        log.warning("%s: the %s started there was interrupted before its first record; starting it over", where,
                    kind.what)
        for name in ours:
            (folder / name).unlink(missing_ok=True)
    remove_stale_temps(folder)
    if initial is None:
        return None, False
    state = {"format": kind.format, "tinydrive_version": __version__, **json.loads(json.dumps(configuration)),
             **initial}
    write_json(path, state)
    return state, False


def partial_sibling(out: Path) -> Path:
    """Return the hidden folder where :func:`staged_directory` builds ``out``."""
    return out.parent / f".{out.name}.partial"


@contextmanager
def staged_directory(out: str | Path) -> Iterator[Path]:
    """Build a new output folder in a hidden sibling and rename it to ``out`` when complete.

    Yields the sibling to write into. ``out`` must not exist or be an empty
    folder. A sibling left by a killed run is removed first, with a warning
    naming it; on failure the sibling is removed and ``out`` is untouched.

    Raises:
        RunError: ``out`` already holds something (named).
        StorageError: ``out`` is a file or under one, another command is
            writing it, or the disk refuses the folder.
    """
    out = check_output_path(out)
    if out.name in ("", ".", ".."):
        raise StorageError(f"--out {printable(str(out))}: expected a new folder's name")
    parent = ensure_directory(out.parent)
    partial = partial_sibling(out)
    with claim(parent / f".{out.name}.lock", out):
        require_new_output(out)
        if partial.exists():
            log.warning("%s: removing the incomplete output an interrupted run left behind; starting over",
                        printable(str(partial)))
            _remove_partial(partial)
        try:
            partial.mkdir()
            (partial / INCOMPLETE_MARKER).write_bytes(b"")
        except OSError as exc:
            _remove_partial(partial, quiet=True)
            raise storage_error(partial, "create the folder", exc) from None
        try:
            yield partial
            (partial / INCOMPLETE_MARKER).unlink()
            os.rename(partial, out)  # replaces an empty folder atomically
        except BaseException as exc:
            _remove_partial(partial, quiet=True)
            if isinstance(exc, OSError):
                if exc.errno in (errno.ENOTEMPTY, errno.EEXIST):
                    raise RunError(f"{printable(str(out))}: something was written there meanwhile; the new "
                                   "output was discarded") from None
                raise storage_error(out, "write", exc) from None
            raise


def _remove_partial(folder: Path, quiet: bool = False) -> None:
    """Remove a staged folder, its incomplete-marker last: killed half-way, what is left is still refused."""
    try:
        if folder.is_dir() and not folder.is_symlink():
            for child in folder.iterdir():
                if child.name == INCOMPLETE_MARKER:
                    continue
                if child.is_dir() and not child.is_symlink():
                    shutil.rmtree(child)
                else:
                    child.unlink()
            (folder / INCOMPLETE_MARKER).unlink(missing_ok=True)
            folder.rmdir()
        elif folder.exists() or folder.is_symlink():
            folder.unlink()
    except FileNotFoundError:
        pass
    except OSError as exc:
        if not quiet:
            raise storage_error(folder, "remove", exc) from None


# --------------------------------------------------------------------------
# verified cache entries


def file_sha256(path: str | Path) -> str:
    """Return the SHA-256 (hex) of a file's content."""
    digest = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            digest.update(chunk)
    return digest.hexdigest()


def _sidecar(path: Path) -> Path:
    return path.with_name(path.name + ".sha256")


def write_verified(path: str | Path, data: bytes) -> Path:
    """Write a cache entry and its sidecar (size and SHA-256) for :func:`verified`; return the path."""
    path = Path(path)
    write_atomic(path, data)
    write_json(_sidecar(path), {"size": len(data), "sha256": hashlib.sha256(data).hexdigest()})
    return path


def record_verified(path: str | Path) -> None:
    """Write the sidecar of a file that is already complete (a compiled library renamed into place)."""
    path = Path(path)
    write_json(_sidecar(path), {"size": path.stat().st_size, "sha256": file_sha256(path)})


def verified(path: str | Path) -> bool:
    """True when ``path`` exists and has the size and SHA-256 its sidecar records."""
    path = Path(path)
    try:
        record = json.loads(_sidecar(path).read_text())
        if path.stat().st_size != int(record["size"]):
            return False
        return file_sha256(path) == record["sha256"]
    except (OSError, ValueError, KeyError, TypeError):
        return False


def discard(path: str | Path) -> None:
    """Remove a (damaged) cache entry and its sidecar, ignoring what is already gone."""
    path = Path(path)
    for p in (path, _sidecar(path)):
        try:
            p.unlink()
        except OSError:
            pass


def private_directory(folder: str | Path) -> Path | None:
    """Create (mode 0700) or check a folder only this user may write; return it, or None if unsafe.

    A folder is unsafe when another user owns it or it is writable by group
    or others: a library planted there could be loaded as ours.
    """
    folder = Path(folder)
    try:
        folder.mkdir(mode=0o700, parents=True, exist_ok=True)
        st = folder.lstat()
    except OSError:
        return None
    if not folder.is_dir() or folder.is_symlink():
        return None
    if st.st_uid != os.geteuid():
        return None
    if st.st_mode & 0o077:
        try:
            os.chmod(folder, 0o700)  # ours: tighten it; its old contents are re-verified by their owner
        except OSError:
            return None
    return folder


def safe_to_load(path: str | Path) -> bool:
    """True when a file is owned by this user and not writable by group or others."""
    try:
        st = Path(path).lstat()
    except OSError:
        return False
    return st.st_uid == os.geteuid() and not st.st_mode & 0o022 and not Path(path).is_symlink()


def read_bounded(path: str | Path, limit_bytes: int, what: str, error: Callable[[str], Exception]) -> bytes:
    """Return a file's bytes, refusing (with ``error``) a file larger than ``limit_bytes``."""
    path = Path(path)
    try:
        size = path.stat().st_size
        if size > limit_bytes:
            raise error(f"{printable(str(path))}: {size:,} bytes; a {what} is at most {limit_bytes:,} bytes")
        return path.read_bytes()
    except OSError as exc:
        raise error(f"{printable(str(path))}: cannot be read ({os_reason(exc)})") from None


def read_document(path: str | Path, limit_bytes: int, what: str, error: type[TinydriveError]) -> Any:
    """Return the data of a YAML (``.yaml``/``.yml``) or JSON (``.json``) file a user wrote (a circuit, a schedule).

    The file is at most ``limit_bytes``; YAML is read by :func:`tinydrive.validate.parse_yaml` (plain data,
    YAML 1.2 numbers, aliases that would expand it past a bound refused before they are expanded), JSON by
    :func:`tinydrive.validate.parse_json`; both refuse a document nested deeper than
    :data:`tinydrive.validate.MAX_NESTING`.

    Raises:
        error: missing, another suffix, larger than ``limit_bytes``, unreadable, not UTF-8, not valid YAML/JSON or
            over a bound; one line naming the file (``what`` says what it should be).
    """
    from tinydrive.validate import parse_json, parse_yaml

    path = Path(path)
    where = printable(str(path))
    suffix = path.suffix.lower()
    if suffix not in (".yaml", ".yml", ".json"):
        raise error(f"{where}: expected a .yaml, .yml or .json {what}")
    if not path.is_file():
        raise error(f"{where}: {what} not found")
    data = read_bounded(path, limit_bytes, what, error)
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise error(f"{where}: not UTF-8 text ({exc})") from None
    return parse_json(text, where, error) if suffix == ".json" else parse_yaml(text, where, error)
