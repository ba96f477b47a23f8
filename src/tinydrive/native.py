"""Compiling C into shared libraries on first use, cached and verified (the training kernels, host int8 models).

A library is built with the system C compiler (``$CC``, else ``cc``/``gcc``)
into ``$TINYDRIVE_CACHE/NAME`` (a folder owned by this user with mode 0700),
keyed by the hash of its sources, the compiler, the flags and whatever else
the caller names (the CPU for ``-march=native``). It is loaded only when it is
owned by this user and its size and SHA-256 match the record written beside it
when it was built, so a truncated or planted file is rebuilt, never loaded.
Where the cache cannot be used (read-only, full, another user's), the library
is built in a private temporary folder for this process only, which
:func:`load_library` removes once the library is loaded.
"""

from __future__ import annotations

import ctypes
import errno
import hashlib
import logging
import os
import shutil
import subprocess
import tempfile
from pathlib import Path
from typing import Any, Callable

from tinydrive.errors import TinydriveError
from tinydrive.paths import cache_dir
from tinydrive.storage import discard, private_directory, record_verified, safe_to_load, verified

log = logging.getLogger("tinydrive")

#: Private build folders of this process, per cache name (used when the cache is not usable).
_private_builds: dict[str, Path] = {}


def compiler() -> str:
    """Return the C compiler to use.

    Raises:
        OSError: none is found.
    """
    found = os.environ.get("CC") or shutil.which("cc") or shutil.which("gcc")
    if not found:
        raise OSError("no C compiler found (set CC or install gcc)")
    return found


def compile_library(sources: list[Path], flags: list[str], name: str, what: str, key_extra: str = "") -> Path:
    """Return a verified shared library built from ``sources`` with ``flags``: from the cache, or freshly built.

    Args:
        name: the cache folder and the file name's prefix.
        what: how the library is called in the warning when the cache is not usable.
        key_extra: more that identifies the build (for example the CPU).

    Raises:
        OSError: no compiler, or it failed (its first 500 characters of error output quoted).
    """
    cc = compiler()
    content = b"".join(Path(s).read_bytes() for s in sources)
    key = hashlib.sha256(content + " ".join([cc, *flags, key_extra]).encode()).hexdigest()[:16]
    file_name = f"{name}-{key}.so"
    folder = private_directory(cache_dir() / name)
    if folder is not None:
        target = folder / file_name
        if target.is_file():
            if safe_to_load(target) and verified(target):
                return target
            discard(target)  # damaged, or not ours: rebuild it
        try:
            return _build(cc, sources, flags, folder, target)
        except PermissionError:
            pass
        except OSError as exc:
            if exc.errno not in (errno.EROFS, errno.ENOSPC, errno.EDQUOT, errno.EACCES):
                raise
    if name not in _private_builds:
        _private_builds[name] = Path(tempfile.mkdtemp(prefix=f"tinydrive-{name}-"))  # mode 0700, unique: ours
        log.warning("the %s cache %s is not usable (read-only, full or not this user's): compiling the %s into %s "
                    "for this run only", name, cache_dir() / name, what, _private_builds[name])
    return _build(cc, sources, flags, _private_builds[name], _private_builds[name] / file_name)


def _build(cc: str, sources: list[Path], flags: list[str], folder: Path, target: Path) -> Path:
    fd, tmp = tempfile.mkstemp(dir=folder, suffix=".so")
    os.close(fd)
    try:
        result = subprocess.run([cc, *flags, "-o", tmp, *map(str, sources), "-lm"], capture_output=True, text=True)
        if result.returncode != 0:
            raise OSError(f"{cc} failed: {result.stderr.strip()[:500]}")
        os.chmod(tmp, 0o700)
        os.replace(tmp, target)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    try:
        record_verified(target)
    except TinydriveError:
        pass  # built just now, so safe to load; without its record the next run rebuilds it
    return target


def load_library(path: Path) -> ctypes.CDLL:
    """Load a library from :func:`compile_library`; a private build's folder is removed once it is loaded.

    Raises:
        OSError: the library does not load.
    """
    lib = ctypes.CDLL(str(path))
    for name, folder in list(_private_builds.items()):
        if path.parent == folder:
            shutil.rmtree(folder, ignore_errors=True)  # loaded: the file is no longer needed
            del _private_builds[name]
    return lib


__all__ = ["compile_library", "compiler", "load_library"]


#: Linux prctl option: the signal a process gets when its parent dies (linux/prctl.h: PR_SET_PDEATHSIG 1).
_PR_SET_PDEATHSIG = 1


def die_with_parent(parent: int | None = None) -> None:
    """Make this (worker) process die when its parent does, on Linux; a no-op elsewhere. ``parent``: the pid
    the parent had, to exit at once if it died before this call.

    A pool's worker killed with its parent leaves only its staged output behind, which the next run removes;
    one that lived on would finish a set the next run is already generating again.
    """
    import signal
    import sys

    if not sys.platform.startswith("linux"):
        return
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(_PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0)
    except (OSError, AttributeError):  # no prctl: the worker outlives a killed parent by one task at most
        return
    if parent is not None and os.getppid() != parent:
        os._exit(1)


def run_parallel(calls: list[tuple[Callable[..., Any], tuple, dict]], workers: int = 2,
                 on_done: Callable[[int], None] | None = None) -> list[Any]:
    """Run independent ``(function, args, kwargs)`` calls, up to ``workers`` at a time in processes of their own
    (spawned, dying with this one), and return their results in order; ``on_done(index)`` as each finishes.

    One worker (or one call, or one core) runs them here in turn. Where processes cannot be started
    (a ``__main__`` read from stdin cannot be imported again by a spawned worker), they run here too, with a
    warning. The first call that raises stops the rest and raises its error.
    """
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor, as_completed
    from concurrent.futures.process import BrokenProcessPool

    workers = min(workers, len(calls), os.cpu_count() or 1)
    results: dict[int, Any] = {}

    def in_turn() -> list[Any]:
        for index, (function, args, kwargs) in enumerate(calls):
            if index not in results:
                results[index] = function(*args, **kwargs)
                if on_done is not None:
                    on_done(index)
        return [results[i] for i in range(len(calls))]

    if workers <= 1:
        return in_turn()
    pool = ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("spawn"),
                               initializer=die_with_parent, initargs=(os.getpid(),))
    try:
        futures = {pool.submit(function, *args, **kwargs): index
                   for index, (function, args, kwargs) in enumerate(calls)}
        for future in as_completed(futures):
            results[futures[future]] = future.result()
            if on_done is not None:
                on_done(futures[future])
    except BrokenProcessPool as exc:
        _stop(pool)
        log.warning("worker processes could not run (%s); running the remaining %d of %d here, one at a time",
                    exc, len(calls) - len(results), len(calls))
    except BaseException:  # an error or Ctrl-C: the calls not started are dropped, the running ones stopped
        _stop(pool)
        raise
    else:
        pool.shutdown()
    return in_turn()


def _stop(pool: Any) -> None:
    """Stop a process pool now: nothing more starts, the workers still running are terminated (what they were
    writing is staged, and removed by the next run)."""
    pool.shutdown(wait=False, cancel_futures=True)
    for process in list((getattr(pool, "_processes", None) or {}).values()):
        if process.is_alive():
            process.terminate()
    for process in list((getattr(pool, "_processes", None) or {}).values()):
        process.join(5)
