"""A training repeated on the same configuration and data gives the same weights; a job may copy it instead."""

from __future__ import annotations

import shutil

import numpy as np
from conftest import make_tree

from tinydrive.data import load_dataset
from tinydrive.train import Schedule, TrainConfig, load_run, train
from tinydrive.train.trainer import same_training


def _config(**change) -> TrainConfig:
    return TrainConfig(**{"model": "vnn2", "seeds": (0,), "schedule": Schedule(epochs=2, batch_size=32), **change})


def test_the_same_training_elsewhere_is_recognised_by_content_and_gives_the_same_weights(tmp_path):
    data = load_dataset(make_tree(tmp_path / "Toy", {"training": 20, "test": 5}))
    first = train(_config(), data, tmp_path / "a", progress=False)
    # the same files read from another folder: the same data by content
    shutil.copytree(tmp_path / "Toy", tmp_path / "elsewhere" / "Toy")
    moved = load_dataset(tmp_path / "elsewhere" / "Toy")
    assert same_training(tmp_path / "a", _config(), moved)
    again = train(_config(), moved, tmp_path / "b", progress=False)  # what a copy stands for
    for seed, model in first.load_models().items():
        other = again.load_models()[seed]
        for (name, a), (_, b) in zip(model.state_dict().items(), other.state_dict().items()):
            assert np.array_equal(a.numpy(), b.numpy()), name
    assert load_run(tmp_path / "b").complete


def test_another_configuration_other_rows_or_an_unfinished_run_are_not_the_same_training(tmp_path):
    data = load_dataset(make_tree(tmp_path / "Toy", {"training": 20, "test": 5}))
    train(_config(), data, tmp_path / "a", progress=False)
    assert not same_training(tmp_path / "a", _config(seeds=(1,)), data)
    assert not same_training(tmp_path / "a", TrainConfig(model="vnn2", seeds=(0,),
                                                         schedule=Schedule(epochs=3, batch_size=32)), data)
    other = load_dataset(make_tree(tmp_path / "Other", {"training": 20, "test": 5}, seed=1))
    assert not same_training(tmp_path / "a", _config(), other)
    assert not same_training(tmp_path / "missing", _config(), data)
    (tmp_path / "a" / "run.json").write_text("{not json")
    assert not same_training(tmp_path / "a", _config(), data)
