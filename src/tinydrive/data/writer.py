"""Write lines in the published layout, so collected samples mix with published ones.

Files are PIL JPEGs at PIL's default quality 75, 8-bit grayscale, 143 x 1,
as the published files are (data README).
"""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np
from PIL import Image

from tinydrive.data.dataset import Dataset, Split
from tinydrive.errors import ConfigError, DatasetError
from tinydrive.states import LINE_WIDTH, STATES
from tinydrive.storage import write_atomic

#: PIL's default JPEG quality, which the published files were saved with.
JPEG_QUALITY = 75


def encode_line(line: np.ndarray, quality: int = JPEG_QUALITY) -> bytes:
    """Return the bytes of a 143x1 grayscale JPEG holding ``line``.

    Raises:
        ConfigError: if ``line`` is not 143 values in 0..255.
    """
    line = np.asarray(line)
    if line.shape != (LINE_WIDTH,):
        raise ConfigError(f"line has shape {line.shape}: expected ({LINE_WIDTH},)")
    if line.dtype != np.uint8:
        if np.any(line < 0) or np.any(line > 255):
            raise ConfigError("line values must lie in 0..255 to be written as 8-bit JPEG")
        line = line.astype(np.uint8)
    out = io.BytesIO()
    Image.fromarray(line.reshape(1, LINE_WIDTH), mode="L").save(out, format="JPEG", quality=quality)
    return out.getvalue()


def _file_names(split: Split, keep_names: bool) -> list[str]:
    """Return one unique ``<n>Image.jpeg`` name per row within its state folder."""
    names: list[str] = []
    used: dict[int, set[str]] = {}
    counters: dict[int, int] = {}
    for i in range(len(split)):
        state = int(split.states[i])
        taken = used.setdefault(state, set())
        base = split.files[i].rsplit("/", 1)[-1] if split.files else ""
        if keep_names and base.endswith("Image.jpeg") and base not in taken:
            name = base
        else:
            n = int(split.frames[i]) if split.frames[i] >= 0 else counters.get(state, 0)
            while f"{n}Image.jpeg" in taken:
                n += 1
            counters[state] = n + 1
            name = f"{n}Image.jpeg"
        taken.add(name)
        names.append(name)
    return names


def write_dataset(dataset: Dataset, root: str | Path, keep_names: bool = True,
                  quality: int = JPEG_QUALITY) -> list[Path]:
    """Write ``dataset`` as ``root/<split>/<State>/<n>Image.jpeg``.

    Args:
        keep_names: keep each row's published file name where it is unique
            in its folder; otherwise name files by frame number.

    Returns:
        the paths written, in row order per split.

    Raises:
        DatasetError: if any target file already exists (nothing is
            overwritten, and nothing is written when one would be).
    """
    root = Path(root)
    plan: list[tuple[Path, np.ndarray]] = []
    for split_name, split in dataset.splits.items():
        for i, name in enumerate(_file_names(split, keep_names)):
            plan.append((root / split_name / STATES[int(split.states[i])] / name, split.lines[i]))
    existing = [p for p, _ in plan if p.exists()]
    if existing:
        raise DatasetError(
            f"{root}: {len(existing)} file(s) already exist; refusing to overwrite (first: {existing[0]})"
        )
    for path, line in plan:  # a file appears under its name only when complete
        write_atomic(path, encode_line(line, quality), durable=False)
    return [p for p, _ in plan]
