"""A network trained only on the simulated world recognises the published recordings (issue 3 goal: >= 80 %)."""

from __future__ import annotations

from dataclasses import replace

import pytest

from tinydrive.car.generate import default_sim_sets, training_configs
from tinydrive.data import load_dataset, load_datasets
from tinydrive.train import TrainConfig, train
from tinydrive.train.evaluate import evaluate_run


@pytest.mark.slow
def test_vnn4_trained_on_simulated_sets_is_80_percent_right_on_every_published_test_set(published, tmp_path):
    # The training world of `train --sim`, at half its cars and lines per state (64 x 1,000, for the suite's
    # time); the full sets' figures are benchmarks/sim_to_real.py's.
    smaller = [replace(config, cars=64, per_class=1000, test_per_class=0) for config in training_configs()]
    sets = default_sim_sets(tmp_path / "sim", configs=smaller)
    run = train(TrainConfig(model="vnn4", seeds=(0,)), load_datasets(sets, name="sim"), tmp_path / "run",
                progress=False)
    tests = [(name, load_dataset(published / f"{name}.tar.gz")) for name in ("Dset-2.0", "Dset-1.5", "Dset-1.0")]
    report = evaluate_run(run, tests)
    accuracy = {r["name"]: r["accuracy_mean"] for r in report["results"]}
    assert min(accuracy.values()) >= 0.80, accuracy
