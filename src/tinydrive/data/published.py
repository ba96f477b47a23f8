"""Where the published recordings are found by default (``$TINYDRIVE_DATA``, see :func:`tinydrive.paths.data_dir`)."""

from __future__ import annotations

from pathlib import Path

from tinydrive.errors import DatasetError
from tinydrive.paths import data_dir

#: The three published training sets the paper combines (Dset-All without the I-sets).
DEFAULT_TRAIN_SETS = ("Dset-2.0", "Dset-1.5", "Dset-1.0")


def published_path(name: str, root: str | Path | None = None) -> Path:
    """Return where a published set is: its archive (``NAME.tar.gz``) or folder (``NAME/``) in ``root``
    (default: the data folder, ``$TINYDRIVE_DATA``), whichever exists, else the archive's path (which does not).

    The one place that spells a published set's path; :func:`published_set` is the same with an error.
    """
    root = Path(root) if root is not None else data_dir()
    for candidate in (root / f"{name}.tar.gz", root / name):
        if candidate.exists():
            return candidate
    return root / f"{name}.tar.gz"


def published_set(name: str, root: str | Path | None = None) -> Path:
    """Return the archive (``NAME.tar.gz``) or folder (``NAME/``) of a published set in ``root`` (default: the data folder).

    Raises:
        DatasetError: neither is there (the message says where it looked and how to point elsewhere).
    """
    path = published_path(name, root)
    if path.exists():
        return path
    if root is not None:
        raise DatasetError(f"{name} was not found in {root} (looked for {name}.tar.gz and {name}/): expected the "
                           "folder holding the published datasets")
    raise DatasetError(f"no --data given and {name} was not found in {data_dir()} (looked for {name}.tar.gz and "
                       f"{name}/); set TINYDRIVE_DATA to the folder holding the published datasets, or pass --data")


def published_sets_available(names: tuple[str, ...] = DEFAULT_TRAIN_SETS, root: str | Path | None = None) -> bool:
    """Return whether every set of ``names`` is in ``root`` (default: the data folder)."""
    return all(published_path(n, root).exists() for n in names)


def default_train_sets(root: str | Path | None = None) -> list[Path]:
    """The published :data:`DEFAULT_TRAIN_SETS` in ``root`` (default: the data folder), in that order.

    What the expert is scored on, and what training uses, when no dataset is given.

    Raises:
        DatasetError: a set is not there (as :func:`published_set`).
    """
    return [published_set(name, root) for name in DEFAULT_TRAIN_SETS]
