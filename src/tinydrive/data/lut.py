"""The contrast lookup table the published recordings went through (one definition).

Measured on the published sets (reference/track-camera-expert.md section 0.2,
data README): ``y = r`` for raw ``r < 89``, ``y = min(255, r + 106)`` above,
so no recorded value lies in 95..187; columns 0, 1 and 142 are constant 255.
"""

from __future__ import annotations

import numpy as np

from tinydrive.states import LINE_WIDTH

#: Raw level from which the table adds its offset.
LUT_KNEE = 89
#: Offset added from the knee up (IQR 105-110 measured).
LUT_OFFSET = 106
#: Midpoint of the empty band 95..187: below it a recorded value is raw.
LUT_SPLIT = 141
#: The band of recorded values the table leaves empty (module docstring), bounds included.
LUT_EMPTY_BAND = (95, 187)
#: Columns the published files hold at 255.
LUT_CONSTANT_COLUMNS = (0, 1, LINE_WIDTH - 1)


def raw_from_recorded(lines: np.ndarray) -> np.ndarray:
    """Return raw sensor values (float32) from recorded values, inverting the lookup table."""
    lines = np.asarray(lines).astype(np.float32)
    return np.where(lines < LUT_SPLIT, lines, lines - LUT_OFFSET)


def recorded_from_raw(raw: np.ndarray) -> np.ndarray:
    """Return recorded values (float, 0..255) from raw values (float), applying the lookup table."""
    return np.clip(np.where(raw < LUT_KNEE, raw, raw + LUT_OFFSET), 0.0, 255.0)


def apply_published_lut(raw: np.ndarray) -> np.ndarray:
    """Raw uint8 lines (..., 143) -> lines as stored in the published sets (uint8), constant columns included."""
    raw = np.asarray(raw, np.uint8)
    out = np.where(raw < LUT_KNEE, raw, np.minimum(255, raw.astype(np.int16) + LUT_OFFSET)).astype(np.uint8)
    out[..., list(LUT_CONSTANT_COLUMNS)] = 255
    return out


def looks_through_table(lines: np.ndarray) -> bool:
    """Whether recorded ``lines`` look passed through the table already: almost nothing in the band it leaves
    empty (95..187; under 5 % of the pixels, JPEG's ringing aside: 0 to 1.3 % in the published sets, 31 % in
    a raw simulated set) while its offset has lifted the white above it (over 5 %; 39 to 73 % in the
    published sets). A dark raw recording, all of it below the band, is raw."""
    pixels = np.asarray(lines)[..., LUT_CONSTANT_COLUMNS[1] + 1:LUT_CONSTANT_COLUMNS[2]]
    if not pixels.size:
        return False
    low, high = LUT_EMPTY_BAND
    band = float(((pixels >= low) & (pixels <= high)).mean())
    return band < 0.05 and float((pixels > high).mean()) > 0.05


def write_through_table(source, out) -> dict:
    """Write the dataset at ``source`` (raw sensor values, the published layout) to ``out`` with every line
    passed through the table (:func:`apply_published_lut`), as the published recordings were: the lines a
    student trains on and reads on the car. Splits, states and file names are kept.

    Returns:
        ``{"source", "out", "files", "per_split"}``.

    Raises:
        DatasetError: the source cannot be read (file named), its lines look passed through the table
            already, or a file in ``out`` exists (nothing is overwritten).
    """
    from dataclasses import replace
    from pathlib import Path

    from tinydrive.data.reader import LoadConfig, load_dataset
    from tinydrive.data.writer import write_dataset
    from tinydrive.errors import DatasetError, printable

    dataset = load_dataset(source, LoadConfig(cache=False, allow_missing_states=True))
    lines = np.concatenate([split.lines for split in dataset.splits.values()])
    if looks_through_table(lines):
        raise DatasetError(f"{printable(str(source))}: its lines look passed through the table already (almost "
                           "nothing in 95..187, the white above it): expected raw sensor values")
    splits = {name: replace(split, lines=apply_published_lut(split.lines)) for name, split in dataset.splits.items()}
    written = write_dataset(replace(dataset, splits=splits), out)
    return {"source": str(source), "out": str(Path(out)), "files": len(written),
            "per_split": {name: len(split.lines) for name, split in splits.items()}}
