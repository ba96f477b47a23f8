"""One way to resume a run folder or refuse it (tinydrive.storage.open_run_folder)."""

from __future__ import annotations

import json
import logging

import pytest

from tinydrive import __version__
from tinydrive.errors import ConfigError, RunError
from tinydrive.storage import RunFolder, differences, open_run_folder

KIND = RunFolder("job.json", "tinydrive-job/1", "job run")
CONFIG = {"config": {"epochs": 1, "seeds": (0, 1), "schedule": {"lr": 0.1, "name": "fast"}}}


def _stored(folder):
    return json.loads((folder / KIND.state).read_text())


def test_a_new_folder_is_started_with_its_format_version_configuration_and_initial_fields(tmp_path):
    state, resumed = open_run_folder(tmp_path / "run", KIND, CONFIG, initial={"stages": {}})
    assert not resumed
    assert state == {"format": "tinydrive-job/1", "tinydrive_version": __version__,
                     "config": {"epochs": 1, "seeds": [0, 1], "schedule": {"lr": 0.1, "name": "fast"}},
                     "stages": {}}
    assert _stored(tmp_path / "run") == state
    # an empty folder, or one holding only hidden files (a lock, a temporary file), is new too
    (tmp_path / "empty").mkdir()
    (tmp_path / "empty" / ".tinydrive.lock").write_text("1\n")
    assert open_run_folder(tmp_path / "empty", KIND, CONFIG, initial={})[1] is False


def test_the_same_configuration_resumes_the_stored_state_and_stale_temporary_files_go(tmp_path):
    folder = tmp_path / "run"
    open_run_folder(folder, KIND, CONFIG, initial={"stages": {}})
    state = _stored(folder)
    state["stages"] = {"first": {"status": "complete"}}
    (folder / KIND.state).write_text(json.dumps(state))
    temp = folder / ".job.json.tmp-1a2b3c4d"
    temp.write_text("half")
    resumed_state, resumed = open_run_folder(folder, KIND, CONFIG, initial={"stages": {}})
    assert resumed and resumed_state == state  # tuples and lists compare as JSON
    assert not temp.exists()


def test_another_configuration_is_refused_naming_every_differing_field_and_nothing_is_written(tmp_path):
    folder = tmp_path / "run"
    open_run_folder(folder, KIND, CONFIG, initial={})
    before = (folder / KIND.state).read_bytes()
    other = {"config": {"epochs": 2, "seeds": (0,), "schedule": {"lr": 0.1, "name": "paper"}, "cars": 8}}
    with pytest.raises(RunError) as caught:
        open_run_folder(folder, KIND, other, initial={})
    assert str(caught.value) == (
        f"{folder / 'job.json'}: holds a job run of another configuration: stored config.epochs 1, now 2; "
        "stored config.seeds [0, 1], now [0]; stored config.schedule.name 'fast', now 'paper'; "
        "stored config.cars none, now 8; resume it with its own configuration, or choose another --out")
    assert (folder / KIND.state).read_bytes() == before


def test_the_compared_configuration_can_be_derived_from_the_stored_state(tmp_path):
    folder = tmp_path / "run"
    folder.mkdir()
    (folder / KIND.state).write_text(json.dumps({"format": KIND.format, "meta": {"epochs": 1, "threads": 4}}))
    stored = lambda state: {"epochs": state["meta"]["epochs"]}  # noqa: E731  (threads may change on resume)
    assert open_run_folder(folder, KIND, {"epochs": 1}, stored=stored)[1]
    with pytest.raises(RunError, match=r"another configuration: stored epochs 1, now 3; resume it"):
        open_run_folder(folder, KIND, {"epochs": 3}, stored=stored)


def test_a_folder_holding_something_else_is_refused_by_what_it_holds(tmp_path):
    mine = tmp_path / "mine"
    mine.mkdir()
    for name in ("a.txt", "b.txt", "c.txt", "d.txt"):
        (mine / name).write_text("mine")
    with pytest.raises(RunError, match=r"mine: is not empty \(a\.txt, b\.txt, c\.txt, \.\.\.\) and holds no job run; "
                                       r"choose a new --out \(nothing was written\)"):
        open_run_folder(mine, KIND, CONFIG, initial={})
    training = tmp_path / "training"
    training.mkdir()
    (training / "run.json").write_text("{}")
    with pytest.raises(RunError, match=r"training: already holds a training run \(run\.json\) and no job run"):
        open_run_folder(training, KIND, CONFIG, initial={})
    assert sorted(p.name for p in mine.iterdir()) == ["a.txt", "b.txt", "c.txt", "d.txt"]
    assert [p.name for p in training.iterdir()] == ["run.json"]


def test_resume_true_needs_a_run_and_resume_false_refuses_one_naming_its_status(tmp_path):
    with pytest.raises(RunError, match=r"none: no job run to resume \(no job\.json\)$"):
        open_run_folder(tmp_path / "none", KIND, CONFIG, resume=True, initial={})
    assert not (tmp_path / "none" / KIND.state).exists()
    folder = tmp_path / "run"
    open_run_folder(folder, KIND, CONFIG, initial={"status": "running"})
    with pytest.raises(RunError, match=r"run: already holds a job run \(status 'running'\); pass --resume to continue "
                                       r"it, or choose another --out"):
        open_run_folder(folder, KIND, CONFIG, resume=False, initial={})
    assert open_run_folder(folder, KIND, CONFIG, resume=True, initial={})[1]


def test_what_a_killed_start_left_is_removed_and_said_so_or_named_when_resuming(tmp_path, caplog, monkeypatch):
    monkeypatch.setattr(logging.getLogger("tinydrive"), "propagate", True)  # the CLI's tests may have set it up
    folder = tmp_path / "run"
    folder.mkdir()
    (folder / "rows.bin").write_bytes(b"\0")
    with pytest.raises(RunError, match="no job run to resume .*interrupted before its first record; start it again "
                                       "without --resume"):
        open_run_folder(folder, KIND, CONFIG, resume=True, leftovers=("rows.bin",))
    with caplog.at_level(logging.WARNING, logger="tinydrive"):
        state, resumed = open_run_folder(folder, KIND, CONFIG, leftovers=("rows.bin",))
    assert (state, resumed) == (None, False)  # without ``initial`` the caller writes its own state
    assert not (folder / "rows.bin").exists() and "interrupted before its first record" in caplog.text


def test_a_state_file_of_another_format_is_refused_by_file_and_field_with_the_callers_error(tmp_path):
    folder = tmp_path / "run"
    folder.mkdir()
    (folder / KIND.state).write_text(json.dumps({"format": "tinydrive-other/1"}))
    with pytest.raises(ConfigError, match=r"job\.json: field 'format' is 'tinydrive-other/1', expected "
                                          r"'tinydrive-job/1'"):
        open_run_folder(folder, KIND, CONFIG, error=ConfigError)


def test_differences_name_fields_in_order_nested_by_path_with_digests_shortened():
    digest_a, digest_b = "a" * 64, "b" * 64
    assert differences({"epochs": 1, "data": [digest_a], "old": True}, {"epochs": 2, "data": [digest_b]}) == [
        "stored epochs 1, now 2", "stored data ['aaaaaaaaaaaa...'], now ['bbbbbbbbbbbb...']",
        "stored old True, now none"]
    assert differences({"a": {"b": {"c": 1}}}, {"a": {"b": {"c": 2}}}, was="first") == ["first a.b.c 1, now 2"]
    assert differences({"x": (1, 2)}, {"x": (1, 2)}) == []


def test_the_five_run_folders_are_opened_the_same_way(tmp_path):
    """A training, a loop, a replay, a sweep and a demo refuse a folder of someone else's files alike."""
    from tinydrive.jobs.pipeline import Demo, DemoConfig
    from tinydrive.jobs.sweep import SWEEP_RUN
    from tinydrive.loop.imitation import LOOP_RUN
    from tinydrive.loop.replay import REPLAY_RUN
    from tinydrive.train.trainer import TRAINING_RUN

    assert [k.state for k in (TRAINING_RUN, LOOP_RUN, REPLAY_RUN, SWEEP_RUN)] == [
        "run.json", "loop.json", "replay.json", "sweep.json"]
    other = tmp_path / "other"
    other.mkdir()
    (other / "notes.txt").write_text("mine")
    with pytest.raises(RunError, match=r"other: is not empty \(notes\.txt\) and holds no demo run; choose a new "
                                       r"--out \(nothing was written\)"):
        Demo(other, DemoConfig()).run()
    assert sorted(p.name for p in other.iterdir()) == ["notes.txt"]
    Demo(tmp_path / "demo", DemoConfig())._state()  # a new demo's state, as the stages find it
    with pytest.raises(RunError, match=r"demo\.json: holds a demo run of another configuration: stored config\.cars "
                                       r"64, now 8; "):
        Demo(tmp_path / "demo", DemoConfig(cars=8))._state()
