"""Robustness to another car: the camera augmentation, sim mixing and the cross-domain protocol."""

from __future__ import annotations

import json
from dataclasses import replace
import subprocess
import sys

import numpy as np
import pytest

from tinydrive.data import Dataset, Split, load_dataset, mix
from tinydrive.data.dataset import row_hashes
from tinydrive.errors import ConfigError
from tinydrive.report.robustness import RobustnessConfig, carve_validation, folds, render_robustness, robustness
from tinydrive.train.augment import AugmentConfig, camera_augment
from tinydrive.train.schedule import Schedule
from tinydrive.train.trainer import TrainConfig


def _lines(n: int = 64, seed: int = 0) -> np.ndarray:
    """Published-looking lines: floor through the table, a dark tape band about the middle."""
    rng = np.random.default_rng(seed)
    raw = np.full((n, 143), 70.0) + rng.normal(0, 2, (n, 143))
    for k in range(n):
        c = 71 + rng.integers(-10, 11)
        raw[k, c - 4:c + 4] = 4.0
    lines = np.where(raw < 89, raw, raw + 106).clip(0, 255).round().astype(np.uint8)
    lines[:, [0, 1, 142]] = 255
    return lines


def cam(**changes) -> AugmentConfig:
    """The line transforms' preset with the given camera transforms on."""
    return replace(AugmentConfig.preset("line"), **changes)


def test_the_camera_preset_turns_on_the_transforms_chosen_on_the_training_splits_and_the_default_does_not():
    camera = AugmentConfig.preset("camera")
    assert camera.camera and camera.p_scale > 0 and camera.p_black_level > 0 and camera.exposure_ratio == (0.5, 3.0)
    assert camera.p_vignetting == camera.p_flare == camera.p_blur == 0  # measured to cost in-domain accuracy
    # the default stays the line transforms: the camera preset cost 0.9 point on the Dset-1.0 test and
    # one LeNet5 seed collapsed under it (docs/robustness.md)
    assert AugmentConfig() == AugmentConfig.preset("line")


def test_camera_augment_off_touches_neither_the_lines_nor_the_generator():
    lines = _lines()
    rng = np.random.default_rng(1)
    state = rng.bit_generator.state
    assert camera_augment(lines, rng, cam()) is lines
    assert rng.bit_generator.state == state


def test_camera_scale_widens_and_narrows_the_tape_about_the_centre():
    lines = _lines(200)
    dark = lambda x: (x[:, 2:-1] < 30).sum(axis=1)  # noqa: E731
    wide = camera_augment(lines, np.random.default_rng(0), cam(p_scale=1.0, scale=(2.0, 2.0),
                                                                          scale_centre_px=0.0))
    narrow = camera_augment(lines, np.random.default_rng(0), cam(p_scale=1.0, scale=(0.5, 0.5),
                                                                            scale_centre_px=0.0))
    assert np.median(dark(wide)) >= 1.8 * np.median(dark(lines))
    assert np.median(dark(narrow)) <= 0.6 * np.median(dark(lines))
    # the constant columns of the published table stay as they were
    assert (wide[:, [0, 1, 142]] == 255).all() and (narrow[:, [0, 1, 142]] == 255).all()


def test_camera_black_level_lifts_the_tape_and_flare_lowers_the_contrast():
    lines = _lines(100)
    tape = lines < 30
    lifted = camera_augment(lines, np.random.default_rng(0), cam(p_black_level=1.0,
                                                                            black_level_dn=(30.0, 30.0)))
    assert abs(float(lifted[tape].astype(float).mean() - lines[tape].astype(float).mean()) - 30) < 2
    flared = camera_augment(lines, np.random.default_rng(0), cam(p_flare=1.0, flare=(0.4, 0.4)))
    assert flared[tape].mean() > lines[tape].mean() + 15


def test_camera_augment_is_a_function_of_the_generator_and_only_changes_drawn_lines():
    lines = _lines(300)
    config = cam(p_scale=0.3, p_blur=0.3)
    a = camera_augment(lines, np.random.default_rng(5), config)
    b = camera_augment(lines, np.random.default_rng(5), config)
    assert np.array_equal(a, b)
    changed = (a != lines).any(axis=1)
    assert 0.3 < changed.mean() < 0.7  # about 1 - 0.7^2 of the lines drawn


def test_bad_camera_ranges_are_refused_by_name():
    with pytest.raises(ConfigError, match="scale"):
        AugmentConfig(scale=(0.0, 2.0))
    with pytest.raises(ConfigError, match="p_blur"):
        AugmentConfig(p_blur=1.5)
    with pytest.raises(ConfigError, match="black_level_dn"):
        AugmentConfig(black_level_dn=(10.0, 5.0))


def test_a_run_json_from_before_the_camera_transforms_resumes_with_them_off():
    stored = TrainConfig().to_json()
    for name in ("p_scale", "p_vignetting", "p_flare", "p_black_level", "p_blur"):
        del stored["augment"][name]
    config = TrainConfig.from_json(stored)
    assert not config.augment.camera


def _split(n: int, state_of=lambda k: k % 7, seed: int = 0) -> Split:
    lines = _lines(n, seed)
    return Split(lines, np.array([state_of(k) for k in range(n)]), [f"f{k}.jpg" for k in range(n)], np.arange(n))


def test_mix_keeps_every_real_row_and_adds_the_asked_share_of_simulated_ones():
    real = Dataset("real", {"training": _split(300), "test": _split(20)}, sources=[{"path": "r", "sha256": "a"}])
    sim = Dataset("sim", {"training": _split(100, seed=3)}, sources=[{"path": "s", "sha256": "b"}])
    mixed = mix(real, sim, 0.25, seed=0)
    rows = mixed.split("training")
    assert len(rows) == 400  # 100 simulated = 25 % of 400
    assert np.isin(row_hashes(real.split("training").lines), row_hashes(rows.lines)).all()
    assert mixed.split("test") is real.split("test")
    assert mixed.sources[-1]["sim_mix"] == {"fraction": 0.25, "seed": 0, "rows": 100}
    assert len(mix(real, sim, 0.5).split("training")) == 600  # the simulated rows repeated when too few
    with pytest.raises(ConfigError, match="between 0 and 1"):
        mix(real, sim, 1.0)


def test_a_run_or_fold_whose_seeds_end_at_chance_is_named_in_the_report(tmp_path):
    """The lines of these sets say nothing about their states: no seed of the run or of its folds can learn,
    and the report names each, so that their means are not read as the network's figures."""
    from tinydrive.train import train

    sets = [Dataset(name, {"training": _split(350, seed=k), "test": _split(70, seed=k + 10)},
                    sources=[{"path": name, "sha256": name}]) for k, name in enumerate(("A", "B"))]
    recipe = TrainConfig(model="vnn1", seeds=(0, 1), schedule=Schedule(epochs=2))
    run = train(recipe, sets[0], tmp_path / "run", progress=False)
    report = robustness(run.path, sets, RobustnessConfig(shifts=False, sim_cars=False), tmp_path / "rob")
    assert set(report["seeds_at_chance"]) == {"this run", "test-A", "test-B"}
    assert all(set(seeds) == {"0", "1"} for seeds in report["seeds_at_chance"].values())
    text = render_robustness(report)
    assert text.count("ended its training at chance") == 6 and "test-B: warning: seed 1" in text


def test_validation_tails_hold_the_last_frames_of_every_state():
    split = _split(700)
    rest, tail = carve_validation(split, 0.2)
    assert len(rest) + len(tail) == 700 and len(tail) == 140
    for state in range(7):
        assert tail.frames[tail.states == state].min() > rest.frames[rest.states == state].max()


def test_folds_leave_each_set_out_then_take_each_alone():
    assert folds(["a", "b", "c"]) == [("b", "c"), ("a", "c"), ("a", "b"), ("a",), ("b",), ("c",)]
    assert folds(["a", "b"], singles=False) == []


def test_validation_mode_never_reads_a_test_split(published, tmp_path, monkeypatch):
    """Selection mode trains and scores on training splits only; the report says where each figure comes from."""
    from tinydrive.train import train

    sets = [load_dataset(published / f"{n}.tar.gz") for n in ("Dset-2.0", "Dset-1.0")]
    recipe = TrainConfig(model="vnn1", seeds=(0,), schedule=Schedule(epochs=1),
                         augment=AugmentConfig(p_scale=0.5))
    run = train(recipe, sets[1], tmp_path / "run", progress=False)
    read = []
    original = Dataset.split

    def spy(self, name):
        read.append(name)
        return original(self, name)

    monkeypatch.setattr(Dataset, "split", spy)
    report = robustness(run.path, sets, RobustnessConfig(split="validation", axes=("scale",)), tmp_path / "rob")
    assert "test" not in read
    assert report["own"]["retrained"] and report["own"]["trained_on"] == ["Dset-1.0"]
    assert [f["train"] for f in report["folds"]] == [["Dset-2.0"], ["Dset-1.0"]]
    fold = report["folds"][1]["scores"]
    assert fold["Dset-1.0"]["in_domain"] and not fold["Dset-2.0"]["in_domain"]
    # a set left out is scored on its whole training split, a set trained on on its held-out tail
    assert fold["Dset-2.0"]["n"] == len(sets[0].splits["training"])
    assert fold["Dset-1.0"]["n"] == report["sets"]["Dset-1.0"]["own_rows"] < len(sets[1].splits["training"])
    # the folds trained with the run's recipe, camera augmentation included
    stored = json.loads((tmp_path / "rob" / "folds" / "validation-Dset-1.0" / "float" / "run.json").read_text())
    assert stored["config"]["augment"]["p_scale"] == 0.5
    assert (tmp_path / "rob" / "shifts.png").stat().st_size > 1000
    assert len(report["shifts"]["axes"]["scale"]["severities"]) == 5


def test_a_mixed_runs_folds_mix_in_the_same_share_of_its_simulated_sources(published, tmp_path):
    """--sim-mix is part of the recipe the folds train again; a mixed run whose simulated sources are gone
    is refused by name, before any fold trains."""
    from tinydrive.errors import DatasetError
    from tinydrive.train import train

    d20, d10, stand_in = (load_dataset(published / f"{n}.tar.gz") for n in ("Dset-2.0", "Dset-1.0", "Dset-1.5"))
    recipe = TrainConfig(model="vnn1", seeds=(0,), schedule=Schedule(epochs=1))
    run = train(recipe, mix(d10, stand_in, 0.25, seed=3), tmp_path / "run", progress=False)
    config = RobustnessConfig(shifts=False, sim_cars=False)
    report = robustness(run.path, [d20, d10], config, tmp_path / "rob")
    assert report["sim_mix"]["fraction"] == 0.25 and report["sim_mix"]["seed"] == 3
    assert "recipe mixes simulated rows: 25 %" in render_robustness(report)
    for name, fold in (("Dset-2.0", d20), ("Dset-1.0", d10)):
        stored = json.loads((tmp_path / "rob" / "folds" / f"test-{name}+sim25%" / "float" / "run.json").read_text())
        real = len(fold.splits["training"])
        assert stored["data"]["rows"] == real + round(0.25 * real / 0.75)
        assert stored["data"]["sources"][-1]["sim_mix"] == {"fraction": 0.25, "seed": 3,
                                                            "rows": round(0.25 * real / 0.75)}
    meta = json.loads((run.path / "run.json").read_text())
    meta["data"]["sources"][-1]["path"] = str(tmp_path / "gone.tar.gz")
    (run.path / "run.json").write_text(json.dumps(meta))
    with pytest.raises(DatasetError, match="run.json: the run was trained with --sim-mix 0.25.*gone.tar.gz"):
        robustness(run.path, [d20, d10], config, tmp_path / "rob2")
    assert not (tmp_path / "rob2" / "folds").exists()


def test_robustness_on_the_command_line_scores_an_int8_run(published, tmp_path):
    from typer.testing import CliRunner

    from tinydrive.cli import app

    runner = CliRunner()
    d10 = str(published / "Dset-1.0.tar.gz")
    d15 = str(published / "Dset-1.5.tar.gz")
    result = runner.invoke(app, ["train", "--model", "vnn1", "--seeds", "0", "--epochs", "1", "--data", d10,
                                 "--out", str(tmp_path / "run"), "--quiet"])
    assert result.exit_code == 0, result.output
    result = runner.invoke(app, ["quantize", str(tmp_path / "run"), "--data", d10, "--out", str(tmp_path / "q")])
    assert result.exit_code == 0, result.output
    result = runner.invoke(app, ["robustness", str(tmp_path / "q"), "--data", d10, "--data", d15, "--no-singles",
                                 "--axes", "black_level", "--no-sim-cars", "--quiet", "--json"])
    assert result.exit_code == 0, result.output
    report = json.loads(result.stdout)
    assert report["int8"]["scheme"] == "tflite" and report["split"] == "test"
    assert report["own"]["scores"]["Dset-1.0"]["in_domain"] and not report["own"]["scores"]["Dset-1.5"]["in_domain"]
    assert set(report["shifts"]["axes"]) == {"black_level"}
    bad = subprocess.run([sys.executable, "-m", "tinydrive.cli", "robustness", str(tmp_path / "q"), "--data", d10,
                          "--axes", "warp"], capture_output=True, text=True)
    assert bad.returncode == 1 and "shift axis 'warp': expected one of scale" in bad.stderr


def test_selection_mode_on_the_command_line_scores_the_simulated_cars_too(published, tmp_path, monkeypatch):
    """--split validation reads no published test row, and still scores the simulated other cars (simulated
    data may choose settings), as the report mode does."""
    from typer.testing import CliRunner

    from tinydrive.cli import app
    from tinydrive.cli import robustness as command

    d10 = str(published / "Dset-1.0.tar.gz")
    car = Dataset("tiny-car", {"test": _split(70, seed=5)})
    monkeypatch.setattr(command, "_sim_cars", lambda config, quiet: [("tiny-car", car)])
    runner = CliRunner()
    result = runner.invoke(app, ["train", "--model", "vnn1", "--seeds", "0", "--epochs", "1", "--data", d10,
                                 "--out", str(tmp_path / "run"), "--quiet"])
    assert result.exit_code == 0, result.output
    result = runner.invoke(app, ["robustness", str(tmp_path / "run"), "--data", d10, "--split", "validation",
                                 "--no-loso", "--axes", "none", "--quiet", "--json"])
    assert result.exit_code == 0, result.output
    report = json.loads(result.stdout)
    assert report["split"] == "validation" and report["sim_cars"]["tiny-car"]["n"] == 70
    result = runner.invoke(app, ["robustness", str(tmp_path / "run"), "--data", d10, "--split", "validation",
                                 "--no-loso", "--axes", "none", "--no-sim-cars", "--quiet", "--json"])
    assert "sim_cars" not in json.loads(result.stdout)


def test_augmentation_presets_and_changes_from_the_command_line():
    from tinydrive.train.resume import TrainOptions

    line = TrainOptions(augment_preset="line").new_config().augment
    assert not line.camera and line.exposure_ratio == (0.5, 1.3)
    changed = TrainOptions(augment_preset="line", augment=("p_scale=0.5", "scale=0.7:1.4")).new_config().augment
    assert changed.camera and changed.scale == (0.7, 1.4) and changed.exposure_ratio == (0.5, 1.3)
    assert not TrainOptions(no_augment=True).new_config().augment.enabled
    with pytest.raises(ConfigError, match="expected LO:HI"):
        TrainOptions(augment=("scale=2",)).new_config()
    with pytest.raises(ConfigError, match="FIELD one of enabled"):
        TrainOptions(augment=("warp=1",)).new_config()
    with pytest.raises(ConfigError, match="preset 'wide'"):
        TrainOptions(augment_preset="wide").new_config()


def test_a_run_recorded_before_the_camera_transforms_is_the_same_training_as_the_line_preset():
    from tinydrive.train.augment import CAMERA_FIELDS, augment_identity

    now = TrainConfig(augment=AugmentConfig.preset("line")).to_json()["augment"]
    before = {k: v for k, v in now.items() if k not in CAMERA_FIELDS}
    assert augment_identity(before) == augment_identity(json.loads(json.dumps(now)))
    camera = TrainConfig(augment=AugmentConfig.preset("camera")).to_json()["augment"]
    assert augment_identity(camera) != augment_identity(before)
