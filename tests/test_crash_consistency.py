"""Killed at any moment (SIGKILL, no clean-up), a command leaves an output that is complete or refused by name.

``tinydrive train`` and ``tinydrive sim generate`` are started and killed at
random moments, 20 times each, with fast settings. After every kill the
output is checked: either absent, or complete and valid (bit-identical to an
uninterrupted run), or refused by name by the command that would read it.
Then the output is taken up again the way a user would (``--resume`` once
run.json exists, else the same command again), and killed again, until a run
completes; its result must equal the uninterrupted run's.
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from conftest import make_tree

CLI = [sys.executable, "-m", "tinydrive.cli"]
KILLS = 20
EPOCHS = 150


def _timed(argv: list[str], appeared, finished) -> tuple[float, float]:
    """Run ``argv`` to completion; return the seconds until ``appeared()`` and until ``finished()`` first held."""
    start = time.perf_counter()
    proc = subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    marks: list[float | None] = [None, None]
    while proc.poll() is None:
        for i, test in enumerate((appeared, finished)):
            if marks[i] is None and test():
                marks[i] = time.perf_counter() - start
        time.sleep(0.005)
    assert proc.returncode == 0, proc.stderr.read()
    total = time.perf_counter() - start
    return marks[0] if marks[0] is not None else total, marks[1] if marks[1] is not None else total


def _status(run_json: Path) -> str | None:
    try:
        return json.loads(run_json.read_text())["status"]
    except (OSError, ValueError, KeyError):
        return None


def _run_until(argv: list[str], moment_s: float, when=None) -> tuple[bool, str]:
    """Start ``argv``; SIGKILL it ``moment_s`` seconds after ``when()`` first holds (default: at once).

    Returns (killed, stderr); a process that ended before is not killed and must have succeeded.
    """
    proc = subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    if when is not None:
        while proc.poll() is None and not when():
            time.sleep(0.002)
    try:
        proc.wait(timeout=moment_s)
        killed = False
    except subprocess.TimeoutExpired:
        proc.send_signal(signal.SIGKILL)
        proc.wait()
        killed = True
    err = proc.stderr.read()
    if not killed:
        assert proc.returncode == 0, err
    return killed, err


def _epochs_done(run_json: Path) -> int:
    try:
        return int(json.loads(run_json.read_text())["epochs_done"])
    except (OSError, ValueError, KeyError):
        return 0


def _weights(run: Path) -> dict[str, dict[str, np.ndarray]]:
    from tinydrive.train import load_run

    return {str(seed): {k: v.numpy() for k, v in net.state_dict().items()}
            for seed, net in load_run(run).load_models().items()}


def _check_run_after_kill(out: Path) -> str:
    """Assert the run directory is complete and valid or refused by name; return which phase it is in.

    "Refused" is checked through the library calls ``tinydrive eval`` makes (load_run, load_models).
    """
    from tinydrive.errors import RunError
    from tinydrive.storage import LOCK_NAME, is_temp_name
    from tinydrive.train import load_run

    if not out.exists():
        return "absent"
    names = {p.name for p in out.iterdir()}
    stray = {n for n in names if n not in ("run.json", "train-rows.safetensors", LOCK_NAME)
             and not n.startswith("checkpoint-") and not n.startswith("seed-")
             and not is_temp_name(n)}
    assert not stray, stray
    if "run.json" not in names:
        with pytest.raises(RunError, match="no run.json; not a tinydrive run directory"):
            load_run(out)
        return "before run.json"
    run = load_run(out)  # valid: every field checked
    meta = run.meta
    named = meta["checkpoint"]
    if named is not None:
        assert named["file"] in names and named["epoch"] == meta["epochs_done"] == len(meta["history"])
    checkpoints = sorted(n for n in names if n.startswith("checkpoint-"))
    assert len(checkpoints) <= 2, checkpoints  # the named one, and at most the next one written before run.json
    if meta["status"] == "complete":
        assert len(run.load_models()) == 2
        return "complete"
    with pytest.raises(RunError, match="training has not finished"):
        run.load_models()
    return "training"


def test_train_killed_at_random_moments_resumes_to_the_uninterrupted_weights(tmp_path):
    toy = make_tree(tmp_path / "Toy", {"training": 30, "test": 5})
    args = ["--data", str(toy), "--model", "vnn2", "--epochs", str(EPOCHS), "--seeds", "0,1", "-q"]
    from tinydrive.train import kernels

    assert kernels.available()  # compiled once into the session's cache, so no attempt pays for it
    reference = tmp_path / "reference"
    startup_s, _ = _timed(CLI + ["train", *args, "--out", str(reference)], lambda: (reference / "run.json").exists(),
                          lambda: _status(reference / "run.json") == "complete")
    expected = _weights(reference)
    rng = np.random.default_rng(9)
    phases: dict[str, int] = {}
    kills, chains, out = 0, 0, None
    while kills < KILLS or out is not None:
        if out is None:
            out = tmp_path / f"run-{chains}"
            chains += 1
        run_json = out / "run.json"
        resume = run_json.is_file()
        argv = CLI + (["train", "--out", str(out), "--resume", "-q"] if resume else ["train", *args, "--out", str(out)])
        when = None
        if kills >= KILLS:
            moment = 600.0  # the last chain runs to its end
        elif rng.random() < 0.2:
            moment = rng.uniform(0.3 * startup_s, 1.2 * startup_s)  # while starting: loading, the first files
        else:
            # While epochs are written: once run.json records a random epoch still to come, kill within
            # about one epoch's time (its compute, checkpoint and run.json writes), or in the final writes.
            target = int(rng.integers(min(_epochs_done(run_json) + 1, EPOCHS), EPOCHS + 1))
            when, moment = (lambda t=target: _epochs_done(run_json) >= t), rng.uniform(0.0, 0.03)
        killed, err = _run_until(argv, moment, when)
        if killed:
            kills += 1
            phase = _check_run_after_kill(out)
            phases[phase] = phases.get(phase, 0) + 1
            if phase != "complete":
                continue
        assert _check_run_after_kill(out) == "complete"
        got = _weights(out)
        for seed in expected:
            for key, value in expected[seed].items():
                assert np.array_equal(got[seed][key], value), (out, seed, key)
        assert json.loads((out / "run.json").read_text())["epochs_done"] == EPOCHS
        out = None
    print("train: where the kills left the run:", phases)
    # The kills must have hit the run while it was being written, not only before or after.
    assert phases.get("training", 0) >= KILLS // 2, phases


def _appears_anew(path: Path):
    """A test that holds once ``path`` exists after having been absent (a leftover copy is removed first)."""
    seen_absent = [not path.exists()]

    def test() -> bool:
        exists = path.exists()
        seen_absent[0] = seen_absent[0] or not exists
        return seen_absent[0] and exists

    return test


def _dataset_bytes(root: Path) -> dict[str, bytes]:
    return {p.relative_to(root).as_posix(): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def test_sim_generate_killed_at_random_moments_is_complete_or_refused_and_reruns_complete(tmp_path):
    from tinydrive.data import LoadConfig, load_dataset
    from tinydrive.errors import DatasetError
    from tinydrive.storage import INCOMPLETE_MARKER

    args = ["sim", "generate", "--per-class", "6", "--test-per-class", "2", "--cars", "64", "--stride", "1", "--seed", "2",
            "-q"]
    reference = tmp_path / "reference" / "Dset-1.0"
    staged = reference.parent / f".{reference.name}.partial"
    staged_s, total_s = _timed(CLI + args + ["--out", str(reference)], staged.exists, reference.exists)
    expected = _dataset_bytes(reference)
    rng = np.random.default_rng(4)
    phases: dict[str, int] = {}
    kills, chains, attempts, out = 0, 0, 0, None
    while kills < KILLS or out is not None:
        if out is None:
            out = tmp_path / f"sets-{chains}" / "Dset-1.0"
            chains += 1
        partial = out.parent / f".{out.name}.partial"
        when = None
        if kills >= KILLS:
            moment = 600.0
        elif attempts % 3 != 2:
            # Two kills in three land while the set is being simulated and written into the staged folder: timed
            # from the moment that folder appears, not from the start, so that a slow start-up (cold caches on
            # CI) cannot move it out of the window.
            when = _appears_anew(partial)
            moment = rng.uniform(0.0, 0.9 * (total_s - staged_s))
        else:
            moment = rng.uniform(0.3, total_s)
        attempts += 1
        left_behind = partial.exists()  # checked before the run starts, which removes it
        killed, err = _run_until(CLI + args + ["--out", str(out)], moment, when)
        if killed:
            kills += 1
            if partial.exists():
                phases["partial"] = phases.get("partial", 0) + 1
                try:
                    load_dataset(partial, LoadConfig(cache=False))
                    # only when killed between removing the marker and the rename: then it is complete
                    assert not (partial / INCOMPLETE_MARKER).exists()
                    assert _dataset_bytes(partial) == expected
                except DatasetError as exc:
                    assert "an incomplete set" in str(exc) or "holds no files" in str(exc), exc
            if not out.exists():
                phases["absent"] = phases.get("absent", 0) + 1
                continue
        elif left_behind:
            assert f"{partial}: removing the incomplete output an interrupted run left behind" in err, err
        assert _dataset_bytes(out) == expected  # present means complete, byte for byte
        data = load_dataset(out, LoadConfig(cache=False))
        assert len(data.split("training")) == 42 and len(data.split("test")) == 14
        assert not partial.exists()
        phases["complete"] = phases.get("complete", 0) + 1
        out = None
    print("sim generate: where the kills left the set:", phases)
    # Most kills must have hit the set while it was being simulated or written.
    assert phases.get("absent", 0) >= KILLS // 2 and phases.get("partial", 0) >= KILLS // 3, phases
