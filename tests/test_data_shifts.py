"""Synthetic camera shifts of recorded lines (tinydrive.data.shifts): each axis does what its camera change would."""

from __future__ import annotations

import numpy as np
import pytest

from tinydrive.data.lut import raw_from_recorded
from tinydrive.data.shifts import SEVERITIES, SHIFT_AXES, shift_lines
from tinydrive.errors import ConfigError


def _lines(n: int = 4) -> np.ndarray:
    """Recorded lines of a white track (230) with one dark band (20) over pixels 60-79, constant columns 255."""
    lines = np.full((n, 143), 230, np.uint8)
    lines[:, 60:80] = 20
    lines[:, [0, 1, 142]] = 255
    return lines


def _dark(line: np.ndarray) -> int:
    return int((line < 100).sum())


def test_every_axis_gives_recorded_uint8_lines_with_the_tables_constant_columns_and_is_seeded():
    lines = _lines()
    for axis in SHIFT_AXES:
        for severity in SEVERITIES:
            out = shift_lines(lines, axis, severity, seed=3)
            assert out.dtype == np.uint8 and out.shape == lines.shape, axis
            assert (out[:, [0, 1, 142]] == 255).all(), axis
            assert np.array_equal(out, shift_lines(lines, axis, severity, seed=3)), axis
    assert not np.array_equal(shift_lines(lines, "noise", 3, seed=1), shift_lines(lines, "noise", 3, seed=2))


def test_scale_widens_the_band_on_even_lines_and_narrows_it_on_odd_ones_half_to_twice_at_severity_5():
    out = shift_lines(_lines(), "scale", 5)
    assert _dark(out[0]) == 40 and _dark(out[1]) == 10  # 20 px x 2 and / 2, about the centre
    widths = [_dark(shift_lines(_lines(), "scale", k)[0]) for k in SEVERITIES]
    assert widths == sorted(widths) and widths[0] > 20


def test_offset_slides_the_view_both_ways_and_keeps_the_band():
    out = shift_lines(_lines(), "offset", 5)  # 24 px
    assert np.flatnonzero(out[0] < 100).tolist() == list(range(36, 56))
    assert np.flatnonzero(out[1] < 100).tolist() == list(range(84, 104))


def test_the_optical_axes_act_on_raw_light_and_grow_with_severity():
    lines = _lines()
    centre, edge = 71, 3
    vignetted = [raw_from_recorded(shift_lines(lines, "vignetting", k))[0] for k in SEVERITIES]
    losses = [1 - v[edge] / raw_from_recorded(lines)[0, edge] for v in vignetted]
    assert losses == sorted(losses) and 0.1 < losses[0] and losses[-1] < 0.65
    assert all(v[centre] == raw_from_recorded(lines)[0, centre] for v in vignetted)  # the axis keeps its light
    lifted = [raw_from_recorded(shift_lines(lines, "black_level", k))[0, centre] for k in SEVERITIES]
    assert np.allclose(np.diff([20.0, *lifted]), [8, 8, 8, 12, 12])
    flared = [raw_from_recorded(shift_lines(lines, "flare", k))[0] for k in SEVERITIES]
    contrast = [f[100] - f[centre] for f in flared]
    assert contrast == sorted(contrast, reverse=True)
    gained = shift_lines(lines, "gain", 5)
    assert raw_from_recorded(gained)[1, 100] == np.rint(raw_from_recorded(lines)[1, 100] / 2)
    blurred = shift_lines(lines, "blur", 5)[0]
    assert 20 < blurred[60] < 230 and blurred[100] == 230  # the band's edge spreads, the white far away stays


def test_bad_requests_are_named():
    with pytest.raises(ConfigError, match="shift axis 'fog': expected one of scale, offset"):
        shift_lines(_lines(), "fog", 1)
    with pytest.raises(ConfigError, match="severity 6"):
        shift_lines(_lines(), "scale", 6)
    with pytest.raises(ConfigError, match=r"lines of shape \(143,\)"):
        shift_lines(_lines()[0], "scale", 1)
