"""The simulator's per-car randomisation: every range listed, overridable, checked, and other cars outside it."""

from __future__ import annotations

import hashlib
import json
import re
from dataclasses import fields, replace

import numpy as np
import pytest
from typer.testing import CliRunner

from tinydrive.car.generate import (OTHER_CAR_NAMES, OTHER_CARS, TRAINING_SCENE, other_car_configs, other_car_sets,
                                    outside_training)
from tinydrive.cli import app
from tinydrive.data import load_dataset
from tinydrive.errors import ConfigError
from tinydrive.sim.camera import CameraConfig, SceneRanges, ground_points, range_fields
from tinydrive.sim.ranges import RANGE_OPTIONS, parse_span, with_ranges
from tinydrive.sim.world import VectorWorld, WorldConfig
from tinydrive.states import STATES

runner = CliRunner()
STEADY = replace(SceneRanges.nominal(), shadow_probability=0.0, gradient_linear=(0.0, 0.0),
                 gradient_quad=(0.0, 0.0))


def _world(seed: int = 3, cars: int = 64, **changes) -> VectorWorld:
    return VectorWorld(cars, WorldConfig().with_scene(replace(STEADY, **changes)), seed=seed)


def _straight_white_px(world: VectorWorld) -> float:
    """Median count of pixels on white track, on cars whose whole line lies on a Straight piece."""
    world.reset()
    on_straight = world.circuit.arrays["state"][world.piece] == STATES.index("Straight")
    irradiance = world.render_irradiance()[on_straight]
    return float(np.median((irradiance > 0.8).sum(axis=1)))


def test_the_default_world_still_gives_the_frames_it_gave_before_the_camera_ranges_existed():
    # digest of these frames at commit aa353cc, before SceneRanges had roll, offset, sensor and finish fields
    digest = hashlib.sha256()
    world = VectorWorld(4, seed=7)
    for frame in [world.reset()] + [world.step() for _ in range(30)]:
        digest.update(frame.student.tobytes() + frame.expert.tobytes() + frame.truth.astype("int64").tobytes())
    assert digest.hexdigest() == "77073ede70ffca16c72270dda0833f922a7419155bb783845d8e93ccd28fec79"


def test_show_ranges_lists_every_field_with_its_unit_and_option_and_generates_nothing(tmp_path):
    result = runner.invoke(app, ["sim", "generate", "--show-ranges"])
    assert result.exit_code == 0, result.output
    lines = {line.split()[0]: line for line in result.output.splitlines()[1:]}
    assert set(lines) == {f.name for f in fields(SceneRanges)}
    for row in range_fields():
        assert row.unit in lines[row.name] and row.models in lines[row.name]
        if row.option:
            assert row.option in lines[row.name]
    assert lines["camera_height_m"].split()[1:3] == ["0.25", "0.25"]  # None: the camera's own, fixed
    assert not list(tmp_path.iterdir())


def test_show_ranges_reflects_the_overrides_in_their_fields_units():
    result = runner.invoke(app, ["sim", "generate", "--show-ranges", "--camera-height-cm", "15:35", "--roll-deg",
                                 "-3:3", "--lateral-offset-cm", "5", "--light", "40,60"])
    assert result.exit_code == 0, result.output
    rows = {line.split()[0]: line.split()[1:5] for line in result.output.splitlines()[1:]}
    assert rows["camera_height_m"] == ["0.15", "0.35", "m", "per"]
    assert rows["camera_roll_deg"] == ["-3", "3", "deg", "per"]
    assert rows["camera_offset_m"] == ["0.05", "0.05", "m", "per"]
    assert rows["light_dn_per_ms"] == ["40", "60", "DN/ms", "per"]


def test_every_option_show_ranges_names_is_accepted_by_sim_generate():
    for option, name in RANGE_OPTIONS.items():
        meta = next(r for r in range_fields() if r.name == name)
        lo, hi = (v / meta.option_scale for v in meta.limits)
        value = round(lo + 0.25 * (hi - lo), 3)  # a quarter into the physical limits, in the option's unit
        result = runner.invoke(app, ["sim", "generate", "--show-ranges", option, str(value)])
        assert result.exit_code == 0, (option, result.output, result.exception)
        row = next(line for line in result.output.splitlines() if line.startswith(name + " "))
        assert row.split()[1] == f"{value * meta.option_scale:.4g}", (option, row)


def test_the_training_world_is_what_show_ranges_prints_with_training_world():
    result = runner.invoke(app, ["sim", "generate", "--show-ranges", "--training-world"])
    rows = {line.split()[0]: line.split()[1:3] for line in result.output.splitlines()[1:]}
    for r in range_fields(replace(CameraConfig(), scene=TRAINING_SCENE)):
        assert rows[r.name] == [f"{r.low:.4g}", f"{r.high:.4g}"], r.name


def test_every_main_axis_has_an_option():
    for name in ("camera_height_m", "lookahead_m", "camera_roll_deg", "camera_offset_m", "psf_sigma_px",
                 "vignetting_quad", "black_level_dn", "sensor_gain", "read_noise_dn", "light_dn_per_ms"):
        assert name in RANGE_OPTIONS.values(), name


def test_a_higher_camera_is_drawn_per_car_and_sees_the_track_narrower():
    camera = with_ranges(CameraConfig(), options={"--camera-height-cm": "30:35"})
    world = VectorWorld(32, WorldConfig(camera=camera), seed=1)
    assert np.all((world.height_m >= 0.30) & (world.height_m <= 0.35)) and np.ptp(world.height_m) > 0.02
    low = _straight_white_px(_world(camera_height_m=(0.15, 0.15)))
    high = _straight_white_px(_world(camera_height_m=(0.35, 0.35)))
    # the footprint of a pixel grows with the slant distance to the line
    assert low / high == pytest.approx(np.hypot(0.35, 0.40) / np.hypot(0.15, 0.40), rel=0.05)


def test_a_height_override_on_the_command_line_changes_the_generated_lines(tmp_path):
    def generate(name: str, *extra: str):
        out = tmp_path / name
        result = runner.invoke(app, ["sim", "generate", "--out", str(out), "--per-class", "6", "--test-per-class",
                                     "0", "--cars", "16", "--seed", "2", "--quiet", *extra])
        assert result.exit_code == 0, result.output
        return out

    plain, high = generate("plain"), generate("high", "--camera-height-cm", "34:36")
    scene = json.loads((high / "generate.json").read_text())["config"]["world"]["camera"]["scene"]
    assert scene["camera_height_m"] == [0.34, 0.36]
    a, b = (load_dataset(p).split("training").lines for p in (plain, high))
    assert a.shape == b.shape and not np.array_equal(a, b)


def test_a_rolled_camera_sees_a_slanted_line_and_no_roll_is_the_straight_line():
    cam = CameraConfig()
    ahead, left = ground_points(np.array([0.25]), np.array([0.40]), np.array([0.0]), cam.focal_plane_m(), cam.focal_mm)
    assert np.allclose(ahead, 0.40) and np.allclose(left[0], cam.sample_offsets_m(), atol=1e-12)
    ahead, left = ground_points(np.array([0.25]), np.array([0.40]), np.array([5.0]), cam.focal_plane_m(), cam.focal_mm)
    # positive roll: the right end (negative left) tips down and looks nearer, the left end farther
    assert ahead[0, -1] < 0.40 < ahead[0, 0]
    assert abs(left[0, -1]) < abs(left[0, 0])  # nearer end: smaller footprints


def test_a_roll_that_lifts_the_line_off_the_floor_is_refused_by_name():
    with pytest.raises(ConfigError, match=r"SceneRanges.camera_roll_deg .*horizon"):
        replace(CameraConfig(), scene=replace(SceneRanges(), camera_roll_deg=(-19.0, 19.0), lookahead_m=(1.5, 1.5)))


def test_an_off_axis_camera_sees_the_track_centre_shifted_by_its_offset():
    plain, off = _world(seed=5), _world(seed=5, camera_offset_m=(0.05, 0.05))
    shift = off.reset().true_centre_px - plain.reset().true_centre_px
    shift = shift[plain.circuit.arrays["state"][plain.piece] == STATES.index("Straight")]  # not across an arc
    # a camera 5 cm left of the axis sees the centreline 5 cm further right: +0.05 / 0.0072 px
    assert np.median(shift) == pytest.approx(0.05 / CameraConfig().pixel_m, rel=0.05)


def test_black_level_and_gain_change_the_sensors_output_as_drawn():
    def white_mean(**changes) -> float:
        world = _world(seed=2, cars=8, **changes)
        return float(world.calibration_lines(20, camera="student")[:, :, 60:84].mean())

    base = white_mean()
    assert white_mean(black_level_dn=(22.0, 22.0)) - base == pytest.approx(20.0, abs=0.5)  # default 2 DN
    assert (white_mean(sensor_gain=(0.5, 0.5)) - 2.0) / (base - 2.0) == pytest.approx(0.5, rel=0.02)


def test_read_noise_override_raises_the_temporal_noise():
    def noise(**changes) -> float:
        lines = _world(seed=4, cars=4, **changes).calibration_lines(200, camera="student")[:, :, 60:84]
        return float(lines.astype(float).std(axis=0).mean())

    assert noise(read_noise_dn=(5.0, 5.0)) > 2.5 * noise()


def test_grey_finish_stripes_are_drawn_in_their_own_material():
    world = _world(seed=0, cars=256, finish_reflectance=(0.5, 0.5))
    world.reset()
    irr = world.render_irradiance()
    on = world._last_stripe_type == 3  # FinishLine
    assert on.sum() > 20
    assert np.median(irr[on]) > 0.3  # tape would be ~0.04 of white


def test_markings_laid_off_centre_move_their_stripes_and_not_the_edge_lines():
    def dark_px(offset_m: float) -> list[np.ndarray]:
        world = _world(seed=3, cars=512, marking_offset_m=(offset_m, offset_m))
        frame = world.reset()
        end = np.flatnonzero(frame.truth == STATES.index("EndSpeedLimit"))[:4]
        assert end.size == 4
        return [np.flatnonzero(frame.student[j, 1:] < 20) for j in end]

    for centred, moved in zip(dark_px(0.0), dark_px(0.04)):
        # the outer dark runs (edge lines) stay, the stripes between them move 4 cm (5.6 px) to the left
        assert centred[0] == moved[0] and centred[-1] == moved[-1]
        inner_c, inner_m = centred[(centred > centred[0] + 3) & (centred < centred[-1] - 3)], \
            moved[(moved > moved[0] + 3) & (moved < moved[-1] - 3)]
        assert np.mean(inner_c) - np.mean(inner_m) == pytest.approx(0.04 / CameraConfig().pixel_m, abs=1.5)


def test_a_floor_patch_changes_the_floor_beside_the_track_only():
    plain = _world(seed=6, cars=64)
    patched = _world(seed=6, cars=64, floor_patch_probability=1.0, floor_patch_reflectance=(0.95, 0.95),
                     floor_patch_width_px=(300.0, 300.0))
    a, b = plain.render_irradiance(), patched.render_irradiance()
    white = plain._last_sums[:, 2:-2] == 4  # pixels wholly on white track (4 white subsamples)
    assert np.allclose(a[white], b[white], rtol=1e-5)
    floor = plain._last_sums[:, 2:-2] == 0
    assert np.median(b[floor] / a[floor]) > 1.3  # the floor under the patch is nearly white


def test_a_lens_whose_focus_degrades_off_axis_blurs_the_ends_more_than_the_centre():
    world = _world(seed=1, cars=4, psf_sigma_px=(0.5, 0.5), psf_edge_sigma_px=(2.0, 2.0))
    weights = world._psf  # per car and pixel: the centre tap holds most at the centre, least at the ends
    assert weights.shape == (4, 142, 9)
    assert weights[0, 71, 4] > 0.7 > 0.3 > weights[0, 0, 4] and weights[0, 0, 4] == pytest.approx(weights[0, 141, 4],
                                                                                                    rel=0.05)
    assert np.allclose(weights.sum(axis=2), 1.0, atol=1e-5)


def test_a_soft_lens_renders_a_wider_border_and_blurs_more():
    soft = _world(seed=1, cars=8, psf_sigma_px=(2.5, 2.5))
    assert soft._pad == 5 and soft._psf.shape == (8, 11)
    assert _world(seed=1, cars=8)._pad == 2


@pytest.mark.parametrize("args, needle", [
    (["--camera-height-cm", "30:20"], r"--camera-height-cm '30:20': low 30 > high 20"),
    (["--camera-height-cm", "2:30"], r"--camera-height-cm '2:30': outside the physical limits 5..100 cm"),
    (["--roll-deg", "left"], r"--roll-deg 'left': expected LO:HI"),
    (["--black-level-dn", "-5:10"], r"--black-level-dn '-5:10': outside the physical limits 0..100 DN"),
    (["--sensor-gain", "1:2:3"], r"--sensor-gain '1:2:3': expected LO:HI"),
    (["--light", "nan"], r"--light 'nan'"),
])
def test_a_bad_range_option_is_refused_naming_the_option_and_value(args, needle):
    result = runner.invoke(app, ["sim", "generate", "--show-ranges", *args])
    assert result.exit_code != 0 and isinstance(result.exception, ConfigError)
    assert re.search(needle, str(result.exception)), result.exception


@pytest.mark.parametrize("text, needle", [
    ("camera_height: [0.2, 0.3]\n", r"unknown field 'camera_height': expected a SceneRanges field"),
    ("camera_height_m: [0.3, 0.2]\n", r"field 'camera_height_m' = \[0.3, 0.2\]: low 0.3 > high 0.2"),
    ("camera_height_m: [0.2, 3.0]\n", r"field 'camera_height_m' = \[0.2, 3.0\]: outside the physical limits"),
    ("psf_sigma_px: soft\n", r"field 'psf_sigma_px' = 'soft': expected \[low, high\]"),
    ("shadow_probability: 1.5\n", r"field 'shadow_probability' = 1.5: expected a number from 0 to 1"),
    ("camera: {focal: 3}\n", r"unknown field camera.'focal'"),
    ("camera: {subsamples: 2.5}\n", r"field camera.'subsamples' = 2.5: expected an integer"),
    ("- 1\n- 2\n", r"a list: expected a mapping"),
])
def test_a_bad_ranges_file_is_refused_naming_the_file_and_field(tmp_path, text, needle):
    path = tmp_path / "car.yaml"
    path.write_text(text)
    with pytest.raises(ConfigError, match=needle) as info:
        with_ranges(CameraConfig(), file=path)
    assert str(path) in str(info.value)
    result = runner.invoke(app, ["sim", "generate", "--show-ranges", "--ranges", str(path)])
    assert isinstance(result.exception, ConfigError) and str(path) in str(result.exception)


def test_a_ranges_file_sets_any_field_and_the_options_override_it(tmp_path):
    path = tmp_path / "car.yaml"
    path.write_text("camera_height_m: [0.15, 0.35]\npsf_sigma_px: 1.2\nshadow_probability: 0.5\n"
                    "gradient_quad: [-0.1, 0.1]\ncamera: {focal_mm: 3.0}\n")
    camera = with_ranges(CameraConfig(), file=path, options={"--camera-height-cm": "20:22"})
    assert camera.scene.camera_height_m == (0.20, 0.22)
    assert camera.scene.psf_sigma_px == (1.2, 1.2) and camera.scene.shadow_probability == 0.5
    assert camera.scene.gradient_quad == (-0.1, 0.1) and camera.focal_mm == 3.0


def test_parse_span_converts_the_options_unit_to_the_fields():
    assert parse_span("15:35", "--camera-height-cm") == (0.15, 0.35)
    assert parse_span("-3:3", "--roll-deg") == (-3.0, 3.0)
    assert parse_span("7", "--lateral-offset-cm") == (0.07, 0.07)


def test_every_other_car_lies_outside_the_training_ranges():
    assert len(OTHER_CARS) >= 6 and len(set(OTHER_CAR_NAMES)) == len(OTHER_CARS)
    for car in OTHER_CARS:
        outside = outside_training(car)
        assert outside and all(outside.values()), (car.name, outside)
    drawn = {r.name: (r.low, r.high) for r in range_fields(replace(CameraConfig(), scene=TRAINING_SCENE))}
    for name, config in other_car_configs().items():
        car = dict(next(c for c in OTHER_CARS if c.name == name).scene)
        scene = config.world.scene
        for field_name, span in car.items():
            assert getattr(scene, field_name) == span
            assert span[0] > drawn[field_name][1] or span[1] < drawn[field_name][0]
        # everything else is the training world
        others = {f.name for f in fields(SceneRanges)} - set(car)
        assert all(getattr(scene, f) == getattr(TRAINING_SCENE, f) for f in others)


def test_other_car_sets_are_test_splits_of_every_state_and_report_progress(tmp_path):
    seen = []
    paths = other_car_sets(tmp_path, cars=["off-axis", "dark-sensor"], per_state=4,
                           on_progress=lambda label, kept, wanted: seen.append((label, kept, wanted)))
    assert list(paths) == ["off-axis", "dark-sensor"]
    for name, path in paths.items():
        ds = load_dataset(path)
        assert ds.split("test").counts() == {s: 4 for s in STATES}
        assert list(ds.splits) == ["test"]
    assert {label for label, _, _ in seen} == {"off-axis test", "dark-sensor test"} and seen[-1][1] == 28
    again = other_car_sets(tmp_path, cars=["off-axis"], per_state=4)  # cached: not generated again
    assert again["off-axis"] == paths["off-axis"]


def test_an_unknown_other_car_is_refused_with_the_names():
    with pytest.raises(ConfigError, match="cars = \\['blue-car'\\]: expected names from high-mast"):
        other_car_configs(["blue-car"])


def test_a_neighbouring_track_lies_on_the_floor_beside_the_cars_own_track_at_its_gap():
    gap_m = 0.08
    plain = _world(seed=6, cars=64)
    near = _world(seed=6, cars=64, neighbour_probability=1.0, neighbour_gap_m=(gap_m, gap_m))
    a, b = plain.render_irradiance(), near.render_irradiance()
    own = plain._last_sums[:, 2:-2] == 4  # pixels wholly on the car's own white track
    assert np.allclose(a[own], b[own], rtol=1e-5)  # the neighbour covers floor only
    other = (near._last_seen_sums[:, 2:-2] == 4) & (plain._last_sums[:, 2:-2] == 0)
    # the true state is the car's own track's: a neighbour whose white reaches the border makes no turn
    assert np.array_equal(near._truth()[0], plain._truth()[0]) and np.any(other[:, :3].any(axis=1))
    on_straight = near.circuit.arrays["state"][near.piece] == STATES.index("Straight")
    gaps, sides = [], []
    for car in np.flatnonzero(on_straight & other.any(axis=1) & own.any(axis=1)):
        mine, theirs = np.flatnonzero(own[car]), np.flatnonzero(other[car])
        right = near.neighbour_shift_m[car] < 0  # the line's pixels run from the car's left to its right
        sides.append(theirs.min() > mine.max() if right else theirs.max() < mine.min())
        gaps.append(theirs.min() - mine.max() if right else mine.min() - theirs.max())
    assert len(gaps) >= 5 and all(sides)
    # between the two white surfaces: this car's edge line, the floor's gap and the neighbour's edge line
    expected_px = (gap_m + 2 * near.circuit.line_width_m) / CameraConfig().pixel_m
    assert np.median(gaps) == pytest.approx(expected_px, abs=2.5)
    assert _world(seed=6, cars=8).neighbour_shift_m is None  # off by default: nothing drawn
