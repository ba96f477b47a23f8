"""The package's boxes follow the data flow: each imports only boxes upstream of it."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import tinydrive

PACKAGE = Path(tinydrive.__file__).parent
#: The shared helpers every box may use.
CORE = {"errors", "states", "paths", "storage", "validate", "progress", "native"}
#: The boxes in data-flow order; a box may import the boxes before it (sim and expert are siblings:
#: the expert classifies lines from any camera, the real one included, so it knows nothing of the world).
ORDER = ["data", "sim", "expert", "nets", "train", "quant", "deploy", "car", "loop", "targets", "report", "jobs", "cli"]
SIBLINGS = {("expert", "sim")}


def _imports(path: Path) -> set[str]:
    boxes = set()
    for node in ast.walk(ast.parse(path.read_text())):
        names = []
        if isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("tinydrive."):
            names = [node.module]
        elif isinstance(node, ast.Import):
            names = [alias.name for alias in node.names if alias.name.startswith("tinydrive.")]
        boxes.update(name.split(".")[1] for name in names)
    return boxes


def test_every_box_imports_only_boxes_upstream_of_it():
    wrong = []
    for path in PACKAGE.rglob("*.py"):
        parts = path.relative_to(PACKAGE).parts
        box = parts[0] if len(parts) > 1 else parts[0][:-3]
        if box in CORE or box == "__init__":
            continue
        allowed = CORE | set(ORDER[:ORDER.index(box) + 1])
        for used in _imports(path) - allowed:
            wrong.append(f"{path.relative_to(PACKAGE)} imports {used}")
        for a, b in SIBLINGS:
            if box == a and b in _imports(path):
                wrong.append(f"{path.relative_to(PACKAGE)} imports its sibling {b}")
    assert not wrong, wrong


def test_importing_the_expert_loads_nothing_of_the_simulator():
    code = ("import tinydrive.expert, tinydrive.expert.evaluate, sys; "
            "print([m for m in sys.modules if m.startswith('tinydrive.sim')])")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"


def test_import_tinydrive_registers_the_gym_environment():
    code = ("import tinydrive, gymnasium as gym\n"
            "from gymnasium.utils.env_checker import check_env\n"
            "env = gym.make('tinydrive/Track-v0')\n"
            "check_env(env.unwrapped, skip_render_check=True)\n"
            "obs, info = env.reset(seed=3)\n"
            "print(obs.shape, env.action_space.n)\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.split() == ["(143,)", str(tinydrive.NUM_STATES)]
