"""A loop killed at any moment and resumed equals an uninterrupted one, sample for sample and weight for weight.

The loop is started in a subprocess and killed (SIGKILL) at many points:
while its sets are generated, while a point trains, in the middle of a
collection session with hundreds of samples committed, while a resumed
session is driven again, while the last point is quantized and evaluated;
then resumed, and killed again, until it completes. After every kill the
committed samples must be the uninterrupted run's first rows (every column);
at the end the whole sample store, every tensor of every weight file and the
manifest's figures must equal the uninterrupted run's.
"""

from __future__ import annotations

import json
import os
import signal
import sqlite3
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from test_hardening import run_cli
from tinydrive.errors import CollectionError, RunError
from tinydrive.loop.imitation import ImitationLoop, LoopConfig, read_manifest
from tinydrive.loop.schedule import LoopSchedule, Point
from tinydrive.loop.store import CollectPosition, SampleStore

# Two cars, so that a collection takes more than one session; a student of 30 epochs that the expert
# disagrees with on some frames, not all.
CONFIG = LoopConfig(models=("vnn1",), deployed="vnn1", seeds=(0,), epochs=30, cars=2, test_per_class=10)
SCHEDULE = replace(LoopSchedule(), initial_per_class=20,
                   points=(Point("initial", "initial"), Point("a", "collect", 2.0), Point("b", "collect", 4.0)))
TARGETS = {"a": 280, "b": 560}  # 2 and 4 times the initial set's 140 lines

DRIVER = r"""
import sys
sys.path.insert(0, sys.argv[2])
from tinydrive.loop.imitation import ImitationLoop
from test_loop_resume import CONFIG, SCHEDULE
ImitationLoop(sys.argv[1], CONFIG, SCHEDULE, resume=sys.argv[3] == "resume", progress=False,
              on_stage=lambda text: print(text, flush=True)).run()
"""
HERE = os.path.dirname(__file__)


def _rows(run: Path) -> list[tuple]:
    """Every column of every row of the run's sample store, in id order (read-only: nothing is created)."""
    path = run / "samples.sqlite"
    if not path.is_file():
        return []
    db = sqlite3.connect(f"file:{path}?mode=ro", uri=True, timeout=10)
    try:
        return db.execute("SELECT * FROM samples ORDER BY id").fetchall()
    except sqlite3.OperationalError:  # created, its tables not yet
        return []
    finally:
        db.close()


def _count(run: Path) -> int:
    path = run / "samples.sqlite"
    if not path.is_file():
        return 0
    try:
        db = sqlite3.connect(f"file:{path}?mode=ro", uri=True, timeout=1)
        try:
            return int(db.execute("SELECT count(*) FROM samples").fetchone()[0])
        finally:
            db.close()
    except sqlite3.Error:
        return 0


def _tensors(run: Path) -> dict[str, dict[str, np.ndarray]]:
    from safetensors.numpy import load_file

    return {p.relative_to(run).as_posix(): load_file(p) for p in sorted((run / "points").rglob("*.safetensors"))}


def _figures(run: Path) -> list[dict]:
    """The manifest's figures of every point (what the reports show), without the seconds."""
    keep = ("name", "status", "visited", "kept", "off_track", "collect_sessions", "discovery_rate",
            "label_accuracy", "training_rows", "accuracy")
    return [{k: p.get(k) for k in keep} for p in read_manifest(run)["points"]]


def _epochs_done(run_json: Path) -> int:
    try:
        return int(json.loads(run_json.read_text())["epochs_done"])
    except (OSError, ValueError, KeyError):
        return -1


def _start(out: Path) -> subprocess.Popen:
    mode = "resume" if (out / "loop.json").is_file() else "new"
    return subprocess.Popen([sys.executable, "-c", DRIVER, str(out), HERE, mode], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)


def _said(proc: subprocess.Popen) -> list[str]:
    """The lines the loop prints as it goes (its stages), collected by a thread as they come."""
    import threading

    lines: list[str] = []
    threading.Thread(target=lambda: lines.extend(proc.stdout), daemon=True).start()
    return lines


@pytest.fixture(scope="module")
def reference(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("uninterrupted") / "run"
    done = subprocess.run([sys.executable, "-c", DRIVER, str(out), HERE, "new"], capture_output=True, text=True,
                          timeout=900)
    assert done.returncode == 0, done.stderr
    return out


@pytest.mark.slow
def test_a_loop_killed_at_many_points_resumes_to_the_uninterrupted_samples_weights_and_figures(reference, tmp_path):
    expected = _rows(reference)
    assert len(expected) == TARGETS["b"]
    manifest = read_manifest(reference)
    assert [p["collect_sessions"] for p in manifest["points"][1:]] != [1, 1], "every collection took one session"
    out = tmp_path / "run"
    point = {name: out / "points" / folder for name, folder in (("initial", "00-initial"), ("a", "01-a"),
                                                                  ("b", "02-b"))}
    rng = np.random.default_rng(19)
    # Where to kill, in the order a run meets them: (what, condition, seconds to wait once it holds).
    plans = [
        ("generating the sets", lambda: (out / "loop.json").is_file(), rng.uniform(0.5, 2.0)),
        ("training the initial point", lambda: _epochs_done(point["initial"] / "vnn1" / "run.json") >= 5, 0.0),
    ]
    for k in sorted(rng.integers(1, TARGETS["a"], 3)):
        plans.append((f"collecting a: {k} samples committed", lambda k=k: _count(out) >= k, 0.0))
    plans.append(("training a", lambda: _epochs_done(point["a"] / "vnn1" / "run.json") >= 10, 0.0))
    for k in sorted(rng.integers(TARGETS["a"] + 100, TARGETS["b"], 3)):
        plans.append((f"collecting b: {k} samples committed", lambda k=k: _count(out) >= k, 0.0))
    # at once when a resumed run starts collecting b: it is loading its student and driving b's session again
    plans.append(("driving b's session again, nothing new committed",
                  lambda lines: any(line.startswith("b: collecting to") for line in list(lines)), 0.0))
    plans.append(("training b", lambda: _epochs_done(point["b"] / "vnn1" / "run.json") >= 10, 0.0))
    plans.append(("quantizing and evaluating b", lambda: (point["b"] / "vnn1-int8" / "quant.json").is_file(), 0.0))
    killed_at: list[tuple[str, int]] = []
    for what, condition, wait_s in plans:
        before = _count(out)
        proc = _start(out)
        lines = _said(proc)
        holds = (lambda c=condition: c(lines)) if what.startswith("driving") else condition
        deadline = time.time() + 600
        while proc.poll() is None and not holds() and time.time() < deadline:
            time.sleep(0.002)
        if proc.poll() is None:
            time.sleep(wait_s)
        if proc.poll() is None:
            proc.send_signal(signal.SIGKILL)
            proc.wait()
            rows = _rows(out)
            killed_at.append((what, len(rows)))
            # what is committed is the uninterrupted run's beginning, every column of every row
            assert rows == expected[:len(rows)], what
            if what.startswith("driving"):
                assert len(rows) == before, "the kill came after the resumed session's first new batch"
        else:
            assert proc.returncode == 0, proc.stderr.read()
    proc = _start(out)
    assert proc.wait(timeout=900) == 0, proc.stderr.read()
    print("killed at (what, samples committed):", killed_at)
    assert [what for what, _ in killed_at] == [what for what, _, _ in plans], killed_at  # every kill landed
    assert any(TARGETS["a"] + 100 <= n < TARGETS["b"] for _, n in killed_at), killed_at  # hundreds, mid-session
    assert _rows(out) == expected
    got, want = _tensors(out), _tensors(reference)
    assert got.keys() == want.keys() and len(want) >= 9
    for name, tensors in want.items():
        assert got[name].keys() == tensors.keys(), name
        for key, value in tensors.items():
            assert np.array_equal(got[name][key], value), (name, key)
    assert _figures(out) == _figures(reference)
    for p in read_manifest(out)["points"][1:]:
        assert 0 < p["discovery_rate"] <= 1


def test_a_damaged_collection_position_or_samples_without_one_are_refused_naming_the_store(reference, tmp_path):
    import shutil

    out = tmp_path / "run"
    shutil.copytree(reference, out)
    db = sqlite3.connect(out / "samples.sqlite")
    db.execute("UPDATE collection SET position = ? WHERE phase = 'b'",
               (json.dumps({"session": 0, "frame": 8, "visited": -1, "off_track": 0, "student_frames": 0}),))
    db.commit()
    with pytest.raises(RunError, match=r"samples\.sqlite: collection of phase 'b': not a collection position "
                                       r"\(expected counts of 0 or more\)"):
        with SampleStore(out / "samples.sqlite") as store:
            store.position("b")
    # a run of an older tinydrive (no positions), killed after b's collection, while b trained: it resumes
    db.execute("DELETE FROM collection")
    db.commit()
    manifest = json.loads((out / "loop.json").read_text())
    manifest["points"][-1]["status"] = "running"
    (out / "loop.json").write_text(json.dumps(manifest))
    ImitationLoop(out, CONFIG, SCHEDULE, resume=True, progress=False).run()
    assert _rows(out) == _rows(reference) and read_manifest(out)["points"][-1]["status"] == "complete"
    # the same, killed while collecting b: it cannot continue exactly, and says so
    db.execute("DELETE FROM samples WHERE id > ?", (TARGETS["b"] - 10,))
    db.commit()
    db.close()
    manifest["points"][-1]["status"] = "running"
    (out / "loop.json").write_text(json.dumps(manifest))
    with pytest.raises(RunError, match=r"samples\.sqlite: 270 samples of point 'b' but no record of where their "
                                       r"collection stopped"):
        ImitationLoop(out, CONFIG, SCHEDULE, resume=True, progress=False).run()
    assert len(_rows(out)) == TARGETS["b"] - 10  # nothing stored was touched


def test_a_deleted_sample_store_is_refused_on_resume_and_by_export_naming_it(reference, tmp_path, capsys):
    import shutil

    out = tmp_path / "run"
    shutil.copytree(reference, out)
    (out / "samples.sqlite").unlink()
    for name in ("samples.sqlite-wal", "samples.sqlite-shm"):
        (out / name).unlink(missing_ok=True)
    with pytest.raises(RunError, match=r"samples\.sqlite: missing; the run's sample store is gone"):
        ImitationLoop(out, CONFIG, SCHEDULE, resume=True, progress=False).run()
    code, _, err = run_cli(capsys, "loop", "--out", out, "--resume")
    assert code == 1 and "samples.sqlite: missing" in err and "Traceback" not in err
    code, _, err = run_cli(capsys, "loop", "export", out, "--out", tmp_path / "set")
    assert code == 1 and "samples.sqlite: missing" in err and err.count("\n") == 1
    assert not (out / "samples.sqlite").exists() and not (tmp_path / "set").exists()  # nothing made in its place


def test_exporting_a_loop_killed_in_its_first_collection_writes_every_committed_sample(reference, tmp_path, capsys):
    out = tmp_path / "run"
    proc = _start(out)
    while proc.poll() is None and _count(out) < 50:
        time.sleep(0.002)
    assert proc.poll() is None, "the loop finished before it could be killed"
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    committed = len(_rows(out))
    assert committed >= 50
    code, _, err = run_cli(capsys, "loop", "export", out, "--out", tmp_path / "set")
    assert code == 0, err
    assert f"wrote {committed} samples ({committed} of a (collection not finished))" in err
    from tinydrive.data import LoadConfig, load_dataset

    exported = load_dataset(tmp_path / "set", LoadConfig(cache=False, allow_missing_states=True))
    assert len(exported.split("training")) == committed


def test_a_rule_that_keeps_nothing_stops_after_its_first_session_with_its_rate(reference, tmp_path, capsys,
                                                                               monkeypatch):
    import shutil

    import tinydrive.loop.rules as rules

    out = tmp_path / "run"
    shutil.copytree(reference, out, ignore=shutil.ignore_patterns("01-a", "02-b", "samples.sqlite*"))
    manifest = json.loads((out / "loop.json").read_text())
    manifest["points"] = manifest["points"][:1]
    manifest["config"]["rule"] = "low-confidence"
    (out / "loop.json").write_text(json.dumps(manifest))
    SampleStore(out / "samples.sqlite").close()
    # a margin of at most -1 int8 steps never holds: this rule keeps nothing, whatever the student
    original = rules.RULES["low-confidence"]
    monkeypatch.setitem(rules.RULES, "low-confidence", lambda: original(margin_steps=-1))
    start = time.perf_counter()
    with pytest.raises(CollectionError, match=r"point 'a': the rule 'low-confidence' kept 0 of [\d,]+ frames "
                                              r"visited in 1 session\(s\) \(rate 0\.000 %\): at this rate the "
                                              r"280 samples wanted are never reached, and the bound is 28,000 "
                                              r"\(max_visits_per_sample = 100"):
        ImitationLoop(out, replace(CONFIG, rule="low-confidence"), SCHEDULE, resume=True, progress=False).run()
    assert time.perf_counter() - start < 120
    with SampleStore(out / "samples.sqlite") as store:
        position = store.position("a")
    assert position == CollectPosition(session=1, frame=-1, visited=position.visited, off_track=position.off_track)
    assert position.visited + position.off_track == CONFIG.cars * 1500 // CONFIG.stride  # one session, no more
    manifest = read_manifest(out)
    assert manifest["points"][1]["status"] == "stopped" and "are never reached" in manifest["points"][1]["stopped"]
    # a larger bound is taken on --resume (it changes when a collection stops, never what it keeps); at a rate of 0
    # the collection stops again at once, without driving another session
    code, _, err = run_cli(capsys, "loop", "--out", out, "--resume", "--max-visits-per-sample", "1000", "-q")
    assert code == 1 and "the bound is 280,000 (max_visits_per_sample = 1000 frames per sample" in err, err
    assert read_manifest(out)["config"]["max_visits_per_sample"] == 1000
    with SampleStore(out / "samples.sqlite") as store:
        assert store.position("a") == position
    code, _, err = run_cli(capsys, "loop", "report", out)  # the report says which point stopped, and why
    assert code == 0, err
    assert "Point a stopped collecting: point 'a': the rule 'low-confidence' kept 0 of" in \
        (out / "report.md").read_text()


def test_a_collection_resumed_mid_session_is_judged_only_where_an_uninterrupted_one_is(reference, tmp_path):
    """Its rate is judged before a session, never from the middle of one (where a kill left it)."""
    import shutil

    out = tmp_path / "run"
    shutil.copytree(reference, out, ignore=shutil.ignore_patterns("01-a", "02-b"))
    expected = [r for r in _rows(reference) if r[1] == "a"]
    middle = expected[len(expected) // 2]
    # the last row of that fleet step: a step's kept frames are committed together, so a kill leaves all or none
    cut = [r for r in expected if r[4] == middle[4]][-1]
    db = sqlite3.connect(out / "samples.sqlite")
    db.execute("DELETE FROM samples WHERE id > ?", (cut[0],))
    db.execute("DELETE FROM collection")
    # killed in a's first session; a visited count far past the bound: judged now, it would stop
    db.execute("INSERT INTO collection VALUES ('a', ?)", (json.dumps(
        {"session": 0, "frame": cut[4], "visited": 10**7, "off_track": 0, "student_frames": 0}),))
    db.commit()
    db.close()
    manifest = json.loads((out / "loop.json").read_text())
    manifest["points"] = manifest["points"][:1] + [{**manifest["points"][1], "status": "running"}]
    for key in ("accuracy", "discovery_rate", "label_accuracy", "training_rows"):
        manifest["points"][1].pop(key, None)
    (out / "loop.json").write_text(json.dumps(manifest))
    ImitationLoop(out, CONFIG, SCHEDULE, resume=True, progress=False).run()
    assert [r for r in _rows(out) if r[1] == "a"] == expected  # the session went on to a's target


def test_the_demos_rules_stage_reports_a_rule_that_cannot_reach_its_target_and_finishes(reference, tmp_path,
                                                                                       monkeypatch):
    """`tinydrive demo --epochs 1` kept 0 frames by low confidence for 20 minutes: now a row that says stopped."""
    import shutil

    import tinydrive.loop.rules as rules
    import tinydrive.loop.schedule as schedule
    from tinydrive.report.document import _rules_blocks
    from tinydrive.jobs.pipeline import Demo, DemoConfig

    out = tmp_path / "demo"
    shutil.copytree(reference, out / "loop")
    demo = Demo(out, DemoConfig(epochs=CONFIG.epochs), progress=False)
    monkeypatch.setattr(demo, "_loop_config", lambda: CONFIG)
    monkeypatch.setattr(Demo, "RULE_WORKERS", 1)  # the rule loops in this process, which the patches below reach
    from dataclasses import dataclass

    @dataclass(frozen=True)
    class Small(schedule.LoopSchedule):  # the demo's LoopSchedule() is this test's schedule
        initial_per_class: int = SCHEDULE.initial_per_class
        points: tuple = SCHEDULE.points

    monkeypatch.setattr(schedule, "LoopSchedule", Small)
    original = rules.RULES["low-confidence"]
    monkeypatch.setitem(rules.RULES, "low-confidence", lambda: original(margin_steps=-1))  # keeps nothing
    info = demo._rules({})
    assert list(info["stopped"]) == ["low-confidence"] and "are never reached" in info["stopped"]["low-confidence"]
    for rule in ("every", "random"):  # the other rules ran to their end
        assert all(p["status"] == "complete" for p in read_manifest(out / "rules" / rule)["points"])
    table = next(block for block in _rules_blocks(out, read_manifest(out / "loop")) if block[0] == "table")
    rows = {row[0]: row for row in table[2]}
    assert table[1] == ["rule", "a", "b", "rate", "labels"]
    assert rows["low-confidence"][1:] == ["stopped", "–", "0.0 % / –", "– / –"]
    assert all("%" in cell for cell in rows["every"][1:3])
