"""Issue 10's design points that are behaviour: one default per setting, checked formats, a cache that
follows the code, one CLI grammar."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from test_hardening import run_cli, runs, toy  # noqa: F401 (runs, toy: fixtures)
from tinydrive.errors import RunError
from tinydrive.car.generate import SIM_SETS, GenerateConfig, sim_sets_key
from tinydrive.quant.store import QUANT_JSON, load_quantized
from tinydrive.train import TrainConfig


def test_a_stored_config_without_init_takes_the_dataclass_default():
    stored = TrainConfig().to_json()
    del stored["init"]
    assert TrainConfig.from_json(stored).init == TrainConfig().init == "revive"


def test_a_quantized_run_with_another_format_is_refused_naming_the_field(runs, tmp_path):
    _, quantized = runs
    copy = tmp_path / "q"
    shutil.copytree(quantized, copy)
    meta = json.loads((copy / QUANT_JSON).read_text())
    meta["format"] = "tinydrive-quantized-run/99"
    (copy / QUANT_JSON).write_text(json.dumps(meta))
    with pytest.raises(RunError, match=r"quant\.json.*format.*tinydrive-quantized-run/1"):
        load_quantized(copy)


def test_the_sim_set_cache_key_follows_the_configuration_and_the_simulator_code(tmp_path):
    import tinydrive

    configs = [GenerateConfig(exposure_ms=e, seed=s) for _, e, s in SIM_SETS]
    package = tmp_path / "tinydrive"
    shutil.copytree(Path(tinydrive.__file__).parent, package,
                    ignore=shutil.ignore_patterns("__pycache__", "*.so"))
    key = sim_sets_key(configs, package)
    assert key == sim_sets_key(configs)  # the copy hashes like the installation
    assert sim_sets_key(configs[:2], package) != key
    camera = package / "sim" / "camera.py"
    camera.write_text(camera.read_text() + "\n# a changed camera model\n")
    assert sim_sets_key(configs, package) != key
    unrelated = package / "quant" / "engine.py"
    camera_key = sim_sets_key(configs, package)
    unrelated.write_text(unrelated.read_text() + "\n# not part of generation\n")
    assert sim_sets_key(configs, package) == camera_key


def test_the_generation_sources_are_the_modules_the_generator_imports_and_a_new_import_joins_the_key(tmp_path):
    import tinydrive
    from tinydrive.car.generate import generation_sources

    code = ("import sys, tinydrive.car.generate\n"
            "print(' '.join(sorted(m for m in sys.modules if m.startswith('tinydrive'))))")
    loaded = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.split()
    sources = generation_sources()
    modules = {".".join(("tinydrive", *f.with_suffix("").parts)).removesuffix(".__init__") for f in sources
               if f.suffix == ".py"}
    assert modules == set(loaded)  # exactly what importing the generator loads
    assert Path("sim/circuits/deployment.yaml") in sources and Path("quant/engine.py") not in sources
    configs = [GenerateConfig(exposure_ms=e, seed=s) for _, e, s in SIM_SETS]
    package = tmp_path / "tinydrive"
    shutil.copytree(Path(tinydrive.__file__).parent, package, ignore=shutil.ignore_patterns("__pycache__", "*.so"))
    key = sim_sets_key(configs, package)
    (package / "sim" / "noise.py").write_text("GAIN = 1.0\n")  # a new module: in the key once the world imports it
    assert sim_sets_key(configs, package) == key
    world = package / "sim" / "world.py"
    world.write_text(world.read_text().replace("\nimport numpy as np\n", "\nimport numpy as np\n\nfrom tinydrive.sim "
                                               "import noise\n", 1))
    assert Path("sim/noise.py") in generation_sources(package) and sim_sets_key(configs, package) != key


@pytest.mark.parametrize("argv,needle", [
    (["train", "--model", "vnn9"], "'vnn9' is not one of"),
    (["train", "--engine", "gpu"], "'gpu' is not one of"),
    (["train", "--schedule", "slow"], "'slow' is not one of"),
    (["quantize", "RUN", "--data", "D", "--out", "Q", "--scheme", "int4"], "'int4' is not one of"),
    (["export", "Q", "--out", "O", "--format", "zip"], "'zip' is not one of"),
    (["sim", "generate", "--out", "O", "--label", "guess"], "'guess' is not one of"),
])
def test_a_fixed_choice_is_checked_before_any_work(capsys, tmp_path, monkeypatch, argv, needle):
    monkeypatch.chdir(tmp_path)
    code, out, err = run_cli(capsys, *argv)
    assert code == 2 and needle in err and len(err.strip().splitlines()) == 1
    assert not any(tmp_path.iterdir())


def test_the_model_name_is_case_insensitive(capsys, tmp_path):
    code, _, err = run_cli(capsys, "train", "--model", "VNN9")
    assert code == 2 and "vnn9" in err.lower()
    code, _, err = run_cli(capsys, "train", "--model", "LeNet5", "--data", str(tmp_path / "none"))
    assert code == 1 and "none" in err  # got past the choice: the data is what is missing


def test_the_light_level_means_the_same_however_it_is_spelled(capsys):
    runs_of = []
    for spelling in ("100", "100.0", "1e2"):
        code, out, _ = run_cli(capsys, "expert", "stream", "--light", spelling, "--cars", "2", "--frames", "200",
                               "--json")
        assert code == 0
        runs_of.append({k: v for k, v in json.loads(out).items() if k != "light"})
    assert runs_of[0] == runs_of[1] == runs_of[2]


def test_every_option_of_every_command_has_a_help_text():
    import click
    import typer.main

    from tinydrive.cli import app

    missing = []

    def walk(command, path):
        for param in command.params:
            if isinstance(param, click.Option) and not param.help and param.name not in ("help",):
                missing.append(f"{path} {param.opts[0]}")
        for name, sub in getattr(command, "commands", {}).items():
            walk(sub, f"{path} {name}")

    walk(typer.main.get_command(app), "tinydrive")
    assert not missing, missing


def test_without_the_published_data_train_says_so_and_trains_on_simulated_sets(tmp_path, monkeypatch, capsys):
    """The default-data choice lives in the library (car.generate.default_training_sets); the CLI calls it."""
    import tinydrive.car.generate as generation
    from tinydrive.car.generate import generate

    small = tmp_path / "sim" / "Dset-1.0"
    generate(GenerateConfig(exposure_ms=1.0, per_class=12, test_per_class=4, cars=8, seed=1), small)
    asked = []
    monkeypatch.setattr(generation, "default_sim_sets", lambda on_progress=None: asked.append(1) or [small])
    monkeypatch.setenv("TINYDRIVE_DATA", str(tmp_path / "nothing-here"))
    code, out, err = run_cli(capsys, "train", "--model", "vnn1", "--seeds", "0", "--epochs", "1", "--quiet",
                             "--out", tmp_path / "run")
    assert code == 0, err
    assert "the published datasets are not in" in err and "simulated" in err and asked == [1]
    meta = json.loads((tmp_path / "run" / "run.json").read_text())
    assert [s["path"] for s in meta["data"]["sources"]] == [str(small)]
