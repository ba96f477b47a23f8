"""The C sources that ship inside the package, beside the Python that composes them.

C is kept as C: the kernels, the firmware's startup and harness, the CVA port
live as ``.c``/``.h`` files in the ``c/`` folder of their box
(``tinydrive/deploy/c``, ``tinydrive/targets/c``; listed in pyproject's
package-data). A generator writes only what is generated (weights, sizes,
constants, the per-model call sequence) into a generated header or a small
generated ``.c``, and either copies the fixed files beside it
(:func:`copy_c_sources`) or pastes one into a self-contained module
(:func:`c_source`)::

    C_DIR = Path(__file__).with_name("c")
    text = c_source(C_DIR, "td_reference.h")
    copy_c_sources(C_DIR, ["startup.c", "harness.c"], out_dir / "src")
"""

from __future__ import annotations

import shutil
from pathlib import Path

from tinydrive.errors import TargetError


def _shipped(folder: Path, name: str) -> Path:
    path = folder / name
    if not path.is_file():
        raise TargetError(f"{path}: a C source of the package is missing (a broken install: reinstall tinydrive)")
    return path


def c_source(folder: Path, name: str) -> str:
    """Return the text of the shipped C file ``folder/name``.

    Raises:
        TargetError: the file is not there (a broken install).
    """
    return _shipped(folder, name).read_text()


def copy_c_sources(folder: Path, names: list[str], out_dir: str | Path) -> list[Path]:
    """Copy the shipped C files ``names`` from ``folder`` into ``out_dir`` (created); return the copies.

    Raises:
        TargetError: a file is not there (a broken install).
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    return [Path(shutil.copyfile(_shipped(folder, name), out_dir / name)) for name in names]


__all__ = ["c_source", "copy_c_sources"]
