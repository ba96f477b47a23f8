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
