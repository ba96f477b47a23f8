"""The loop's scenario: one schedule object from Python or a file, every mistake named; the deployment shifts
the simulator gained do what they say."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest
import yaml

from tinydrive.errors import ConfigError
from tinydrive.car.drive import ExpertDrive
from tinydrive.loop.schedule import DEPLOYMENT, LoopSchedule, Point, load_schedule
from tinydrive.sim.camera import SceneRanges
from tinydrive.sim.track import circuit_by_name
from tinydrive.sim.world import VectorWorld, WorldConfig
from tinydrive.states import STATES


def test_the_default_schedule_round_trips_through_yaml_and_json(tmp_path):
    schedule = LoopSchedule()
    (tmp_path / "s.yaml").write_text(yaml.safe_dump(schedule.to_json()))
    (tmp_path / "s.json").write_text(json.dumps(schedule.to_json()))
    assert load_schedule(tmp_path / "s.yaml") == schedule == load_schedule(tmp_path / "s.json")
    assert [p.name for p in schedule.points] == ["initial", "dset-all", "+25%", "+50%", "+100%"]
    last = schedule.environment_of(schedule.points[-1]).world()
    assert last.circuit == "deployment" and last.scene.light_dn_per_ms[0] > DEPLOYMENT.light_dn_per_ms[0]


def test_a_user_schedule_replaces_only_what_it_names(tmp_path):
    path = tmp_path / "mine.yaml"
    path.write_text("deployment: {circuit: figure-eight, speed_m_s: 1.6}\n"
                    "points:\n  - {name: start, kind: initial}\n  - {name: more, kind: collect, target: 0.5}\n")
    schedule = load_schedule(path)
    assert schedule.deployment.circuit == "figure-eight" and schedule.deployment.light_dn_per_ms is None
    assert schedule.points == (Point("start", "initial"), Point("more", "collect", 0.5))
    assert schedule.initial_per_class == LoopSchedule().initial_per_class


@pytest.mark.parametrize("text,needle", [
    ("points: [{name: a, kind: train}]", r"points\[0\]: point 'a': kind 'train': expected one of initial"),
    ("points: [{name: i, kind: initial}, {name: b, kind: collect, target: 0.5}, {name: c, kind: collect, "
     "target: 0.25}]", "collect targets must increase, got \\[0.5, 0.25\\]"),
    ("points: [{name: b, kind: collect, target: 0.5}]", "the first point must train a student"),
    ("deployment: {light: [1, 2]}", "deployment: unknown field 'light'"),
    ("deployment: {floor_reflectance: [0.8, 0.2]}", r"deployment: SceneRanges.floor_reflectance = \(0.8, 0.2\)"),
    ("deployment: {circuit: nowhere}", "deployment: unknown circuit 'nowhere'"),
    ("repeats: 3", "unknown field 'repeats'"),
    ("points: [{name: i, kind: initial, seeds: 3}]", r"points\[0\]: unknown field\(s\) seeds"),
    ("[unclosed", "not valid YAML"),
])
def test_a_bad_schedule_file_is_one_error_naming_the_file_and_field(tmp_path, text, needle):
    path = tmp_path / "bad.yaml"
    path.write_text(text)
    with pytest.raises(ConfigError, match=needle) as info:
        load_schedule(path)
    assert str(info.value).startswith(str(path))


def _white_width_px(height_m: float) -> float:
    scene = replace(SceneRanges.nominal(), camera_height_m=(height_m, height_m), shadow_probability=0.0)
    world = VectorWorld(64, WorldConfig().with_scene(scene), seed=4)
    world.reset()
    on_straight = world.circuit.arrays["state"][world.piece] == STATES.index("Straight")
    irradiance = world.render_irradiance()[on_straight]
    return float(np.median((irradiance > 0.8).sum(axis=1)))


def test_a_camera_mounted_higher_sees_the_track_narrower_by_the_slant_distance():
    low, high = _white_width_px(0.20), _white_width_px(0.30)
    expected = np.hypot(0.30, 0.40) / np.hypot(0.20, 0.40)  # the footprint of a pixel grows with the slant
    assert low / high == pytest.approx(expected, rel=0.05)


def test_a_spot_light_brightens_a_band_of_the_line():
    plain = VectorWorld(16, WorldConfig().with_scene(SceneRanges.nominal()), seed=2)
    lit = VectorWorld(16, WorldConfig().with_scene(replace(SceneRanges.nominal(), spot_probability=1.0,
                                                           spot_gain=(1.0, 1.0))), seed=2)
    assert plain.render_irradiance().max() < 1.3 < lit.render_irradiance().max()


def test_the_deployment_circuit_shows_every_state_and_the_expert_drives_it():
    circuit = circuit_by_name("deployment")
    assert {p.state for p in circuit.pieces} == set(STATES)
    drive = ExpertDrive(VectorWorld(8, WorldConfig(circuit="deployment"), seed=0))
    step = drive.reset()
    right = off = 0
    for _ in range(600):
        step = drive.step()
        right += int((step.expert_state == step.frame.truth).sum())
        off += int(step.frame.off_track.sum())
    assert right / (8 * 600) > 0.9 and off == 0
