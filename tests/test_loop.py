"""The closed loop end to end on a small scenario: points, the run directory, report, export, resume."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from dataclasses import replace

import numpy as np
import pytest

from test_hardening import run_cli
from tinydrive.errors import ConfigError, RunError
from tinydrive.loop.imitation import ImitationLoop, LoopConfig, read_manifest
from tinydrive.loop.schedule import LoopSchedule, Point
from tinydrive.loop.store import SampleStore

SMALL = LoopConfig(models=("vnn1", "vnn2"), deployed="vnn1", seeds=(0, 1), epochs=2, cars=8, test_per_class=10)
SCHEDULE = replace(LoopSchedule(), initial_per_class=30,
                   points=(Point("initial", "initial"), Point("+25%", "collect", 0.25),
                           Point("+50%", "collect", 0.5)))


@pytest.fixture(scope="module")
def finished(tmp_path_factory):
    out = tmp_path_factory.mktemp("loop") / "run"
    ImitationLoop(out, SMALL, SCHEDULE, progress=False).run()
    return out


def test_every_point_is_trained_evaluated_and_recorded(finished):
    manifest = read_manifest(finished)
    assert [p["name"] for p in manifest["points"]] == ["initial", "+25%", "+50%"]
    assert all(p["status"] == "complete" for p in manifest["points"])
    initial_rows = 7 * 30
    with SampleStore(finished / "samples.sqlite") as store:
        assert store.counts() == {"+25%": round(0.25 * initial_rows) , "+50%": round(0.5 * initial_rows) -
                                  round(0.25 * initial_rows)}
        samples = store.read()
        # the paper's rule: every kept frame is one where the deployed student and the expert disagreed
        assert (samples.student_state != samples.expert_state).all()
    for p in manifest["points"][1:]:
        assert p["visited"] >= p["kept"] > 0 and 0 < p["discovery_rate"] <= 1
        assert {"collect", "train", "quantize", "evaluate"} <= set(p["seconds"])
    last = manifest["points"][-1]
    assert last["training_rows"] == initial_rows + round(0.5 * initial_rows)
    for test in ("deployment", "sim-1.0", "sim-2.0"):
        for model in SMALL.models:
            cell = last["accuracy"][test][model]
            assert set(cell) == {"float", "int8"} and len(cell["int8"]["per_seed"]) == 2
    assert 0.5 < manifest["expert"]["deployment"] <= 1


def test_a_points_float_run_is_an_ordinary_run_that_eval_reads(finished, capsys):
    folder = finished / read_manifest(finished)["points"][1]["folder"]
    code, out, err = run_cli(capsys, "eval", folder / "vnn2", "--json")
    assert code == 0, err
    assert json.loads(out)["results"][0]["n"] > 0
    code, out, err = run_cli(capsys, "eval", folder / "vnn2-int8", "--data", finished / "sets" / "deployment-test",
                             "--json")
    assert code == 0 and json.loads(out)["int8"]["scheme"] == "tflite"


def test_the_report_gives_the_figures_data_and_the_pictures(finished, capsys):
    code, out, err = run_cli(capsys, "loop", "report", finished, "--json")
    assert code == 0, err
    data = json.loads(out)
    assert [p["name"] for p in data["points"]] == ["initial", "+25%", "+50%"]
    assert {"deployment", "sim-1.0", "sim-2.0"} <= set(data["points"][0]["accuracy"]) and "deployment" in data["expert"]
    code, out, _ = run_cli(capsys, "loop", "report", finished)
    assert code == 0
    for name in ("fig3a.png", "fig3b.png", "report.md"):
        assert (finished / name).is_file() and (finished / name).stat().st_size > 500
    assert (finished / "fig3a.png").read_bytes()[:4] == b"\x89PNG"


def test_export_writes_a_phases_cumulative_samples_in_the_published_layout(finished, tmp_path, capsys):
    code, _, err = run_cli(capsys, "loop", "export", finished, "--phase", "+25%", "--out", tmp_path / "set")
    assert code == 0, err
    from tinydrive.data import LoadConfig, load_dataset

    exported = load_dataset(tmp_path / "set", LoadConfig(cache=False, allow_missing_states=True))
    assert len(exported.split("training")) == read_manifest(finished)["points"][1]["kept"]
    code, _, err = run_cli(capsys, "loop", "export", finished, "--phase", "+75%", "--out", tmp_path / "other")
    assert code == 1 and "--phase '+75%': expected one of the run's points (initial, +25%, +50%)" in err


def test_resuming_a_finished_loop_redoes_nothing(finished):
    before = {p: p.stat().st_mtime_ns for p in finished.rglob("run.json")}
    start = time.perf_counter()
    ImitationLoop(finished, SMALL, SCHEDULE, resume=True, progress=False).run()
    assert {p: p.stat().st_mtime_ns for p in finished.rglob("run.json")} == before
    assert time.perf_counter() - start < 30


def test_resuming_with_another_configuration_is_refused_naming_the_differences(finished):
    with pytest.raises(RunError, match=r"loop\.json: holds a loop run of another configuration: stored config\.seeds "
                                       r"\[0, 1\], now \[0, 1, 2\]; "):
        ImitationLoop(finished, replace(SMALL, seeds=(0, 1, 2)), SCHEDULE, resume=True, progress=False).run()


def test_a_loop_into_a_folder_holding_something_else_or_resuming_nothing_is_refused(tmp_path, capsys):
    (tmp_path / "busy").mkdir()
    (tmp_path / "busy" / "notes.txt").write_text("mine")
    with pytest.raises(RunError, match="busy: is not empty \\(notes.txt\\) and holds no loop run"):
        ImitationLoop(tmp_path / "busy", SMALL, SCHEDULE, progress=False).run()
    code, _, err = run_cli(capsys, "loop", "--out", tmp_path / "busy", "--resume")
    assert code == 1 and "no loop.json; not a directory written by `tinydrive loop`" in err
    assert (tmp_path / "busy" / "notes.txt").read_text() == "mine"


def test_a_loops_calibrated_expert_is_kept_in_loop_json_and_read_back_and_a_bad_one_is_refused(finished, tmp_path,
                                                                                                capsys):
    """`loop --calibration FILE` (a team's raw-line calibration) becomes the stored LoopConfig.expert."""
    import shutil

    from tinydrive.car.drive import DriveConfig
    from tinydrive.expert.cva import CVAConfig
    from tinydrive.loop.imitation import stored_config

    calibrated = CVAConfig(input="raw", edge_contrast=0.25, min_track_px=40, flat_field=(1.0,) * 142)
    out = tmp_path / "kept"
    shutil.copytree(finished, out)
    manifest = json.loads((out / "loop.json").read_text())
    assert manifest["config"]["expert"] is None and SMALL.drive == DriveConfig()  # the default expert
    manifest["config"]["expert"] = replace(SMALL, expert=calibrated).to_json()["expert"]
    config = stored_config(manifest, out)
    assert config.expert == calibrated and config.drive == DriveConfig(cva=calibrated)
    manifest["config"]["expert"]["min_track_px"] = "forty"
    with pytest.raises(RunError, match=r"kept/loop\.json: field 'config\.expert': field 'min_track_px' = "
                                       r'"forty": expected an integer'):
        stored_config(manifest, out)
    manifest["config"]["expert"] = str(tmp_path / "car.json")  # a path is not an expert: nothing is read from it
    with pytest.raises(RunError, match=r"kept/loop\.json: field 'config\.expert' = \".*car\.json\": expected an "
                                       r"object of the expert's fields \(CVAConfig\) or null"):
        stored_config(manifest, out)
    with pytest.raises(ConfigError, match=r"expert\.input = 'published': the loop's expert reads the car's raw lines"):
        replace(SMALL, expert=CVAConfig(input="published"))
    # on the command line: a calibration of published lines is refused before anything is written; a resumed
    # loop keeps its own expert
    (tmp_path / "published.json").write_text(json.dumps(CVAConfig(input="published").to_json()))
    code, _, err = run_cli(capsys, "loop", "--out", tmp_path / "new", "--calibration", tmp_path / "published.json")
    assert code == 1 and "published.json: field 'input' = 'published': expected 'raw'" in err
    assert not (tmp_path / "new").exists()
    (tmp_path / "car.json").write_text(json.dumps(calibrated.to_json()))
    code, _, err = run_cli(capsys, "loop", "--out", out, "--resume", "--calibration", tmp_path / "car.json")
    assert code == 1 and "drop --calibration" in err



def test_a_calibrated_expert_labels_the_loops_collections_and_a_resume_and_the_car_keep_it(finished, tmp_path,
                                                                                           capsys):
    """The loop's collections are labelled by its LoopConfig.expert (not the default expert); a resume without
    --calibration keeps it, a car built from the run, or from one of its points' int8 runs, takes it, and the
    wheel test's expert laps are driven by it."""
    from tinydrive.car.drive import DriveConfig
    from tinydrive.expert.cva import CVAConfig
    from tinydrive.loop.cardrive import source_drive

    # a noisier sensor's calibration: the edge gate from its white surface's noise (80 DN, not 50), which tells
    # apart some of the first frames of the sessions (the first samples; a team's rules alone label them alike)
    calibrated = CVAConfig(input="raw", edge_threshold_dn=80.0)
    out = tmp_path / "calibrated"
    schedule = replace(SCHEDULE, points=SCHEDULE.points[:2])  # the default loop's, up to its first collection
    ImitationLoop(out, replace(SMALL, expert=calibrated), schedule, progress=False, sets_from=finished).run()
    with SampleStore(out / "samples.sqlite") as store:
        mine = store.read(["+25%"])
    with SampleStore(finished / "samples.sqlite") as store:
        default = store.read(["+25%"])
    # the same sets, the same deployed student, the same sessions: only the expert differs, and so do the labels
    assert len(mine.lines) == len(default.lines) > 0
    assert (mine.expert_state != default.expert_state).any()
    before = {p: p.stat().st_mtime_ns for p in out.rglob("run.json")}
    code, _, err = run_cli(capsys, "loop", "--out", out, "--resume", "--quiet")
    assert code == 0, err
    assert {p: p.stat().st_mtime_ns for p in out.rglob("run.json")} == before
    assert read_manifest(out)["config"]["expert"] == calibrated.to_json()
    code, _, err = run_cli(capsys, "loop", "report", out)  # the report says whose expert scores the test sets
    report = (out / "report.md").read_text()
    assert code == 0 and "'expert': 'calibrated'" in report and "The default expert (CVA" in report, err
    point = out / read_manifest(out)["points"][-1]["folder"] / "vnn1-int8"
    assert source_drive(out) == source_drive(point) == DriveConfig(cva=calibrated)
    assert source_drive(finished) == source_drive(finished / "points") == DriveConfig()
    # the wheel test's expert laps: the same schedule, cars and sessions, driven by each run's own expert
    import shutil

    from tinydrive.loop.wheel import WheelConfig, wheel_test

    shutil.copytree(finished, tmp_path / "default")
    wheel = WheelConfig(laps=1, cars=2, max_lap_s=4.0)  # 4 s of driving: the first stretch of each session
    calibrated_laps, default_laps = (wheel_test(run, "+25%", wheel, progress=False)["expert"]
                                     for run in (out, tmp_path / "default"))
    assert calibrated_laps["frames"] == default_laps["frames"] > 0
    assert calibrated_laps["state_accuracy"] != default_laps["state_accuracy"]

DRIVER = r"""
import sys
sys.path.insert(0, sys.argv[2])
import tinydrive.loop.imitation as imitation
from test_loop import SCHEDULE, SMALL
imitation.ImitationLoop(sys.argv[1], SMALL, SCHEDULE, resume=sys.argv[3] == "resume", progress=False).run()
"""


def test_a_kill_during_collection_loses_no_committed_sample_and_retrains_no_finished_point(tmp_path):
    out = tmp_path / "run"
    here = os.path.dirname(__file__)
    proc = subprocess.Popen([sys.executable, "-c", DRIVER, str(out), here, "new"])
    deadline = time.time() + 300
    committed = 0
    while time.time() < deadline and proc.poll() is None:
        if (out / "samples.sqlite").is_file():
            try:
                with SampleStore(out / "samples.sqlite") as store:
                    committed = store.count()
            except RunError:
                committed = 0
            if committed > 0:
                break
        time.sleep(0.05)
    assert proc.poll() is None, "the loop finished before it could be killed"
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    with SampleStore(out / "samples.sqlite") as store:
        store.check()
        before = store.read()
    initial_run = out / "points" / "00-initial" / "vnn1" / "run.json"
    stamp = initial_run.stat().st_mtime_ns
    done = subprocess.run([sys.executable, "-c", DRIVER, str(out), here, "resume"], timeout=600)
    assert done.returncode == 0
    with SampleStore(out / "samples.sqlite") as store:
        after = store.read()
    n = len(before)
    assert n >= committed > 0 and len(after) == round(0.5 * 7 * 30)
    assert (after.lines[:n] == before.lines).all() and after.phase[:n] == before.phase  # kept, once, in place
    assert initial_run.stat().st_mtime_ns == stamp  # the finished point was not retrained
    assert all(p["status"] == "complete" for p in read_manifest(out)["points"])


def _noise(n: int = 420):
    """A training set in which nothing in a line tells its state: every network trained on it ends at chance."""
    import numpy as np

    from tinydrive.data import Dataset, Split

    lines = np.random.default_rng(0).integers(0, 256, (n, 143), dtype=np.uint8)
    rows = Split(lines, np.arange(n) % 7, [f"{k}.jpeg" for k in range(n)], np.arange(n))
    return Dataset("noise", {"training": rows}, sources=[{"path": "noise", "sha256": "0"}])


def test_a_student_whose_training_ends_at_chance_is_drawn_again_once_kept_beside_and_named(tmp_path):
    """The demo's loop once handed the car a VNN1 at 14.3 % (1 in 7): seed 0 of that point never left a
    guess's loss. The loop now trains such a seed again from another draw before it quantizes and evaluates
    the point, keeps the first training, records it, and its report names both."""
    from tinydrive.report.loop import students_at_chance
    from tinydrive.train import load_run

    stages: list[str] = []
    config = LoopConfig(models=("vnn1",), deployed="vnn1", seeds=(0, 1), epochs=2)
    loop = ImitationLoop(tmp_path / "loop", config, progress=False, on_stage=stages.append)
    folder = tmp_path / "loop" / "points" / "02-plus-25pc"
    record: dict = {}
    loop._train(_noise(), folder, record)
    first, again = load_run(folder / "vnn1-at-chance"), load_run(folder / "vnn1")
    assert first.seeds == [0, 1] and sorted(first.seeds_at_chance()) == [0, 1]
    assert again.seeds == [1000, 1001] and again.complete
    assert (folder / "vnn1-int8" / "quant.json").is_file()  # the redrawn run is the one quantized
    assert json.loads((folder / "vnn1-int8" / "quant.json").read_text())["seeds"] == [1000, 1001]
    redrawn = record["redrawn"]["vnn1"]
    assert redrawn["seeds"] == [1000, 1001] and sorted(redrawn["seeds_at_chance"]) == ["0", "1"]
    assert redrawn["still_at_chance"] == [1000, 1001]  # noise: the second draw does not learn either, and says so
    assert any("seed(s) 0, 1 ended the training at chance; training again with seeds 1000, 1001" in s for s in stages)
    # a second pass (a resumed loop) trains nothing again and records the same
    stamp = (folder / "vnn1" / "run.json").stat().st_mtime_ns
    again_record: dict = {}
    loop._train(_noise(), folder, again_record)
    assert (folder / "vnn1" / "run.json").stat().st_mtime_ns == stamp and again_record == record
    # killed after the first training was set aside, before the second was written: resumed, the same seeds,
    # the same weights, bit for bit
    import shutil

    def weights_of(run_dir):  # every tensor of every seed's weights (a file's metadata order may differ)
        return {seed: {k: v.tolist() for k, v in net.state_dict().items()}
                for seed, net in load_run(run_dir).load_models().items()}

    weights = weights_of(folder / "vnn1")

    shutil.rmtree(folder / "vnn1")
    shutil.rmtree(folder / "vnn1-int8")
    resumed_record: dict = {}
    loop._train(_noise(), folder, resumed_record)
    assert load_run(folder / "vnn1").seeds == [1000, 1001] and resumed_record == record
    assert weights_of(folder / "vnn1") == weights
    # a loop of the same scenario (the demo's rule loops) copies both trainings instead of training them again
    copied: list[str] = []
    other = ImitationLoop(tmp_path / "other", config, progress=False, on_stage=copied.append,
                          sets_from=tmp_path / "loop")
    other_folder = tmp_path / "other" / "points" / "02-plus-25pc"
    other_record: dict = {}
    other._train(_noise(), other_folder, other_record)
    assert sum("copied" in s for s in copied) == 2 and not any("training again" in s for s in copied)
    assert other_record == record and load_run(other_folder / "vnn1").seeds == [1000, 1001]
    assert (other_folder / "vnn1-at-chance" / "run.json").read_bytes() == (
        folder / "vnn1-at-chance" / "run.json").read_bytes()
    manifest = {"config": {"models": ["vnn1"]},
                "points": [{"name": "+25%", "status": "complete", "folder": "points/02-plus-25pc"}]}
    notes = students_at_chance(tmp_path / "loop", manifest)
    assert notes[0].startswith("vnn1 at +25%: seed 0 ended its first training at chance (training loss ")
    assert notes[0].endswith("never learned); the loop drew it again as seed 1000, whose figures these are")
    assert any(n.startswith("vnn1 at +25%: warning: seed 1000 ended its training at chance") for n in notes)


def test_a_redrawn_seed_is_the_seed_plus_the_offset_and_never_another_seed_of_the_run():
    from tinydrive.loop.imitation import _redrawn

    assert _redrawn((0, 1, 2), {1: {}}) == (0, 1001, 2)
    assert _redrawn((0, 1000, 2), {0: {}}) == (2000, 1000, 2)  # never one of the other seeds


def test_with_redraw_off_the_first_training_stays(tmp_path):
    config = LoopConfig(models=("vnn1",), deployed="vnn1", seeds=(0,), epochs=1, redraw_at_chance=False)
    folder = tmp_path / "loop" / "points" / "02-plus-25pc"
    record: dict = {}
    ImitationLoop(tmp_path / "loop", config, progress=False)._train(_noise(), folder, record)
    assert not (folder / "vnn1-at-chance").exists() and "redrawn" not in record
    assert json.loads((folder / "vnn1" / "run.json").read_text())["seeds"] == [0]


def test_a_loop_started_before_the_redraw_existed_goes_on_without_it(finished, tmp_path):
    """Its points were trained keeping a student at chance; resumed, the rest of them are too."""
    import shutil

    from tinydrive.loop.resume import open_loop

    out = tmp_path / "old"
    shutil.copytree(finished, out)
    manifest = json.loads((out / "loop.json").read_text())
    del manifest["config"]["redraw_at_chance"]
    (out / "loop.json").write_text(json.dumps(manifest))
    loop = open_loop(out, True, {}, progress=False)
    assert loop.config.redraw_at_chance is False
    loop.run()  # the stored configuration and this one agree: nothing refused, nothing redone
    assert read_manifest(out)["config"]["redraw_at_chance"] is False
