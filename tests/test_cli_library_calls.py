"""What the CLI used to do itself, now one library function each (issue 20, point 6)."""

from __future__ import annotations

import logging
import shutil

import pytest

from conftest import make_tree
from tinydrive.data import LoadConfig, load_combined, load_dataset
from tinydrive.errors import ConfigError, ModelError
from tinydrive.quant import QuantConfig
from tinydrive.quant.store import pick_seed, quantize_run
from tinydrive.train import TrainConfig, preset, train
from tinydrive.train.resume import TrainOptions, train_setup


@pytest.fixture(scope="module")
def toy(tmp_path_factory):
    return make_tree(tmp_path_factory.mktemp("toy") / "Toy", {"training": 20, "test": 5})


@pytest.fixture(scope="module")
def two_seeds(toy, tmp_path_factory):
    """A vnn1 run of seeds 3 and 1 (two epochs) and its tflite quantized run."""
    root = tmp_path_factory.mktemp("runs")
    data = load_dataset(toy, LoadConfig(cache=False))
    run = train(TrainConfig(model="vnn1", seeds=(3, 1), schedule=preset("fast", epochs=2)), data, root / "run",
                progress=False)
    quantize_run(run, data, QuantConfig(scheme="tflite"), root / "q")
    return root


def test_pick_seed_takes_the_lowest_seed_by_default_and_names_the_seeds_a_run_has(two_seeds):
    seed, model = pick_seed(two_seeds / "q")
    assert seed == 1 and model.seed == 1
    assert pick_seed(two_seeds / "q", 3)[1].seed == 3
    with pytest.raises(ModelError, match=r"no seed 7; it has seeds \[1, 3\]"):
        pick_seed(two_seeds / "q", 7)


def test_a_resumed_training_keeps_its_stored_configuration_and_data_and_takes_a_new_engine(two_seeds, toy):
    setup = train_setup(TrainOptions(engine="torch"), two_seeds / "run", resume=True)
    assert setup.config.model == "vnn1" and setup.config.seeds == (3, 1) and setup.config.backend == "torch"
    assert setup.stored_data == [toy.resolve()]
    with pytest.raises(ConfigError, match="drop --seeds, --no-augment"):
        train_setup(TrainOptions(seeds=(0,), no_augment=True), two_seeds / "run", resume=True)
    with pytest.raises(ConfigError, match="--resume needs --out"):
        train_setup(TrainOptions(), None, resume=True)


def test_load_combined_names_several_sets_by_plus_and_says_what_skip_bad_let_through(toy, tmp_path, caplog,
                                                                                      monkeypatch):
    monkeypatch.setattr(logging.getLogger("tinydrive"), "propagate", True)  # the CLI's tests may have set it up
    other = shutil.copytree(toy, tmp_path / "Other")
    bad = next((other / "training").rglob("*.jpeg"))
    bad.write_bytes(b"")
    with caplog.at_level(logging.WARNING, logger="tinydrive"):
        combined = load_combined([toy, other], LoadConfig(skip_bad=True, cache=False))
    assert combined.name == "Toy+Other"
    assert len(combined.split("training")) == 2 * 7 * 20 - 1
    messages = [r.getMessage() for r in caplog.records]
    assert len(messages) == 1 and messages[0].startswith(f"skipped {bad}: empty file"), messages
    assert load_combined([toy], LoadConfig(cache=False)).name == "Toy"
