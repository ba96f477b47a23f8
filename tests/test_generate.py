"""Datasets from the world: the published layout, a manifest, byte-identical for a seed."""

from __future__ import annotations

import csv
import hashlib
from dataclasses import replace

import numpy as np
import pytest
from typer.testing import CliRunner

from tinydrive.cli import app
from tinydrive.data import load_dataset
from tinydrive.errors import RunError, SimError
from tinydrive.car.generate import GenerateConfig, generate
from tinydrive.states import STATES

SMALL = GenerateConfig(exposure_ms=1.0, per_class=20, test_per_class=8, cars=16, seed=5)


def _digest(root):
    h = hashlib.sha256()
    for p in sorted(root.rglob("*")):
        if p.is_file():
            h.update(p.relative_to(root).as_posix().encode())
            h.update(p.read_bytes())
    return h.hexdigest()


def test_same_seed_gives_byte_identical_datasets(tmp_path):
    generate(SMALL, tmp_path / "a" / "Dset-1.0")
    generate(SMALL, tmp_path / "b" / "Dset-1.0")
    assert _digest(tmp_path / "a" / "Dset-1.0") == _digest(tmp_path / "b" / "Dset-1.0")
    generate(replace(SMALL, seed=6), tmp_path / "c" / "Dset-1.0")
    assert _digest(tmp_path / "a" / "Dset-1.0") != _digest(tmp_path / "c" / "Dset-1.0")


def test_generated_set_loads_in_the_published_layout_with_a_manifest(tmp_path):
    out = tmp_path / "Dset-1.0"
    summary = generate(SMALL, out)
    ds = load_dataset(out)
    assert ds.split("training").counts() == {s: 20 for s in STATES}
    assert ds.split("test").counts() == {s: 8 for s in STATES}
    assert ds.metadata.get("acquisition_ms") == 1.0
    rows = list(csv.DictReader(open(out / "manifest.csv")))
    assert len(rows) == summary["files"] == 7 * 28
    assert {r["file"] for r in rows} == {p.relative_to(out).as_posix() for p in out.rglob("*.jpeg")}
    for r in rows:  # labelled by the map: every file sits in the folder of its true state
        assert r["file"].split("/")[1] == r["state"] == r["truth"]
        assert float(r["exposure_ms"]) == 1.0 and r["seed"] == "5"
    # the published lookup table: nothing between 95 and 187 (after JPEG, allow a little ringing)
    lines = ds.split("training").lines[:, 2:142]
    assert np.mean((lines > 100) & (lines < 180)) < 0.01
    # each state's files are consecutive runs: frame numbers follow car then time
    first = [r for r in rows if r["split"] == "training" and r["state"] == "Straight"]
    steps = [(int(r["car"]), int(r["step"])) for r in first]
    assert steps == sorted(steps)


def test_label_expert_files_each_line_under_the_experts_state(tmp_path):
    out = tmp_path / "Dset-1.0"
    generate(replace(SMALL, label="expert", per_class=10, test_per_class=0), out)
    rows = list(csv.DictReader(open(out / "manifest.csv")))
    assert rows and all(r["file"].split("/")[1] == r["state"] == r["expert"] for r in rows)
    assert load_dataset(out).split("training").counts() == {s: 10 for s in STATES}


def test_an_existing_output_is_never_overwritten(tmp_path):
    out = tmp_path / "set"
    generate(SMALL, out)
    before = _digest(out)
    with pytest.raises(RunError, match="already holds a generated dataset"):
        generate(SMALL, out)
    assert _digest(out) == before


def test_a_circuit_without_some_state_is_refused_before_simulating(tmp_path, monkeypatch):
    import yaml
    import tinydrive.car.generate as record
    from tinydrive.sim.world import WorldConfig

    square = {"name": "square", "pieces": [{"type": "straight", "length_m": 1.0},
                                           {"type": "left_arc", "radius_m": 0.6, "angle_deg": 90}] * 4}
    path = tmp_path / "square.yaml"
    path.write_text(yaml.safe_dump(square))
    config = replace(SMALL, world=WorldConfig(circuit=str(path)))

    def no_driving(*args, **kwargs):
        raise AssertionError("the fleet was driven although the circuit cannot produce every state")

    monkeypatch.setattr(record, "collect", no_driving)
    with pytest.raises(SimError) as error:
        generate(config, tmp_path / "out")
    text = str(error.value)
    assert "circuit 'square'" in text and str(path) in text
    assert "has no piece showing Crossing, EndSpeedLimit, FinishLine, RightTurn, StartSpeedLimit" in text
    assert "crossing" in text and "right_arc" in text
    assert not (tmp_path / "out").exists()


def test_a_quota_the_fleet_cannot_meet_is_a_clear_error(tmp_path):
    with pytest.raises(SimError, match=r"short of their quota"):
        generate(replace(SMALL, max_steps=50), tmp_path / "out")
    assert not (tmp_path / "out").exists() and not (tmp_path / ".out.partial").exists()


def test_cli_generate_and_check(tmp_path):
    runner = CliRunner()
    out = tmp_path / "Dset-2.0"
    result = runner.invoke(app, ["sim", "generate", "--exposure-ms", "2.0", "--per-class", "10",
                                 "--test-per-class", "5", "--cars", "16", "--seed", "1", "--out", str(out), "-q"])
    assert result.exit_code == 0, result.output
    assert load_dataset(out).split("test").counts() == {s: 5 for s in STATES}
    result = runner.invoke(app, ["sim", "check", "--json"])
    assert result.exit_code == 0 and '"pieces": 22' in result.output


def test_cli_show_writes_a_png_of_the_map_and_both_waterfalls(tmp_path):
    out = tmp_path / "show.png"
    result = CliRunner().invoke(app, ["sim", "show", "--frames", "300", "--out", str(out)])
    assert result.exit_code == 0, result.output
    from PIL import Image

    image = Image.open(out)
    assert image.format == "PNG" and image.size[0] > 1000


def test_cli_reports_a_bad_circuit_by_piece_and_field(tmp_path):
    import subprocess
    import sys

    bad = tmp_path / "bad.yaml"
    bad.write_text("pieces:\n  - {type: straight, length_m: 1.0}\n  - {type: left_arc, radius_m: 0.1, angle_deg: 90}\n")
    proc = subprocess.run([sys.executable, "-m", "tinydrive.cli", "sim", "check", str(bad)], capture_output=True,
                          text=True)
    assert proc.returncode == 1
    assert "piece 1 (left_arc): field 'radius_m' = 0.1 is out of range" in proc.stderr
    assert "Traceback" not in proc.stderr
