"""The two-processor car as firmware on two emulated boards, driving the simulated track in lockstep."""

from __future__ import annotations

import os
import shutil
from dataclasses import replace

import numpy as np
import pytest

from tinydrive.car.drive import ExpertDrive, FleetDrive
from tinydrive.car.drivers import StudentDriver
from tinydrive.car.firmware import ControllerSettings
from tinydrive.car.testdrive import drive_laps
from tinydrive.data.lut import apply_published_lut
from tinydrive.deploy.host import int8_predictor
from tinydrive.errors import CarError
from tinydrive.expert.cva import CVAConfig
from tinydrive.nets.models import build
from tinydrive.quant.quantize import quantize
from tinydrive.sim.world import VectorWorld, WorldConfig

IN_CI = os.environ.get("CI", "").lower() == "true"
pytestmark = pytest.mark.skipif((shutil.which("arm-none-eabi-gcc") is None or shutil.which("qemu-system-arm") is None)
                                and not IN_CI, reason="needs gcc-arm-none-eabi and qemu-system-arm (required in CI)")
LINES = np.random.default_rng(0).integers(0, 256, (64, 143)).astype(np.uint8)
STEPS = 150


@pytest.fixture(scope="module")
def model():
    return quantize(build("vnn1", seed=1), LINES)


def _in_process(model, driver: str, seed: int, steps: int):
    from tinydrive.car.qemu import record_steps

    world = VectorWorld(1, WorldConfig(), seed=seed)
    log = record_steps(world)
    if driver == "student":
        drive = FleetDrive(world, int8_predictor(model), StudentDriver(), safety_px=None, seed=seed)
    else:
        drive = ExpertDrive(world)
    record = drive_laps(drive, 1, steps)
    record.pop("seconds")
    return record, log


@pytest.mark.parametrize("driver", ["student"])  # the expert drives the loop's test below
def test_the_emulated_car_drives_command_for_command_as_the_in_process_car(model, driver, tmp_path):
    from tinydrive.car.qemu import QemuCar, QemuDrive, command_log

    with QemuCar(model, ControllerSettings(driver=driver), folder=tmp_path) as car:
        drive = QemuDrive(car, VectorWorld(1, WorldConfig(), seed=3))
        record = drive_laps(drive, 1, STEPS)
        status = car.status()
    record.pop("seconds")
    expected, log = _in_process(model, driver, 3, STEPS)
    # every step: the state the car acted on, where it aimed (None: straight on), the next exposure
    assert command_log(drive.commands[:len(log)]) == log and len(log) == STEPS
    assert record == expected
    assert status.active_version == 1 and status.lines == (STEPS + 1 if driver == "student" else STEPS // 4 + 1)
    # a SAMPLE's line is the student's input: the published table over the frame's Cam-VNN line
    assert drive.samples and all(0 <= s.step <= STEPS for s in drive.samples)
    assert all(s.sample.student_state != s.sample.expert_state for s in drive.samples)


def test_samples_from_a_cable_that_damages_bytes_are_never_corrupted_and_the_drive_goes_on(model, tmp_path):
    from tinydrive.car.qemu import QemuCar, QemuDrive

    settings = ControllerSettings(driver="student", watchdog_ms=200)
    with QemuCar(model, settings, folder=tmp_path, link_faults=1e-3, fault_seed=1) as car:
        drive = QemuDrive(car, VectorWorld(1, WorldConfig(), seed=4))
        shown = {}
        original = drive._analyse

        def remember(frame):
            shown[car.frame_id + 1] = apply_published_lut(frame.student[0]).tobytes()
            return original(frame)

        drive._analyse = remember
        record = drive_laps(drive, 1, STEPS)
        faults = car.relay.counts.to_json()["faults"]
        controller, accelerator = car.controller_status(), car.accelerator_counters()
    # what the cable damaged is refused on both sides, counted by reason; a lost PREDICTION is a lost frame
    assert sum(controller["rejected"].values()) > 0 and controller["frames_lost"] > 0
    assert set(accelerator["rejected"]) == set(controller["rejected"]) and accelerator["lines"] == STEPS + 1
    assert sum(sum(k.values()) for k in faults.values()) > 0 and record["steps"] == STEPS
    assert drive.samples and all(s.sample.pixels == shown[s.sample.frame_id] for s in drive.samples)
    # and the student's state in each is what the model says of that line: no damaged PREDICTION was taken
    lines = np.frombuffer(b"".join(s.sample.pixels for s in drive.samples), np.uint8).reshape(-1, 143)
    assert [s.sample.student_state for s in drive.samples] == list(int8_predictor(model)(lines).argmax(axis=1))


@pytest.mark.parametrize("processor", ["controller", "accelerator"])
def test_a_processor_that_stops_ends_the_drive_with_one_line_naming_it_and_keeps_the_samples(model, processor,
                                                                                            tmp_path):
    from tinydrive.car.qemu import QemuCar, QemuDrive

    with QemuCar(model, ControllerSettings(driver="student"), folder=tmp_path, timeout_s=5.0) as car:
        drive = QemuDrive(car, VectorWorld(1, WorldConfig(), seed=3))
        step = drive.reset()
        for _ in range(8):
            step = drive.step()
        kept = list(drive.samples)
        board = getattr(car, processor)
        board.process.kill()
        board.process.wait(10)
        with pytest.raises(CarError, match=rf"^{processor}: ") as caught:
            for _ in range(50):
                step = drive.step()
    assert "\n" not in str(caught.value) and drive.samples[:len(kept)] == kept and step.frame is not None


#: An expert as a team's calibration makes it (tinydrive.expert.calibrate: its rules on, its own gates), which
#: drives the simulated track as well as the default one (99.2 % against 99.1 % on 16 cars x 1500 frames).
CALIBRATED = CVAConfig(input="raw", edge_contrast=0.25, bright_floor_lines=True, stripes_inside=True,
                       crossing_after_turns=True, stripe_dark_level=0.8, min_track_px=40, vote_frames=5)


def test_loop_with_the_emulated_car_equals_the_in_process_loop_in_samples_and_students(tmp_path):
    """With a team's calibrated expert: the car's controller firmware labels what the in-process expert does,
    and the calibration is what labels (the default expert's loop collects other samples)."""
    from safetensors.numpy import load_file

    from tinydrive.loop.imitation import ImitationLoop, LoopConfig, read_manifest
    from tinydrive.loop.schedule import LoopSchedule, Point
    from tinydrive.loop.store import SampleStore

    schedule = replace(LoopSchedule(), initial_per_class=20,
                       points=(Point("initial", "initial"), Point("+25%", "collect", 0.25),
                               Point("+50%", "collect", 0.5)))
    runs = {}
    for name, car, expert in (("process", "process", CALIBRATED), ("qemu", "qemu", CALIBRATED),
                              ("default", "process", None)):
        config = LoopConfig(models=("vnn1",), deployed="vnn1", seeds=(0,), epochs=2, cars=1, test_per_class=10,
                            car=car, expert=expert)
        out = tmp_path / name
        ImitationLoop(out, config, schedule, progress=False,
                      sets_from=tmp_path / "process" if name != "process" else None).run()
        with SampleStore(out / "samples.sqlite") as store:
            runs[name] = (store.read(), read_manifest(out))
    (samples, _), (car_samples, manifest) = runs["process"], runs["qemu"]
    assert len(samples.lines) == 70
    for name in vars(samples):
        assert np.array_equal(getattr(samples, name), getattr(car_samples, name)), name
    assert manifest["config"]["expert"] == CALIBRATED.to_json()
    default = runs["default"][0]
    assert not np.array_equal(default.lines, samples.lines) and not np.array_equal(default.expert_state,
                                                                                   samples.expert_state)
    for point in manifest["points"][1:]:  # pushed over the link before the collection, into the other slot
        assert point["car"]["pushed"] and point["car"]["status"]["active_version"] == point["car"]["version"]
    assert [p["car"]["status"]["active_slot"] for p in manifest["points"][1:]] == [0, 1]
    controller = manifest["points"][-1]["car"]["controller"]  # since the car booted
    assert controller["frames_lost"] == 0 and controller["samples"] >= 70 and sum(controller["rejected"].values()) == 0
    for folder in sorted((tmp_path / "process" / "points").rglob("*.safetensors")):
        twin = tmp_path / "qemu" / folder.relative_to(tmp_path / "process")
        mine, theirs = load_file(folder), load_file(twin)
        assert mine.keys() == theirs.keys() and all(np.array_equal(mine[k], theirs[k]) for k in mine), folder


def test_car_drive_and_car_build_on_the_command_line(model, tmp_path):
    import json
    import subprocess
    import sys

    from tinydrive.loop.store import SampleStore

    quantized = model.save(tmp_path / "vnn1.int8.safetensors")

    def tinydrive(*args: str) -> dict:
        done = subprocess.run([sys.executable, "-m", "tinydrive.cli", *args, "--json"], capture_output=True,
                              text=True, timeout=600)
        assert done.returncode == 0, done.stderr
        return json.loads(done.stdout)

    result = tinydrive("car", "drive", str(quantized), "--seconds", "0.3", "--seed", "5", "--check", "-q",
                       "--out", str(tmp_path / "drive"))
    assert result["steps"] == 60 and result["equal_to_in_process"] is True and result["samples_corrupted"] == 0
    assert {"laps", "excursions", "states_right", "samples"} <= set(result)
    assert result["link"]["controller"]["frames_lost"] == 0 and result["link"]["controller"]["lines"] > 60
    with SampleStore(tmp_path / "drive" / "samples.sqlite") as store:
        assert store.count() == result["samples"] > 0
    built = tinydrive("car", "build", str(quantized), "--board", "frdm-k64f", "--out", str(tmp_path / "k64"))
    assert built["flash"].startswith("pyocd flash -t k64f ") and os.path.getsize(built["bin"]) > 10_000
    two = tinydrive("car", "build", str(quantized), "--out", str(tmp_path / "qemu"))
    assert os.path.isfile(two["controller"]) and os.path.isfile(two["accelerator"])
    assert two["expert"] == CVAConfig().to_json()
    # a team's calibration (a bare configuration is a calibration file too) goes into the controller's expert
    # with the gains of its flat field, which the controller measures itself at start-up (not built in)
    (tmp_path / "car-cva.json").write_text(json.dumps(replace(CALIBRATED, flat_field=(1.1,) * 142).to_json()))
    calibrated = tinydrive("car", "build", str(quantized), "--calibration", str(tmp_path / "car-cva.json"),
                           "--out", str(tmp_path / "calibrated"))
    assert calibrated["expert"] == CALIBRATED.to_json()
    header = next((tmp_path / "calibrated").rglob("tinydrive_cva_config.h")).read_text()
    assert f"#define TD_EDGE_CONTRAST {float(np.float32(0.25)).hex()}f " in header
    assert "#define TD_MIN_TRACK_PX 40 " in header and "#define VOTE 5 " in header
    (tmp_path / "published-cva.json").write_text(json.dumps(CVAConfig(input="published").to_json()))
    refused = subprocess.run([sys.executable, "-m", "tinydrive.cli", "car", "build", str(quantized),
                              "--calibration", str(tmp_path / "published-cva.json"), "--out", str(tmp_path / "no")],
                             capture_output=True, text=True, timeout=600)
    assert refused.returncode != 0 and "published-cva.json: field 'input' = 'published': expected 'raw'" in \
        refused.stderr and not (tmp_path / "no").exists()


def test_a_refused_update_leaves_the_car_on_its_model_and_the_loops_phase_unpushed_with_the_reason(model, tmp_path):
    from tinydrive.car.qemu import QemuCar
    from tinydrive.errors import CollectionError
    from tinydrive.loop.imitation import ImitationLoop, LoopConfig

    newer = quantize(build("vnn1", seed=2), LINES)
    other = quantize(build("vnn2", seed=2), LINES)
    with QemuCar(model, ControllerSettings(), folder=tmp_path, version=3) as car:
        with pytest.raises(CarError, match=r"^accelerator: the model update \(version 2\) failed: .*old"):
            car.push(newer, 2)  # older than the running version 3
        with pytest.raises(CarError, match=r"^accelerator: the model update \(version 4\) failed"):
            car.push(other, 4)  # another network's image: its layers are not the firmware's
        assert (car.status().active_version, car.status().active_slot) == (3, 0)
        loop = ImitationLoop(tmp_path / "run", LoopConfig(models=("vnn1",), deployed="vnn1", cars=1, car="qemu"))
        loop._car = car
        record: dict = {}
        with pytest.raises(CollectionError, match="not deployed"):
            loop._deploy_to_car(newer, 2, record)
        assert record["car"]["pushed"] is False and "old" in record["car"]["refused"]
        assert car.status().active_version == 3
        loop._deploy_to_car(newer, 5, record)  # a newer version goes into the other slot
        assert record["car"]["pushed"] and record["car"]["status"] == {"active_slot": 1, "active_version": 5,
                                                                       "other_version": 3}
        loop._car = None
