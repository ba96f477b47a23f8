"""The CLI is a thin package: one module per command group, each command a parse, a library call and a print."""

from __future__ import annotations

import ast
from pathlib import Path

import tinydrive.cli

CLI = Path(tinydrive.cli.__file__).parent
MAX_MODULE_LINES = 200
MAX_COMMAND_BODY_LINES = 25


def _commands(tree: ast.Module) -> list[ast.FunctionDef]:
    """The module's command functions: decorated by ``app.command``/``app.callback`` or listed in COMMANDS."""
    listed = set()
    for node in tree.body:
        if isinstance(node, ast.Assign) and any(isinstance(t, ast.Name) and t.id == "COMMANDS" for t in node.targets):
            listed = {v.id for v in node.value.values if isinstance(v, ast.Name)}
    found = []
    for node in tree.body:
        if not isinstance(node, ast.FunctionDef):
            continue
        decorated = any(isinstance(d, ast.Call) and isinstance(d.func, ast.Attribute)
                        and d.func.attr in ("command", "callback") for d in node.decorator_list)
        if decorated or node.name in listed:
            found.append(node)
    return found


def command_body_lines(function: ast.FunctionDef, source: list[str]) -> int:
    """Lines of a command's body after its docstring, blank lines not counted."""
    body = function.body[1:] if isinstance(function.body[0], ast.Expr) and isinstance(
        getattr(function.body[0], "value", None), ast.Constant) else function.body
    lines = source[body[0].lineno - 1:function.end_lineno]
    return sum(1 for line in lines if line.strip())


def test_no_cli_module_is_over_200_lines():
    long = {p.name: n for p in CLI.glob("*.py") if (n := len(p.read_text().splitlines())) > MAX_MODULE_LINES}
    assert not long, long


def test_no_command_body_is_over_25_lines():
    bodies = {}
    for path in CLI.glob("*.py"):
        source = path.read_text()
        for function in _commands(ast.parse(source)):
            bodies[f"{path.name}:{function.name}"] = command_body_lines(function, source.splitlines())
    assert len(bodies) >= 26, sorted(bodies)  # every command was found
    long = {name: n for name, n in bodies.items() if n > MAX_COMMAND_BODY_LINES}
    assert not long, long


import pytest  # noqa: E402

from test_hardening import run_cli  # noqa: E402


@pytest.mark.parametrize("argv,new", [
    (["train", "--backend", "torch"], "--engine"),
    (["loop", "--out", "RUN", "--schedule", "s.yaml"], "--schedule-file"),
    (["loop", "replay", "--data", "SETS", "--out", "R"], "--sets"),
    (["reproduce", "--data", "SETS"], "--sets"),
    (["sweep", "--data", "SETS", "--out", "S"], "--sets"),
    (["loop", "--resume", "RUN"], "--out RUN --resume"),
])
def test_an_old_spelling_that_meant_another_thing_is_refused_naming_the_new_option(capsys, tmp_path, monkeypatch,
                                                                                   argv, new):
    monkeypatch.chdir(tmp_path)
    code, _out, err = run_cli(capsys, *argv)
    assert code == 2, err
    assert len(err.strip().splitlines()) == 1 and err.startswith("error:") and new in err, err
    assert not any(tmp_path.iterdir())


def test_resume_refuses_the_options_a_stored_run_fixes_by_name(capsys, tmp_path):
    (tmp_path / "run").mkdir()
    (tmp_path / "run" / "run.json").write_text("{}")
    code, _out, err = run_cli(capsys, "train", "--out", tmp_path / "run", "--resume", "--model", "vnn1",
                              "--epochs", "3")
    assert code == 1 and "drop --model, --epochs" in err, err
    code, _out, err = run_cli(capsys, "loop", "--out", tmp_path / "run", "--resume", "--cars", "8", "--seeds", "1")
    assert code == 1 and "drop --seeds, --cars" in err, err
