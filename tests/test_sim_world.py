"""The world: deterministic, physically scaled camera, EMVA noise, the published file format."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from tinydrive.data.lut import raw_from_recorded
from tinydrive.data.writer import encode_line
from tinydrive.errors import ConfigError, SimError
from tinydrive.data import load_dataset
from tinydrive.data.lut import LUT_CONSTANT_COLUMNS, LUT_KNEE, LUT_OFFSET, apply_published_lut
from tinydrive.sim.camera import CameraConfig, SceneRanges, flicker_gain, jpeg_round_trip
from tinydrive.sim.world import VectorWorld, WorldConfig
from tinydrive.states import NUM_STATES, STATE_INDEX

NOMINAL = WorldConfig().with_scene(SceneRanges.nominal())


def _run(seed: int, steps: int = 60):
    w = VectorWorld(4, seed=seed)
    frames = [w.reset()] + [w.step() for _ in range(steps)]
    return np.stack([f.student for f in frames]), np.stack([f.expert for f in frames]), np.stack(
        [f.truth for f in frames])


def test_same_seed_same_frames_byte_for_byte():
    a, b = _run(3), _run(3)
    for x, y in zip(a, b):
        assert x.tobytes() == y.tobytes()
    c = _run(4)
    assert a[0].tobytes() != c[0].tobytes()


def test_frames_have_the_published_shape():
    f = VectorWorld(3, seed=0).reset()
    assert f.student.shape == (3, 143) and f.student.dtype == np.uint8
    assert f.expert.shape == (3, 143)
    assert np.all(f.student[:, 0] == CameraConfig().non_pixel_value)  # index 0 is not a pixel


def test_scale_is_072_cm_per_pixel_and_straight_shows_78_px_of_white():
    cam = CameraConfig()
    assert cam.pixel_m == pytest.approx(0.0072, rel=0.01)
    w = VectorWorld(64, NOMINAL, seed=1)
    f = w.reset()
    widths = []
    for _ in range(400):
        f = w.step()
        straight = (f.truth == STATE_INDEX["Straight"]) & (np.abs(f.true_centre_px - 71.5) < 5)
        for line in f.expert[straight]:
            white = line[1:] > 0.8 * np.percentile(line[1:], 95)
            widths.append(white.sum())
    # spec section 2: the white between the edge lines is 74-82 px on Straight frames
    assert 72 <= np.median(widths) <= 84


def test_oracle_driver_laps_the_circuit_and_sees_every_state():
    w = VectorWorld(8, seed=2)
    f = w.reset()
    seen = np.zeros(NUM_STATES, dtype=int)
    for _ in range(7000):  # 35 s: a 20 m lap at 1 m/s, half speed in the limit zone
        f = w.step()
        np.add.at(seen, f.truth, 1)
        assert not f.off_track.any()
    assert np.all(f.lap >= 1)
    assert np.all(seen > 0)


def test_signal_is_linear_in_exposure_and_noise_follows_emva():
    w = VectorWorld(1, NOMINAL, seed=5)
    w.reset()
    means, stds = {}, {}
    for exposure in (0.5, 1.0):
        w.expert_exposure_ms[:] = exposure
        lines = w.calibration_lines(400)[:, 0, 60:84].astype(float)  # centre pixels, white target
        means[exposure] = lines.mean()
        stds[exposure] = lines.std(axis=0).mean()  # temporal noise per pixel
    offset = CameraConfig().black_offset_dn
    assert (means[1.0] - offset) / (means[0.5] - offset) == pytest.approx(2.0, rel=0.03)
    cam = CameraConfig()
    signal = means[1.0] - offset
    expected = np.sqrt(cam.gain_dn_per_e * signal + cam.read_noise_dn ** 2 + 1 / 12)
    assert stds[1.0] == pytest.approx(expected, rel=0.15)


def test_flicker_averages_out_over_a_full_mains_period():
    one = flicker_gain(np.array([0.02]), np.array([0.3]), np.array([0.05]), np.array([10.0]))
    assert one[0] == pytest.approx(1.0, abs=1e-6)
    short = flicker_gain(np.array([0.02]), np.array([np.pi / 2]), np.array([0.0005]), np.array([1.0]))
    assert abs(short[0] - 1.0) > 0.015


def test_the_lookup_table_and_jpeg_match_the_published_files(published):
    """The published Dset-1.0 and Dset-2.0 hold (nearly) nothing in the band the table leaves empty
    (above LUT_KNEE + JPEG ringing, below LUT_KNEE + LUT_OFFSET): per grey level, well under a tenth of
    the levels just below and just above it, and their edge columns are bright; what the camera writes
    through the table has the same gap and survives the JPEG round trip."""
    low, high = LUT_KNEE + 6, LUT_KNEE + LUT_OFFSET - 6
    for name in ("Dset-1.0", "Dset-2.0"):
        recorded = load_dataset(published / f"{name}.tar.gz").split("test").lines
        levels = np.bincount(recorded[:, 2:142].ravel(), minlength=256) / recorded[:, 2:142].size
        inside = levels[low:high].mean()
        assert inside < 0.1 * levels[low - 30:LUT_KNEE].mean() and inside < 0.1 * levels[high:high + 30].mean()
        assert (recorded[:, list(LUT_CONSTANT_COLUMNS)] >= 190).mean() > 0.998
    raw = np.tile(np.arange(0, 143, dtype=np.uint8), (2, 1))
    y = apply_published_lut(raw)
    assert not np.any((y > 94) & (y < 188)) and np.all(y[:, [0, 1, 142]] == 255)
    assert np.array_equal(raw_from_recorded(y)[:, 2:142], raw[:, 2:142].astype(np.float32))
    from PIL import Image
    import io

    rt = jpeg_round_trip(y[:1])
    assert np.array_equal(rt[0], np.asarray(Image.open(io.BytesIO(encode_line(y[0]))))[0])


def test_bad_arguments_are_clear_errors():
    w = VectorWorld(2, seed=0)
    with pytest.raises(SimError, match=r"line_centre_px has shape \(3,\): expected \(2,\)"):
        w.step(line_centre_px=np.zeros(3))
    with pytest.raises(SimError, match="0.01-94.4 ms"):
        w.step(expert_exposure_ms=200.0)
    with pytest.raises(ConfigError, match="student_exposure_ms = 0"):
        WorldConfig(student_exposure_ms=0)
    with pytest.raises(ConfigError, match=r"SceneRanges.floor_reflectance"):
        SceneRanges(floor_reflectance=(0.8, 0.2))
    with pytest.raises(ConfigError, match="num_cars"):
        VectorWorld(0)
    with pytest.raises(ConfigError, match="CameraConfig.fill_factor"):
        replace(CameraConfig(), fill_factor=1.5)
