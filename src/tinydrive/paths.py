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
