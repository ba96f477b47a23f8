"""Acceptance: the default schedule, 3 seeds, on Dset-2.0 + 1.5 + 1.0 training, reaches >= 97.0 % mean
accuracy on the Dset-1.0 test set for VNN4 and for LeNet5 (the paper's closed loop reaches 97.4 / 98.3 %).

These train for real (about 1.5 minutes each on 2 cores): ``pytest -m "not slow"`` leaves them out.
"""

from __future__ import annotations

import pytest

from tinydrive.data import load_dataset, load_datasets
from tinydrive.train import TrainConfig, train
from tinydrive.train.evaluate import evaluate_run

pytestmark = pytest.mark.slow


@pytest.mark.parametrize("model", ["vnn4", "lenet5"])
def test_default_schedule_reaches_97_percent_on_dset10_test(published, tmp_path, model):
    data = load_datasets([published / f"{name}.tar.gz" for name in ("Dset-2.0", "Dset-1.5", "Dset-1.0")])
    run = train(TrainConfig(model=model, seeds=(0, 1, 2)), data, tmp_path / model, progress=False)
    test = load_dataset(published / "Dset-1.0.tar.gz")
    (result,) = evaluate_run(run, [("Dset-1.0", test)])["results"]
    assert result["n"] == 2466
    assert result["accuracy_mean"] >= 0.970, result["accuracy_per_seed"]
