"""A sweep folder holds one configuration per task: a rerun skips a task only when its stored record agrees.

Issue 19, point 1: a rerun into an existing sweep with other ``--epochs``,
augmentation or test sets used to return the earlier results, because tasks
were skipped by their name (sets, network, seed) alone. Now the same
configuration is skipped, another one is refused before anything runs (each
differing field named, nothing stored touched), and a stored result whose task
record is missing or malformed is refused rather than reused.

Most tests run ``run_sweep`` with an executor that packs a one-file run
instead of training (the skipping is the driver's job, not the task's); the
last one runs the real command on small synthetic sets.
"""

from __future__ import annotations

import dataclasses
import json
import shutil
from pathlib import Path

import pytest

from conftest import make_tree
from tinydrive.errors import RunError
from tinydrive.jobs.sweep import SWEEP_JSON, LocalExecutor, make_tasks, read_sweep, run_sweep


class _Recording(LocalExecutor):
    """Runs no training: each task's result is a run folder with one file naming the task's epochs."""

    def __init__(self):
        super().__init__(1)
        self.ran: list[str] = []

    def map(self, fn, tasks, done=None):
        """Return a result shaped like ``run_task``'s for every task, recording which tasks were given."""
        import io
        import tarfile

        results = []
        for task in tasks:
            self.ran.append(task.name)
            buffer = io.BytesIO()
            with tarfile.open(fileobj=buffer, mode="w:gz") as tar:
                body = f"epochs {task.epochs} augment {task.augment}".encode()
                info = tarfile.TarInfo("weights.txt")
                info.size = len(body)
                tar.addfile(info, io.BytesIO(body))
            results.append({"task": task.to_json(), "name": task.name,
                            "accuracy": {n: 0.5 for n in task.test_sets}, "training_rows": 1, "seconds": 0.0,
                            "run": buffer.getvalue(), "worker": "recording"})
            if done:
                done(results[-1])
        return results


@pytest.fixture(scope="module")
def sets(tmp_path_factory) -> Path:
    """A folder holding three tiny synthetic 'published' sets (folders, so they have no archive hash)."""
    root = tmp_path_factory.mktemp("published")
    for i, name in enumerate(("Dset-2.0", "Dset-1.5", "Dset-1.0")):
        make_tree(root / name, {"training": 3, "test": 2}, seed=i)
    return root


def _tasks(sets, seeds=(0, 1), tests=("Dset-1.0",), epochs=3, augment=True):
    return make_tasks(sets, ("vnn2",), seeds, [("Dset-2.0",)], tests, epochs=epochs, augment=augment)


def _stored(out: Path) -> dict[str, bytes]:
    """Every file of the sweep folder, by path: what must not change when a rerun is refused."""
    return {str(p.relative_to(out)): p.read_bytes() for p in sorted(out.rglob("*")) if p.is_file()
            and not p.name.startswith(".")}


def test_a_rerun_with_other_epochs_augmentation_or_test_sets_is_refused_naming_each_field_and_runs_nothing(
        sets, tmp_path):
    out = tmp_path / "sweep"
    run_sweep(_tasks(sets), _Recording(), out)
    before = _stored(out)
    cases = [
        (_tasks(sets, epochs=5), ["stored epochs 3, now 5"]),
        (_tasks(sets, augment=False), ["stored augment True, now False"]),
        (_tasks(sets, tests=("Dset-1.0", "Dset-1.5")), ["stored test_sets Dset-1.0, now Dset-1.0,Dset-1.5"]),
        (_tasks(sets, epochs=5, augment=False, tests=("Dset-1.5",)),
         ["stored epochs 3, now 5", "stored augment True, now False", "stored test_sets Dset-1.0, now Dset-1.5"]),
        (_tasks(sets, seeds=(0, 1, 2), epochs=5), ["stored epochs 3, now 5"]),  # a new task does not run either
    ]
    for tasks, fields in cases:
        executor = _Recording()
        with pytest.raises(RunError) as caught:
            run_sweep(tasks, executor, out)
        message = str(caught.value)
        assert "\n" not in message and message.startswith(str(out))
        for name in ("2.0/vnn2/seed-0", "2.0/vnn2/seed-1"):  # every changed task is named with every field
            assert f"task {name}: {'; '.join(fields)}" in message
        assert "seed-2" not in message and "choose a new --out" in message
        assert executor.ran == []
        assert _stored(out) == before  # neither sweep.json nor a run was touched


def test_a_task_stores_the_epochs_it_trains_so_a_later_default_is_another_configuration(sets, tmp_path):
    """Without --epochs a task records the fast schedule's number: a tinydrive with another default sees it."""
    import dataclasses

    from tinydrive.train.schedule import preset

    out = tmp_path / "sweep"
    run_sweep(_tasks(sets, epochs=None), _Recording(), out)
    stored = json.loads((out / "sweep.json").read_text())["results"]
    assert {r["task"]["epochs"] for r in stored.values()} == {preset("fast").epochs}
    later = [dataclasses.replace(t, epochs=preset("fast").epochs + 1) for t in _tasks(sets, epochs=None)]
    with pytest.raises(RunError, match=f"stored epochs {preset('fast').epochs}, now {preset('fast').epochs + 1}"):
        run_sweep(later, _Recording(), out)


def test_the_same_configuration_is_skipped_whatever_the_test_sets_order_or_the_default_epochs_spelled_out(
        sets, tmp_path):
    from tinydrive.train.schedule import preset

    out = tmp_path / "sweep"
    run_sweep(_tasks(sets, tests=("Dset-1.0", "Dset-1.5"), epochs=None), _Recording(), out)
    executor = _Recording()
    manifest = run_sweep(_tasks(sets, seeds=(0, 1, 2), tests=("Dset-1.5", "Dset-1.0"),
                                epochs=preset("fast").epochs), executor, out)
    assert executor.ran == ["2.0/vnn2/seed-2"]
    assert sorted(manifest["results"]) == ["2.0/vnn2/seed-0", "2.0/vnn2/seed-1", "2.0/vnn2/seed-2"]


def test_other_data_in_a_set_the_task_reads_is_refused_naming_the_set_and_a_set_it_does_not_read_is_not(
        sets, tmp_path):
    out = tmp_path / "sweep"
    hashes = (("Dset-1.0", "1" * 64), ("Dset-1.5", "5" * 64), ("Dset-2.0", "a" * 64))
    tasks = [dataclasses.replace(t, sha256=hashes) for t in _tasks(sets)]
    run_sweep(tasks, _Recording(), out)
    before = _stored(out)
    changed = [dataclasses.replace(t, sha256=(hashes[0], hashes[1], ("Dset-2.0", "b" * 64))) for t in tasks]
    executor = _Recording()
    with pytest.raises(RunError, match=r"task 2\.0/vnn2/seed-0: stored data Dset-2\.0 sha256 aaaaaaaaaaaa, now "
                                       r"sha256 bbbbbbbbbbbb"):
        run_sweep(changed, executor, out)
    # Dset-1.5 is hashed for the sweep but neither trained nor tested on by these tasks: its hash changes nothing
    unrelated = [dataclasses.replace(t, sha256=(hashes[0], ("Dset-1.5", "6" * 64), hashes[2])) for t in tasks]
    run_sweep(unrelated, executor, out)
    assert executor.ran == [] and _stored(out) == before


def test_a_folder_set_has_no_hash_so_the_same_sets_read_from_another_folder_are_refused(sets, tmp_path):
    out = tmp_path / "sweep"
    run_sweep(_tasks(sets), _Recording(), out)
    moved = tmp_path / "elsewhere"
    shutil.copytree(sets, moved)
    executor = _Recording()
    with pytest.raises(RunError, match=rf"task 2\.0/vnn2/seed-0: stored data Dset-1\.0 folder {sets}/Dset-1\.0, now "
                                       rf"folder {moved}/Dset-1\.0; stored data Dset-2\.0 folder {sets}/Dset-2\.0"):
        run_sweep(_tasks(moved), executor, out)
    assert executor.ran == []


NAME = "2.0/vnn2/seed-0"


def _no_task(results, out):
    del results[NAME]["task"]


def _task_text(results, out):
    results[NAME]["task"] = NAME


def _epochs_text(results, out):
    results[NAME]["task"]["epochs"] = "3"


def _no_hashes(results, out):
    del results[NAME]["task"]["sha256"]


def _no_augment_field(results, out):
    del results[NAME]["task"]["augment"]


def _extra_field(results, out):
    results[NAME]["task"]["lr"] = 0.1


def _other_task(results, out):
    results[NAME]["task"]["seed"] = 7


def _no_accuracy(results, out):
    results[NAME]["accuracy"] = {}


def _run_gone(results, out):
    shutil.rmtree(out / results[NAME]["run"])


def _not_an_object(results, out):
    results[NAME] = 1


@pytest.mark.parametrize("damage, field", [
    (_no_task, "field 'task' is missing"),
    (_task_text, "field 'task' is str"),
    (_epochs_text, "field 'task.epochs' is '3'"),
    (_no_hashes, "field 'task.sha256' is missing"),
    (_no_augment_field, "field 'task.augment' is missing"),
    (_extra_field, "field 'task.lr' is not a field of a task"),
    (_other_task, "field 'task' is the record of task 2.0/vnn2/seed-7"),
    (_no_accuracy, "field 'accuracy' has no accuracy on Dset-1.0"),
    (_run_gone, "field 'run' is 'runs/2.0/vnn2/seed-0', not a run folder"),
    (_not_an_object, "is int, not a task's result"),
])
def test_a_stored_result_whose_task_record_is_missing_or_malformed_is_refused_naming_it_not_reused(
        sets, tmp_path, damage, field):
    out = tmp_path / "sweep"
    run_sweep(_tasks(sets), _Recording(), out)
    manifest = json.loads((out / SWEEP_JSON).read_text())
    damage(manifest["results"], out)
    (out / SWEEP_JSON).write_text(json.dumps(manifest))
    before = _stored(out)
    executor = _Recording()
    with pytest.raises(RunError) as caught:
        run_sweep(_tasks(sets), executor, out)
    message = str(caught.value)
    assert message.startswith(f"{out / SWEEP_JSON}: results[{NAME!r}]") and field in message
    assert "\n" not in message and f"remove this result and runs/{NAME}" in message
    assert executor.ran == [] and _stored(out) == before


def test_results_that_are_not_a_table_of_tasks_are_refused_naming_the_field(sets, tmp_path):
    out = tmp_path / "sweep"
    run_sweep(_tasks(sets), _Recording(), out)
    manifest = json.loads((out / SWEEP_JSON).read_text())
    manifest["results"] = list(manifest["results"].values())
    (out / SWEEP_JSON).write_text(json.dumps(manifest))
    executor = _Recording()
    with pytest.raises(RunError, match=r"sweep\.json: field 'results' is list, expected the results by task name"):
        run_sweep(_tasks(sets), executor, out)
    assert executor.ran == []


def test_one_task_given_twice_runs_once_and_with_two_configurations_is_refused_before_anything_runs(
        sets, tmp_path):
    task = _tasks(sets, seeds=(0,))[0]
    executor = _Recording()
    with pytest.raises(RunError, match=r"task 2\.0/vnn2/seed-0 is given twice with different configurations "
                                       r"\(first epochs 3, now 4\)"):
        run_sweep([task, dataclasses.replace(task, epochs=4)], executor, tmp_path / "twice")
    assert executor.ran == [] and not (tmp_path / "twice" / SWEEP_JSON).exists()
    run_sweep([task, task], executor, tmp_path / "once")
    assert executor.ran == ["2.0/vnn2/seed-0"]


def test_the_sweep_command_refuses_another_epochs_in_one_line_keeps_the_stored_runs_and_adds_new_seeds(
        sets, tmp_path, capsys):
    from test_hardening import run_cli

    out = tmp_path / "sweep"
    common = ("sweep", "--sets", sets, "--out", out, "--models", "vnn1", "--training-set", "Dset-2.0", "--tests",
              "Dset-1.0")
    code, _, err = run_cli(capsys, *common, "--seeds", "0", "--epochs", "1")
    assert code == 0, err
    before = _stored(out)
    code, _, err = run_cli(capsys, *common, "--seeds", "0", "--epochs", "2")
    assert code == 1 and "Traceback" not in err
    assert err.strip().splitlines() == [f"error: {out}: task 2.0/vnn1/seed-0: stored epochs 1, now 2: a sweep folder "
                                        "holds one configuration per task, nothing was run; choose a new --out for "
                                        "this configuration"]
    assert _stored(out) == before
    code, _, err = run_cli(capsys, *common, "--seeds", "0,1", "--epochs", "1")
    assert code == 0, err
    assert "2.0/vnn1/seed-1:" in err and "2.0/vnn1/seed-0:" not in err  # only the new seed trained
    after = _stored(out)
    assert {k: v for k, v in after.items() if "seed-0" in k} == {k: v for k, v in before.items() if "seed-0" in k}
    assert read_sweep(out)["results"]["2.0/vnn1/seed-1"]["task"]["epochs"] == 1
