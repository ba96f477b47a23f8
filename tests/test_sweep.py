"""Sweeps through one executor interface: the same pure tasks give the same results locally and on Ray."""

from __future__ import annotations

import dataclasses

import pytest

from tinydrive.errors import DatasetError, RunError
from tinydrive.jobs.sweep import LocalExecutor, make_tasks, read_sweep, run_sweep, run_task


def _weights(out, manifest) -> dict[str, tuple]:
    """Every safetensors file of the sweep's runs: (metadata, {tensor: bytes}) (the file's key order is not fixed)."""
    from pathlib import Path

    from safetensors import safe_open

    found = {}
    for name, result in manifest["results"].items():
        for path in sorted((Path(out) / result["run"]).rglob("*.safetensors")):
            with safe_open(str(path), framework="numpy") as f:
                found[f"{name}/{path.name}"] = (f.metadata(), {k: f.get_tensor(k).tobytes() for k in f.keys()})
    return found


class _Counting(LocalExecutor):
    def __init__(self):
        super().__init__(1)
        self.ran = []

    def map(self, fn, tasks, done=None):
        self.ran += [t.name for t in tasks]
        return super().map(fn, tasks, done)


def test_a_local_sweep_writes_every_run_resumes_without_rework_and_refuses_foreign_folders(published, tmp_path):
    tasks = make_tasks(published, ("vnn2",), (0, 1), [("Dset-2.0",), ("Dset-2.0", "Dset-1.5")], ("Dset-1.0",),
                       epochs=1)
    assert [t.name for t in tasks] == ["2.0/vnn2/seed-0", "2.0/vnn2/seed-1", "2.0+1.5/vnn2/seed-0",
                                       "2.0+1.5/vnn2/seed-1"]
    executor = _Counting()
    manifest = run_sweep(tasks[:3], executor, tmp_path / "sweep")
    assert executor.ran == [t.name for t in tasks[:3]]
    assert manifest["results"]["2.0+1.5/vnn2/seed-0"]["training_rows"] == 14000
    assert all(0 <= r["accuracy"]["Dset-1.0"] <= 1 for r in manifest["results"].values())
    assert len({k.rsplit("/", 1)[0] for k in _weights(tmp_path / "sweep", manifest)}) == 3  # a run with weights each
    again = _Counting()
    manifest = run_sweep(tasks, again, tmp_path / "sweep")  # only the missing task runs
    assert again.ran == ["2.0+1.5/vnn2/seed-1"] and len(read_sweep(tmp_path / "sweep")["results"]) == 4
    (tmp_path / "mine").mkdir()
    (tmp_path / "mine" / "notes.txt").write_text("x")
    with pytest.raises(RunError, match="is not empty .*holds no sweep"):
        run_sweep(tasks, LocalExecutor(), tmp_path / "mine")
    wrong = dataclasses.replace(tasks[0], sha256=(("Dset-2.0", "0" * 64),))
    with pytest.raises(DatasetError, match="SHA-256 .* on this node, 000000000000 where the sweep was made"):
        run_task(wrong)


def test_ray_gives_the_local_executors_results_for_the_same_tasks(published, tmp_path):
    from tinydrive.jobs.sweep import RayExecutor

    tasks = make_tasks(published, ("vnn1", "vnn2"), (0,), [("Dset-2.0",)], ("Dset-1.0", "Dset-1.5"), epochs=2)
    local = run_sweep(tasks, LocalExecutor(), tmp_path / "local")
    executor = RayExecutor("local", num_cpus=2)
    try:
        remote = run_sweep(tasks, executor, tmp_path / "ray")
    finally:
        executor.shutdown()
    assert remote["executor"] == "ray (local)"
    assert {k: r["accuracy"] for k, r in remote["results"].items()} == \
        {k: r["accuracy"] for k, r in local["results"].items()}
    assert _weights(tmp_path / "ray", remote) == _weights(tmp_path / "local", local)  # bit for bit


def test_a_ray_address_that_does_not_answer_is_one_clear_error(tmp_path, capsys):
    from test_hardening import run_cli

    from tinydrive.jobs.sweep import RayExecutor

    with pytest.raises(RunError, match=r"Ray address '127.0.0.1:1' does not answer"):
        RayExecutor("127.0.0.1:1")
    with pytest.raises(RunError, match="expected HOST:PORT"):
        RayExecutor("nowhere")
    code, _out, err = run_cli(capsys, "sweep", "--sets", tmp_path, "--out", tmp_path / "s", "--models", "vnn2")
    assert code == 1 and "was not found in" in err and not (tmp_path / "s").exists()
