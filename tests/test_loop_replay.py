"""The loop replayed on the published recordings: every phase set trained, every test with and without dedupe."""

from __future__ import annotations

import json

import numpy as np
import pytest

from test_hardening import run_cli
from tinydrive.data import load_dataset
from tinydrive.data.dataset import row_hashes
from tinydrive.data.published import published_set
from tinydrive.errors import RunError
from tinydrive.loop.replay import ReplayConfig, read_replay, replay, replay_table
from tinydrive.train import load_run

SMALL = ReplayConfig(models=("vnn1",), seeds=(0, 1), epochs=1, train_sets=("Dset-2.0", "Dset-2.0+I1"),
                     test_sets=("Dset-2.0", "Dset-1.0"))


@pytest.fixture(scope="module")
def replayed(published, tmp_path_factory):
    out = tmp_path_factory.mktemp("replay") / "run"
    replay(published, out, SMALL, progress=False)
    return out


def test_every_phase_set_is_trained_and_every_test_counted_with_and_without_the_rows_seen_in_training(
        replayed, published):
    manifest = read_replay(replayed)
    assert set(manifest["runs"]) == {"Dset-2.0/vnn1", "Dset-2.0+I1/vnn1"}
    test20 = load_dataset(published_set("Dset-2.0", published)).split("test")
    for key, rec in manifest["runs"].items():
        train = load_dataset(published_set(rec["train_set"], published)).split("training")
        assert rec["training_rows"] == len(train)
        seen = np.isin(row_hashes(test20.lines), row_hashes(train.lines))
        cell = rec["accuracy"]["Dset-2.0"]
        assert cell["all"]["n"] == len(test20) and cell["dedupe"]["dropped"] == int(seen.sum()) > 1000
        assert cell["dedupe"]["n"] == len(test20) - int(seen.sum())
        assert rec["accuracy"]["Dset-1.0"]["dedupe"]["dropped"] == 0  # no train/test overlap (the data README)
        run = load_run(replayed / rec["run"])  # an ordinary training run
        assert run.complete and len(cell["all"]["per_seed"]) == 2
    assert "| vnn1 | Dset-2.0+I1 (+25%) | 8756 |" in replay_table(manifest)


def test_a_second_replay_reuses_the_runs_and_another_configuration_is_refused(replayed, published):
    stamps = {p: p.stat().st_mtime_ns for p in replayed.rglob("run.json")}
    replay(published, replayed, SMALL, progress=False)
    assert {p: p.stat().st_mtime_ns for p in replayed.rglob("run.json")} == stamps
    from dataclasses import replace

    with pytest.raises(RunError, match=r"replay\.json: holds a replay of another configuration: stored config\.seeds "
                                       r"\[0, 1\], now \[0\]; "):
        replay(published, replayed, replace(SMALL, seeds=(0,)), progress=False)


def test_the_cli_replays_and_names_a_folder_without_the_published_sets(replayed, published, tmp_path, capsys):
    code, out, err = run_cli(capsys, "loop", "replay", "--sets", published, "--out", replayed, "--models", "vnn1",
                             "--seeds", "0,1", "--epochs", "1", "--json")
    # the CLI's default sets differ from SMALL's: refused by name, nothing retrained
    assert code == 1 and "holds a replay of another configuration: stored config.train_sets ['Dset-2.0', " in err
    assert "; stored config.test_sets ['Dset-2.0', 'Dset-1.0'], now " in err
    code, out, err = run_cli(capsys, "loop", "replay", "--sets", tmp_path, "--out", tmp_path / "r")
    assert code == 1 and "Dset-2.0 was not found in" in err and not (tmp_path / "r").exists()
    assert json.loads((replayed / "replay.json").read_text())["format"] == "tinydrive-replay/1"


def test_the_papers_protocol_merges_each_phases_collected_rows_into_dset_1_0(published, tmp_path):
    from dataclasses import replace

    config = replace(SMALL, seeds=(0,), test_sets=("Dset-1.0",), base="Dset-1.0")
    manifest = replay(published, tmp_path / "paper", config, progress=False)
    grown = load_dataset(published_set("Dset-2.0+I1", published)).split("training")
    base20 = load_dataset(published_set("Dset-2.0", published)).split("training")
    collected = int((~np.isin(row_hashes(grown.lines), row_hashes(base20.lines))).sum())
    assert collected == 1756  # the data README's count of I1's collected rows
    runs = manifest["runs"]
    assert runs["Dset-1.0/vnn1"]["training_rows"] == 7000
    assert runs["Dset-1.0+I1/vnn1"]["training_rows"] == 7000 + collected
    assert runs["Dset-1.0+I1/vnn1"]["phase"] == "+25%" and runs["Dset-1.0/vnn1"]["phase"] == "Dset-1.0"
    assert "| vnn1 | Dset-1.0+I1 (+25%) | 8756 |" in replay_table(manifest)
