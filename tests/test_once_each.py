"""Things done in one place: a published set's default path, seed validation, per-state recall."""

from __future__ import annotations

import numpy as np
import pytest

from tinydrive.errors import ConfigError, DatasetError, RunError
from tinydrive.states import NUM_STATES, STATES, confusion_matrix, recall
from tinydrive.validate import MAX_SEED, Fields, check_seeds


def test_a_published_set_is_found_as_archive_or_folder_under_tinydrive_data(tmp_path, monkeypatch):
    from tinydrive.data.published import published_path, published_set
    from tinydrive.targets.estimate import estimate_lines

    monkeypatch.setenv("TINYDRIVE_DATA", str(tmp_path))
    assert published_path("Dset-1.0") == tmp_path / "Dset-1.0.tar.gz"  # neither there: the archive's path
    (tmp_path / "Dset-1.0").mkdir()
    assert published_path("Dset-1.0") == tmp_path / "Dset-1.0"
    assert published_set("Dset-1.0") == tmp_path / "Dset-1.0"
    with pytest.raises(DatasetError, match="set TINYDRIVE_DATA"):
        published_set("Dset-2.0")
    (tmp_path / "Dset-1.0").rmdir()
    lines, source = estimate_lines(n=4)  # the targets' default lines follow the same path: random without it
    assert lines.shape == (4, 143) and source == "random lines (seed 0)"


@pytest.mark.parametrize("seeds,needle", [
    ((), "seeds: expected at least one seed"),
    ((0, 0), r"seeds \[0, 0\]: expected distinct seeds"),
    ((0, -1), "seeds = -1: expected an integer from 0 to"),
    ((0, MAX_SEED + 1), f"seeds = {MAX_SEED + 1}: expected an integer"),
    ((True,), "seeds = True: expected an integer"),
    (5, "seeds = 5: expected a list of seeds"),
])
def test_every_seed_list_is_checked_alike(seeds, needle):
    from tinydrive.jobs.pipeline import ReproduceConfig
    from tinydrive.loop.imitation import LoopConfig
    from tinydrive.loop.replay import ReplayConfig
    from tinydrive.train import TrainConfig

    with pytest.raises(ConfigError, match=needle):
        check_seeds(seeds)
    for config in (lambda: TrainConfig(seeds=seeds), lambda: ReplayConfig(seeds=seeds),
                   lambda: LoopConfig(seeds=seeds), lambda: ReproduceConfig(data="d", seeds=seeds)):
        with pytest.raises(ConfigError, match=needle):
            config()
    with pytest.raises(RunError, match="field 'seeds'.*expected a non-empty list of distinct integer seeds"):
        Fields({"seeds": list(seeds) if isinstance(seeds, tuple) else seeds}, "run.json", RunError).seeds("seeds")
    assert check_seeds([2, 0, 1]) == (2, 0, 1)


def test_per_state_recall_is_one_function_for_the_expert_and_the_student():
    from tinydrive.expert.evaluate import ExpertScore
    from tinydrive.train.evaluate import SetResult

    truth = np.array([0, 0, 1, 1, 1, 2])
    predicted = np.array([0, 1, 1, 1, 0, 2])
    confusion = confusion_matrix(truth, predicted)
    expected = {STATES[0]: 0.5, STATES[1]: 2 / 3, STATES[2]: 1.0} | {s: None for s in STATES[3:]}
    assert recall(confusion) == pytest.approx(expected)
    assert ExpertScore(confusion).per_state() == recall(confusion)
    other = confusion_matrix(truth, truth)
    result = SetResult("d", "d", "test", len(truth), [0, 1], [0.5, 1.0], [confusion, other])
    per_state = result.per_state()
    assert list(per_state) == list(STATES[:3])  # states without rows are left out
    assert per_state[STATES[1]]["accuracy_per_seed"] == pytest.approx([2 / 3, 1.0])
    assert per_state[STATES[1]]["n"] == 3 and NUM_STATES == 7
