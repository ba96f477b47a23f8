"""Who drives the loop (expert, student, DAgger with a safety override), rehearsal, the test drive, and the faults
of a loop run: a damaged sample store on resume, a full disk while storing samples."""

from __future__ import annotations

import json
import shutil
from dataclasses import replace

import numpy as np
import pytest

from test_hardening import run_cli
from test_loop import SCHEDULE, SMALL
from test_loop_store import _batch
from tinydrive.data.dataset import Dataset, Split
from tinydrive.errors import ConfigError, RunError
from tinydrive.car.drive import FleetDrive
from tinydrive.car.drivers import DaggerDriver, StudentDriver
from tinydrive.loop.imitation import ImitationLoop, LoopConfig, read_manifest, rehearsal_buffer
from tinydrive.loop.store import SampleStore
from tinydrive.loop.wheel import WheelConfig, read_wheel, wheel_test
from tinydrive.sim.world import VectorWorld
from tinydrive.states import LINE_WIDTH, STATES


def _always(state: str):
    """A student that answers ``state`` for every line (int8 logits)."""
    def predict(lines):
        logits = np.zeros((len(lines), len(STATES)), dtype=np.int8)
        logits[:, STATES.index(state)] = 100
        return logits
    return predict


@pytest.fixture(scope="module")
def dagger(tmp_path_factory):
    out = tmp_path_factory.mktemp("dagger") / "run"
    ImitationLoop(out, replace(SMALL, driver="dagger", rehearsal=70), SCHEDULE, progress=False).run()
    return out


def test_the_students_states_drive_the_speed_zones():
    world = VectorWorld(4, seed=3)
    drive = FleetDrive(world, _always("StartSpeedLimit"), StudentDriver())
    drive.reset()
    step = drive.step()
    assert not step.expert_drives.any()
    assert world.limited.all()  # the student saw StartSpeedLimit everywhere: every car is in a speed zone
    drive = FleetDrive(world, _always("EndSpeedLimit"), StudentDriver())
    drive.reset()
    drive.step()
    assert not world.limited.any()


def test_dagger_hands_the_wheel_to_the_expert_at_its_share_and_the_safety_override_near_the_edge():
    drive = FleetDrive(VectorWorld(16, seed=1), _always("Straight"), DaggerDriver(0.5), seed=2)
    step = drive.reset()
    shares = []
    for _ in range(40):
        shares.append(step.expert_drives.mean())
        step = drive.step()
    assert 0.4 < np.mean(shares) < 0.6
    # a safety margin of a fraction of a pixel: whenever the expert sees the centre off the middle, it drives
    drive = FleetDrive(VectorWorld(8, seed=1), _always("Straight"), StudentDriver(), safety_px=0.01)
    step = drive.reset()
    for _ in range(20):
        seen = np.isfinite(step.expert_centre_px) & (np.abs(step.expert_centre_px - 71.5) > 0.01)
        assert np.array_equal(step.expert_drives, seen)
        step = drive.step()
    with pytest.raises(ConfigError, match="beta = 1.5: expected a probability"):
        DaggerDriver(1.5)
    with pytest.raises(ConfigError, match="dagger_beta = 1.5: expected a probability"):
        LoopConfig(driver="expert", dagger_beta=1.5)
    with pytest.raises(ConfigError, match="driver 'robot': expected one of expert, student, dagger"):
        LoopConfig(driver="robot")


def test_a_marshal_puts_a_car_that_left_the_track_back_on_it():
    world = VectorWorld(3, seed=4)
    world.x[1] += 2.0  # two metres to the side: off the track
    assert world.observe().off_track.tolist() == [False, True, False]
    piece, lap, x0 = world.piece.copy(), world.lap.copy(), world.x.copy()
    world.place_on_track(world.observe().off_track)
    frame = world.observe()
    assert not frame.off_track.any()
    assert np.array_equal(world.piece, piece) and np.array_equal(world.lap, lap)
    assert world.x[0] == x0[0] and world.x[2] == x0[2]  # the others untouched


def test_a_dagger_loop_records_who_drove_every_sample_and_decays_beta(dagger):
    manifest = read_manifest(dagger)
    collects = [p for p in manifest["points"] if p["kind"] == "collect"]
    assert [p["beta"] for p in collects] == [0.5, 0.25]
    assert all(p["driver"] == "dagger" and p["student_frames"] > 0 for p in collects)
    with SampleStore(dagger / "samples.sqlite") as store:
        drivers = set(store.read().driver)
    assert drivers == {"expert", "student"}


def test_rehearsal_adds_a_class_balanced_buffer_of_earlier_conditions_to_every_retraining(dagger):
    manifest = read_manifest(dagger)
    initial_rows = 7 * 30
    for p in manifest["points"]:
        if p["kind"] == "collect":
            assert p["training_rows"] == initial_rows + round(p_target(p) * initial_rows) + 70
    rng = np.random.default_rng(0)
    states = np.repeat(np.arange(7), [50, 50, 50, 50, 50, 50, 3])
    pool = Dataset("pool", {"training": Split(rng.integers(0, 256, (len(states), LINE_WIDTH), dtype=np.uint8),
                                              states, [f"{i}Image.jpeg" for i in range(len(states))],
                                              np.arange(len(states)))})
    buffer = rehearsal_buffer([pool], 70, seed=1).split("training")
    counts = np.bincount(buffer.states, minlength=7)
    assert counts.tolist() == [10, 10, 10, 10, 10, 10, 3]  # the rare state gives all it has


def p_target(point: dict) -> float:
    return {"+25%": 0.25, "+50%": 0.5}[point["name"]]


def test_the_student_at_the_wheel_is_measured_against_the_expert_on_the_same_sessions(dagger, capsys):
    result = wheel_test(dagger, "+25%", WheelConfig(laps=1, cars=2, max_lap_s=4.0), progress=False)
    for who in ("expert", "student"):
        r = result[who]
        assert r["frames"] == r["cars"] * r["steps"] or r["cars_finished"] > 0
        assert 0 <= r["excursions"] <= r["frames"] and 0 <= r["state_accuracy"] <= 1
    assert result["student"]["state_accuracy"] != result["expert"]["state_accuracy"]
    assert set(read_wheel(dagger)) == {"+25%"}
    wheel_test(dagger, "+25%", WheelConfig(laps=1, cars=2, max_lap_s=1.0, environment="initial"), progress=False)
    assert set(read_wheel(dagger)) == {"+25%", "+25% @ initial"}
    with pytest.raises(RunError, match=r"--environment 'moon': expected one of deployment, initial, \+25%, \+50%"):
        wheel_test(dagger, None, WheelConfig(environment="moon"), progress=False)
    code, out, err = run_cli(capsys, "loop", "wheel", dagger, "--point", "+75%")
    assert code == 1 and "--point '+75%': expected a finished point" in err
    code, out, err = run_cli(capsys, "loop", "report", dagger, "--compare", dagger)
    assert code == 0, err
    assert "Test drive (`tinydrive loop wheel`), the +25% student" in (dagger / "report.md").read_text()


def test_resuming_a_loop_whose_sample_store_is_damaged_names_the_file_and_stores_nothing(dagger, tmp_path):
    copy = tmp_path / "run"
    shutil.copytree(dagger, copy)
    store_path = copy / "samples.sqlite"
    data = bytearray(store_path.read_bytes())
    data[len(data) // 2:len(data) // 2 + 4096] = b"\xff" * 4096
    store_path.write_bytes(bytes(data))
    before = json.loads((copy / "loop.json").read_text())
    with pytest.raises(RunError, match=r"samples\.sqlite: .*(damaged|not a readable)"):
        ImitationLoop(copy, replace(SMALL, driver="dagger", rehearsal=70), SCHEDULE, resume=True,
                      progress=False).run()
    assert json.loads((copy / "loop.json").read_text())["points"] == before["points"]


def test_a_full_disk_while_storing_samples_is_one_error_and_the_committed_samples_stay(tmp_path):
    path = tmp_path / "s.sqlite"
    with SampleStore(path) as store:
        store.add("+25%", 0, _batch(20, 1))
        pages = store._db.execute("PRAGMA page_count").fetchone()[0]
        store._db.execute(f"PRAGMA max_page_count = {pages}")  # SQLite's own SQLITE_FULL, as on a full disk
        with pytest.raises(RunError, match=r"s\.sqlite: could not store a batch of phase '\+25%' \(database or "
                                           r"disk is full\); the samples committed before are intact"):
            store.add("+25%", 0, _batch(2000, 2))
        assert store.count() == 20
    with SampleStore(path) as again:
        again.check()
        assert again.count() == 20
