"""Training: both engines learn, agree with each other, leave a complete run directory, and resume exactly."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
import torch

from conftest import make_tree
from tinydrive.data import LoadConfig, load_dataset
from tinydrive.errors import RunError
from tinydrive.nets.io import load_weights
from tinydrive.train import AugmentConfig, Schedule, TrainConfig, Trainer, kernels, load_run, train
from tinydrive.nets import build
from tinydrive.train.engines import dropout_masks

FUSED = pytest.mark.skipif(not kernels.available(), reason=f"kernels: {kernels.unavailable_reason()}")


@pytest.fixture(scope="module")
def toy(tmp_path_factory):
    root = make_tree(tmp_path_factory.mktemp("toy") / "Toy", {"training": 40, "test": 15})
    return load_dataset(root, LoadConfig(cache=False))


def _config(backend, **schedule):
    base = dict(epochs=4, batch_size=32, lr=0.05, warmup_epochs=0.5)
    base.update(schedule)
    # The toy lines are not mirror-symmetric, so mirroring would contradict their labels.
    return TrainConfig(model="vnn2", seeds=(0, 1), schedule=Schedule(**base), backend=backend,
                       augment=AugmentConfig(p_mirror=0.0))


@pytest.mark.parametrize("backend", [pytest.param("fused", marks=FUSED), "torch"])
def test_each_engine_learns_a_separable_task(toy, tmp_path, backend):
    run = train(_config(backend), toy, tmp_path / "run", progress=False)
    test = toy.split("test")
    for seed, model in run.load_models().items():
        accuracy = (model.predict(test.lines) == test.states).mean()
        assert accuracy > 0.9, (seed, accuracy)
    assert run.meta["engine"] == backend


@FUSED
@pytest.mark.parametrize("model", ["vnn2", "vnn4", "lenet5"])
@pytest.mark.parametrize("dropout,augment", [(0.0, False), (0.5, False), (0.5, True)],
                         ids=["plain", "dropout", "dropout+augment"])
def test_fused_and_torch_engines_take_the_same_sgd_steps(toy, tmp_path, model, dropout, augment):
    """Same initial weights and batches: after a whole epoch the two engines' weights differ only by
    float rounding, also with dropout (both draw the kernels' masks) and augmentation (C vs numpy)."""
    config = dict(epochs=1, batch_size=16, lr=0.02, dropout=dropout, weight_decay=1e-3, nesterov=True)
    weights = {}
    for backend in ("fused", "torch"):
        cfg = _config(backend, **config)
        cfg.model = model
        cfg.augment = AugmentConfig(enabled=augment)
        run = train(cfg, toy, tmp_path / backend, progress=False)
        weights[backend] = [m.state_dict() for m in run.load_models().values()]
    start = build(model, 0).state_dict()
    moved = max(float((weights["torch"][0][k] - start[k]).abs().max()) for k in start)
    assert moved > 1e-2  # the epoch did train
    for fused, torch_weights in zip(weights["fused"], weights["torch"]):
        for key in torch_weights:
            torch.testing.assert_close(fused[key], torch_weights[key], rtol=1e-4, atol=2e-5)


def test_dropout_masks_differ_per_seed_and_drop_the_rate_asked():
    a = dropout_masks(1, 256, 6, 96, 0.5)
    b = dropout_masks(2, 256, 6, 96, 0.5)
    assert abs((a == 0).mean() - 0.5) < 0.02 and set(np.unique(a)) == {0.0, 2.0}
    assert (a != b).mean() > 0.4
    assert (dropout_masks(1, 256, 6, 96, 0.0) == 1.0).all()


def test_the_run_directory_holds_everything_and_no_pickle(toy, tmp_path):
    out = tmp_path / "run"
    train(_config("auto"), toy, out, progress=False)
    names = sorted(p.name for p in out.iterdir())
    assert names == ["checkpoint-4.safetensors", "run.json", "seed-0.safetensors", "seed-1.safetensors",
                     "train-rows.safetensors"]
    meta = json.loads((out / "run.json").read_text())
    assert meta["format"] == "tinydrive-run/1" and meta["status"] == "complete"
    assert meta["model"] == "vnn2" and meta["seeds"] == [0, 1]
    assert meta["config"]["schedule"]["epochs"] == 4 and "augment" in meta["config"]
    assert meta["data"]["rows"] == 280 and len(meta["data"]["sources"][0]["sha256"]) == 64
    assert meta["tinydrive_version"] and meta["torch_version"]
    assert len(meta["history"]) == 4 and len(meta["history"][0]["loss"]) == 2
    assert meta["metrics"]["samples_per_second"] > 0
    for path in out.iterdir():
        assert b"\x80\x04\x95" not in path.read_bytes()[:16]  # no pickle header
    assert load_weights(out / "seed-1.safetensors").name == "vnn2"


class _Interrupt(Exception):
    pass


@pytest.mark.parametrize("backend", [pytest.param("fused", marks=FUSED), "torch"])
def test_an_interrupted_run_resumes_to_the_same_weights(toy, tmp_path, backend):
    config = _config(backend)
    straight = train(config, toy, tmp_path / "straight", progress=False).load_models()

    def stop_after_two(trainer, record):
        if record.epoch == 3:
            raise _Interrupt  # raised before epoch 3 is checkpointed: resume redoes it

    with pytest.raises(_Interrupt):
        train(config, toy, tmp_path / "resumed", progress=False, callbacks=[stop_after_two])
    assert load_run(tmp_path / "resumed").meta["status"] == "running"
    assert load_run(tmp_path / "resumed").meta["epochs_done"] == 2
    resumed = train(config, toy, tmp_path / "resumed", resume=True, progress=False).load_models()
    for seed in straight:
        for key, value in straight[seed].state_dict().items():
            assert torch.equal(value, resumed[seed].state_dict()[key]), (seed, key)
    assert len(load_run(tmp_path / "resumed").meta["history"]) == 4


def test_a_stored_run_is_never_overwritten(toy, tmp_path):
    out = tmp_path / "run"
    train(_config("auto", epochs=1), toy, out, progress=False)
    before = (out / "seed-0.safetensors").read_bytes()
    with pytest.raises(RunError, match=r"already holds a training run \(status 'complete'\); pass --resume"):
        train(_config("auto", epochs=1), toy, out, progress=False)
    with pytest.raises(RunError, match=r"run\.json: holds a training run of another configuration: stored "
                                       r"schedule\.epochs 1, now 2; "):
        train(_config("auto", epochs=2), toy, out, resume=True, progress=False)
    assert (out / "seed-0.safetensors").read_bytes() == before
    # Resuming a complete run changes nothing.
    train(_config("auto", epochs=1), toy, out, resume=True, progress=False)
    assert (out / "seed-0.safetensors").read_bytes() == before


def test_resume_needs_a_run(toy, tmp_path):
    with pytest.raises(RunError, match=r"none: no training run to resume \(no run\.json\)"):
        Trainer(_config("auto"), toy, tmp_path / "none", resume=True, progress=False)


def test_cli_train_then_resume_then_eval_json(tmp_path):
    root = make_tree(tmp_path / "Toy", {"training": 20, "test": 10})
    out = tmp_path / "run"
    base = [sys.executable, "-m", "tinydrive.cli"]
    done = subprocess.run(base + ["train", "--model", "vnn1", "--data", str(root), "--out", str(out), "--epochs",
                                  "2", "--seeds", "3,4", "--quiet"], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    again = subprocess.run(base + ["train", "--out", str(out), "--resume", "--quiet"], capture_output=True,
                           text=True)
    assert again.returncode == 0, again.stderr
    result = subprocess.run(base + ["eval", str(out), "--data", str(root), "--json"], capture_output=True,
                            text=True)
    assert result.returncode == 0, result.stderr
    report = json.loads(result.stdout)
    assert report["model"] == "vnn1" and report["seeds"] == [3, 4]
    (res,) = report["results"]
    assert res["data"] == str(root) and res["split"] == "test" and res["n"] == 70
    assert 0 <= res["accuracy_std"] and 0 <= res["accuracy_mean"] <= 1
    assert np.array(res["confusion"]).sum() == 2 * 70
    assert set(res["per_state"]) == {"Crossing", "EndSpeedLimit", "FinishLine", "LeftTurn", "RightTurn",
                                     "StartSpeedLimit", "Straight"}
    assert res["dedupe"] == {"used": False, "dropped": 0}


def test_a_seed_that_ends_at_chance_is_named_by_train_and_eval_and_one_that_learned_is_not(toy, tmp_path):
    from conftest import synthetic_line
    from tinydrive.data.writer import encode_line
    from tinydrive.states import STATES

    learned = train(_config("auto"), toy, tmp_path / "learned", progress=False)
    assert learned.seeds_at_chance() == {} and "seeds_at_chance" not in learned.describe()
    # every state's folder holds lines of one state: nothing tells the states apart, so no seed can learn
    rng = np.random.default_rng(1)
    for split, count in (("training", 30), ("test", 5)):
        for state in STATES:
            (tmp_path / "same" / split / state).mkdir(parents=True)
            for n in range(count):
                (tmp_path / "same" / split / state / f"{n}Image.jpeg").write_bytes(encode_line(synthetic_line(0, rng)))
    out, base = tmp_path / "run", [sys.executable, "-m", "tinydrive.cli"]
    done = subprocess.run(base + ["train", "--model", "vnn1", "--data", str(tmp_path / "same"), "--out", str(out),
                                  "--epochs", "2", "--seeds", "3,4", "--quiet"], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    for seed in (3, 4):
        assert f"warning: seed {seed} ended its training at chance" in done.stderr, done.stderr
    assert done.stderr.count("it never learned") == 2 and "a guess by the states' shares 1.946" in done.stderr
    shown = subprocess.run(base + ["eval", str(out), "--data", str(tmp_path / "same")], capture_output=True,
                           text=True)
    assert shown.returncode == 0 and shown.stdout.count("ended its training at chance") == 2, shown.stderr
    report = json.loads(subprocess.run(base + ["eval", str(out), "--data", str(tmp_path / "same"), "--json"],
                                       capture_output=True, text=True).stdout)
    assert set(report["seeds_at_chance"]) == {"3", "4"}
    assert all(s["final_loss"] >= 0.9 * np.log(7) for s in report["seeds_at_chance"].values())
    # its int8 models say it too, from the training run they came from
    from tinydrive.quant.quantize import QuantConfig
    from tinydrive.quant.store import load_quant_run, quantize_run

    same = load_dataset(tmp_path / "same", LoadConfig(cache=False))
    quantize_run(load_run(out), same, QuantConfig(), tmp_path / "int8")
    assert set(load_quant_run(tmp_path / "int8").describe()["seeds_at_chance"]) == {"3", "4"}


def test_a_seed_that_learned_and_collapsed_is_named_with_its_best_epoch(tmp_path):
    from tinydrive.states import STATES
    from tinydrive.train.run import Run, chance_notes

    # the history of docs/robustness.md's LeNet5 run under the camera preset, shortened: seed 2 learned to
    # 67 % by epoch 2, then collapsed to ln 7 for good; seed 0 learned
    losses = [(1.93, 1.94), (0.81, 0.81), (0.60, 1.963), (0.55, 1.946)]
    history = [{"epoch": e + 1, "loss": list(pair), "accuracy": [0.9, 0.671 if e == 1 else 0.14]}
               for e, pair in enumerate(losses)]
    run = Run(path=tmp_path, meta={"seeds": [0, 2], "history": history, "data": {"states": dict.fromkeys(STATES)}})
    chance = run.seeds_at_chance()
    assert list(chance) == [2] and chance[2]["best_epoch"] == 2 and chance[2]["best_accuracy"] == 0.671
    (note,) = chance_notes(chance)
    assert "seed 2" in note and "it had reached 67.1 % (loss 0.810) at epoch 2 and collapsed" in note
    # on a set of two states in shares 0.9 / 0.1, guessing by the shares costs 0.325, not ln 7: a seed that
    # stays there learned nothing, one well below it did
    guessing = [{"epoch": 1, "loss": [0.33, 0.05], "accuracy": [0.9, 0.99]}]
    skewed = Run(path=tmp_path, meta={"seeds": [0, 1], "history": guessing,
                                      "data": {"states": {"Straight": 900, "Crossing": 100}}})
    assert list(skewed.seeds_at_chance()) == [0]
    assert skewed.seeds_at_chance()[0]["chance_loss"] == pytest.approx(-(0.9 * np.log(0.9) + 0.1 * np.log(0.1)))

