"""Where tinydrive looks for things by default (one place per default)."""

from __future__ import annotations

import os
from pathlib import Path


def cache_dir() -> Path:
    """Return the cache folder (decoded datasets, compiled kernels): ``$TINYDRIVE_CACHE`` or ``~/.cache/tinydrive``."""
    env = os.environ.get("TINYDRIVE_CACHE")
    return Path(env) if env else Path.home() / ".cache" / "tinydrive"


def data_dir() -> Path:
    """Return the folder of the published recordings: ``$TINYDRIVE_DATA`` or ``../shared/data/robust-navigation``."""
    return Path(os.environ.get("TINYDRIVE_DATA", "../shared/data/robust-navigation"))


def cmsis_nn_candidates() -> list[Path]:
    """Where CMSIS-NN's sources are looked for, in order: ``$TINYDRIVE_CMSIS_NN``; else
    ``../shared/third_party/CMSIS-NN`` from the working directory, from the repository, and beside the
    published data's ``shared`` folder (``$TINYDRIVE_DATA``'s grandparent)."""
    env = os.environ.get("TINYDRIVE_CMSIS_NN")
    if env:
        return [Path(env)]
    tail = Path("third_party") / "CMSIS-NN"
    repository = Path(__file__).resolve().parents[2]
    return [Path("../shared") / tail, repository.parent / "shared" / tail, data_dir().parent.parent / tail]
