"""Files a user or another program wrote are checked when they are read (issue 19, points 6 and 8).

A loop schedule is refused field by field before anything is generated; YAML aliases that would expand a
schedule or a circuit past a bound are refused before they are expanded; a loop.json of the wrong shape is
one RunError naming the file and field for every reader; a safetensors header nested 100,000 deep is one
ModelError naming the file. CLI cases go through ``tinydrive.cli.main`` (see tests/test_hardening.py).
"""

from __future__ import annotations

import json
import time

import numpy as np
import pytest
from safetensors.numpy import save_file

from test_hardening import one_line_error, run_cli
from tinydrive.errors import ConfigError, ModelError, RunError, TrackError
from tinydrive.loop.imitation import LOOP_FORMAT, ImitationLoop, LoopConfig, read_manifest
from tinydrive.loop.schedule import load_schedule


@pytest.fixture
def no_loop_runs(monkeypatch):
    """Make any loop that gets as far as running fail at once (nothing generated, no minutes spent)."""

    def started(self):
        raise AssertionError("the loop started working")

    monkeypatch.setattr(ImitationLoop, "run", started)


# ---------------------------------------------------------------------------------------------------------
# point 6: schedules


@pytest.mark.parametrize("name,text,needles", [
    ("inf.yaml", "points:\n  - {name: i, kind: initial}\n  - {name: c, kind: collect, target: .inf}\n",
     ["points[1]", "'target' = inf", "finite"]),
    ("huge.json", '{"initial_per_class": 1e400}', ["initial_per_class = inf", "an integer from 1 to 100,000"]),
    ("fast.yaml", "deployment: {speed_m_s: fast}\n", ["deployment", "'speed_m_s' = 'fast'", "a finite number"]),
    ("billion.yaml", "points:\n  - {name: i, kind: initial}\n  - {name: c, kind: collect, target: 1.0e9}\n",
     ["points[1]", "target = 1000000000.0", "at most 10"]),
], ids=["target-inf", "initial-per-class-1e400", "speed-fast", "target-1e9"])
def test_a_bad_schedule_is_refused_by_the_cli_naming_file_and_field_before_any_work(tmp_path, capsys, no_loop_runs,
                                                                                      name, text, needles):
    """target .inf, initial_per_class 1e400, speed_m_s "fast" and target 1.0e9 are one line each, before the loop
    starts (no set generated, nothing written)."""
    schedule = tmp_path / name
    schedule.write_text(text)
    code, _, err = run_cli(capsys, "loop", "--out", tmp_path / "run", "--schedule-file", schedule, "-q")
    one_line_error(code, err, str(schedule), *needles)
    assert not (tmp_path / "run").exists()


@pytest.mark.parametrize("data,needle", [
    ({"initial_exposure_ms": float("nan")}, "'initial_exposure_ms' = nan: expected a finite number"),
    ({"initial_exposure_ms": 500}, "initial_exposure_ms: WorldConfig.student_exposure_ms = 500.0"),
    ({"initial_per_class": 100_001}, "initial_per_class = 100001: expected an integer from 1 to 100,000"),
    ({"initial_per_class": 2.5}, "initial_per_class = 2.5: expected an integer"),
    ({"deployment": {"light_dn_per_ms": "bright"}}, "deployment: field 'light_dn_per_ms' = 'bright': expected [low"),
    ({"deployment": {"shadow_depth": [float("nan"), 0.5]}}, "deployment: field 'shadow_depth' = [nan, 0.5]"),
    ({"deployment": {"light_step_per_frame": "often"}}, "field 'light_step_per_frame' = 'often': expected a finite"),
    ({"deployment": {"speed_m_s": True}}, "field 'speed_m_s' = True: expected a finite number"),
    ({"deployment": {"speed_m_s": 1e9}}, "VehicleConfig.speed_m_s = 1000000000.0: expected at most 5 m/s"),
    ({"deployment": {"circuit": 5}}, "deployment: field 'circuit' = 5: expected a string"),
    ({"points": [{"name": ["x"], "kind": "initial"}]}, "points[0]: field 'name' = ['x']: expected a string"),
    ({"points": [{"name": "i", "kind": "initial", "target": 0.5}]}, "kind initial collects nothing"),
    ({"points": [{"name": "i", "kind": "initial"}, {"name": "c", "kind": "collect", "target": 0.5,
                                                    "environment": {"speed_m_s": "fast"}}]},
     "points[1].environment: field 'speed_m_s' = 'fast'"),
    ({"points": [{"name": f"p{i}", "kind": "initial"} for i in range(101)]}, "101 points: expected at most 100"),
], ids=["exposure-nan", "exposure-500", "per-class-100001", "per-class-2.5", "light-bright", "shadow-nan",
        "light-step-often", "speed-true", "speed-1e9", "circuit-5", "name-list", "target-on-initial",
        "point-environment", "101-points"])
def test_every_schedule_field_is_checked_for_type_finiteness_and_bounds(tmp_path, data, needle):
    """Each field of a schedule file: its type, a finite value, and the bound of what the product can do."""
    path = tmp_path / "s.json"
    path.write_text(json.dumps(data))
    with pytest.raises(ConfigError) as info:
        load_schedule(path)
    message = str(info.value)
    assert message.startswith(f"{path}: ") and needle in message and "\n" not in message


def test_the_schedule_bounds_are_what_the_product_runs(tmp_path):
    """The largest initial set is `sim generate --per-class`'s, the largest target ten initial sets: both accepted."""
    from tinydrive.car.generate import MAX_PER_CLASS
    from tinydrive.loop.schedule import MAX_COLLECT_TARGET

    path = tmp_path / "edge.json"
    path.write_text(json.dumps({"initial_per_class": MAX_PER_CLASS, "points": [
        {"name": "i", "kind": "initial"}, {"name": "all", "kind": "collect", "target": MAX_COLLECT_TARGET}]}))
    schedule = load_schedule(path)
    assert schedule.initial_per_class == MAX_PER_CLASS and schedule.points[-1].target == MAX_COLLECT_TARGET


def _alias_bomb(levels: int = 9) -> str:
    """Nine nested anchors of nine aliases each: under 1 KB that stands for 9^9 values."""
    lines = ['a: &a ["lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol"]']
    names = "abcdefghijklmnopqrstuvwxyz"
    for previous, name in zip(names, names[1:levels]):
        lines.append(f"{name}: &{name} [" + ", ".join([f"*{previous}"] * 9) + "]")
    return "\n".join(lines) + "\n"


@pytest.fixture
def never_constructed(monkeypatch):
    """Fail if any YAML document gets as far as being built into Python objects."""
    import yaml.constructor

    def built(self, node):
        raise AssertionError("the document was built into objects")

    monkeypatch.setattr(yaml.constructor.BaseConstructor, "construct_document", built)


@pytest.mark.parametrize("reader", ["schedule", "circuit"])
def test_a_yaml_alias_bomb_is_refused_before_it_is_built_or_expanded(tmp_path, capsys, no_loop_runs,
                                                                    never_constructed, reader):
    """Under 1 KB of nested aliases in a schedule or a circuit: one line, refused while the text is read (before
    anything is built from it, so nothing is expanded), in well under the 5 s allowed."""
    path = tmp_path / "bomb.yaml"
    text = _alias_bomb()
    if reader == "schedule":
        text = text.replace("i: &i", "deployment:\n  light_dn_per_ms: &i")
        argv = ["loop", "--out", tmp_path / "run", "--schedule-file", path, "-q"]
    else:
        text = text.replace("i: &i", "pieces: &i")
        argv = ["sim", "check", path]
    path.write_text(text)
    assert len(text) < 1000
    start = time.perf_counter()
    code, _, err = run_cli(capsys, *argv)
    one_line_error(code, err, str(path), "aliases (*name) expand", "expected at most 1,000,000")
    assert time.perf_counter() - start < 5
    assert not (tmp_path / "run").exists()


def test_yaml_anchors_within_the_bound_still_work(tmp_path):
    """Refusing bombs keeps YAML's anchors: two phases may share one environment."""
    path = tmp_path / "shared.yaml"
    path.write_text("points:\n  - {name: i, kind: initial}\n"
                    "  - {name: a, kind: collect, target: 0.25, environment: &bright {light_dn_per_ms: [150, 400]}}\n"
                    "  - {name: b, kind: collect, target: 0.5, environment: *bright}\n")
    points = load_schedule(path).points
    assert points[1].environment == points[2].environment and points[2].environment.light_dn_per_ms == (150, 400)


@pytest.mark.parametrize("text,needle", [
    ("points: &p [*p]\n", f"alias *p inside its own anchor (line 1, column {'points: &p [*p]'.index('*p') + 1})"),
    ("deployment: {speed_m_s: 1.2}\ndeployment: {speed_m_s: 4}\n", "gives the key 'deployment' twice"),
    ("points: " + "[" * 100_000 + "]" * 100_000 + "\n", "nested deeper than 64 levels"),
], ids=["recursive-alias", "key-twice", "nested-100000"])
def test_recursive_duplicate_and_deeply_nested_yaml_are_refused_naming_the_line(tmp_path, text, needle):
    """A recursive alias, a key given twice (PyYAML would keep the last silently), a list nested 100,000 deep."""
    path = tmp_path / "odd.yaml"
    path.write_text(text)
    with pytest.raises(ConfigError) as info:
        load_schedule(path)
    assert str(info.value).startswith(f"{path}: YAML ") and needle in str(info.value)


def test_a_circuit_nested_100000_deep_is_one_line(tmp_path, capsys):
    """PyYAML recurses once per level: a circuit file of 100,000 brackets was a RecursionError."""
    path = tmp_path / "deep.yaml"
    path.write_text("[" * 100_000 + "]" * 100_000 + "\n")
    code, _, err = run_cli(capsys, "sim", "check", path)
    one_line_error(code, err, str(path), "nested deeper than 64 levels")
    with pytest.raises(TrackError, match="nested deeper than 64"):
        from tinydrive.sim.track import load_circuit

        load_circuit(path)


def test_a_schedule_file_larger_than_the_bound_is_refused_by_its_size(tmp_path, capsys, no_loop_runs):
    """A schedule of 1 MB (of comments: valid YAML) is refused by its size before PyYAML reads it (seconds per
    100 KB); the bound is MAX_SCHEDULE_FILE_BYTES."""
    path = tmp_path / "padded.yaml"
    path.write_text(("# " + "x" * 998 + "\n") * 1024 + "points: [{name: i, kind: initial}]\n")
    code, _, err = run_cli(capsys, "loop", "--out", tmp_path / "run", "--schedule-file", path, "-q")
    one_line_error(code, err, str(path), f"{path.stat().st_size:,} bytes; a schedule is at most")


# ---------------------------------------------------------------------------------------------------------
# point 8: loop.json and safetensors headers


def _manifest() -> dict:
    """A loop.json as ImitationLoop writes it: one network, one seed, one complete point (the schedule is short:
    a full one, checked at every read, builds both circuits; tests/test_loop.py reads real manifests)."""
    cell = {"mean": 0.9, "std": 0.01, "per_seed": [0.9]}
    point = {"name": "initial", "kind": "initial", "folder": "points/00-initial", "status": "complete",
             "seconds": {"train": 1.0, "quantize": 0.1, "evaluate": 0.5}, "visited": 0, "kept": 0,
             "training_rows": 70, "discovery_rate": None,
             "accuracy": {test: {"vnn1": {"float": cell, "int8": cell}} for test in ("deployment", "sim-1.0",
                                                                                       "sim-2.0")}}
    return {"format": LOOP_FORMAT, "tinydrive_version": "test",
            "config": LoopConfig(models=("vnn1",), deployed="vnn1", seeds=(0,)).to_json(),
            "schedule": {"initial_per_class": 30, "points": [{"name": "initial", "kind": "initial"}]}, "data": [],
            "points": [point], "expert": {"deployment": 0.97}}


def _point(**change) -> dict:
    return {**_manifest(), "points": [_manifest()["points"][0] | change]}


def _cell(**change) -> dict:
    point = _manifest()["points"][0]
    point["accuracy"]["deployment"]["vnn1"]["int8"] = change
    return {**_manifest(), "points": [point]}


def _config(**change) -> dict:
    manifest = _manifest()
    return {**manifest, "config": manifest["config"] | change}


BAD_MANIFESTS = [
    ("points-abc", {**_manifest(), "points": "abc"}, "field 'points' = 'abc': expected a list"),
    ("accuracy-high", _point(accuracy="high"), "field 'points[0].accuracy' is str"),
    ("mean-high", _cell(mean="high", std=0.0, per_seed=[0.9]),
     "field 'points[0].accuracy.deployment.vnn1.int8.mean' = 'high'"),
    ("per-seed-empty", _cell(mean=0.9, std=0.0, per_seed=[]),
     "field 'points[0].accuracy.deployment.vnn1.int8.per_seed' = []"),
    ("model-missing", _point(accuracy={"deployment": {}}), "missing field 'points[0].accuracy.deployment.vnn1'"),
    ("seconds-long", _point(seconds={"train": "long"}), "field 'points[0].seconds.train' = 'long'"),
    ("visited-negative", _point(visited=-1), "field 'points[0].visited' = -1"),
    ("folder-outside", _point(folder="../../elsewhere"),
     "field 'points[0].folder' = '../../elsewhere': expected a folder inside"),
    ("name-missing", {**_manifest(), "points": [{"kind": "initial"}]}, "missing field 'points[0].name'"),
    ("point-int", {**_manifest(), "points": [7]}, "field 'points[0]' is int"),
    ("config-models", _config(models="abc"), "field 'config.models' = 'abc': expected a list of names"),
    ("config-dagger-beta", _config(dagger_beta="high"), "field 'config.dagger_beta' = 'high'"),
    ("config-cars", _config(cars=10 ** 9),
     "field 'config': cars = 1000000000: expected an integer from 1 to 4,096"),
    ("expert-x", {**_manifest(), "expert": {"deployment": "x"}}, "field 'expert.deployment' = 'x'"),
    ("data-int", {**_manifest(), "data": [1]}, "field 'data' = [1]: expected a list of dataset paths"),
    ("schedule-target", {**_manifest(), "schedule": {"points": [{"name": "i", "kind": "initial"},
                                                                {"name": "c", "kind": "collect", "target": 1e9}]}},
     "schedule: points[1]: point 'c': target = 1000000000.0"),
    ("nested-100000", '{"format": "tinydrive-loop/1", "points": ' + "[" * 100_000 + "]" * 100_000 + "}",
     "JSON nested 100,001 levels deep: expected at most 64"),
]


def test_the_manifest_these_cases_spoil_is_one_every_reader_accepts(tmp_path, capsys):
    run = tmp_path / "run"
    run.mkdir()
    (run / "loop.json").write_text(json.dumps(_manifest()))
    code, out, err = run_cli(capsys, "loop", "report", run, "--json")
    assert code == 0, err
    assert json.loads(out)["points"][0]["accuracy"]["deployment"]["vnn1"]["int8"]["mean"] == 0.9
    code, out, err = run_cli(capsys, "loop", "report", run)
    assert code == 0 and (run / "report.md").is_file(), err


@pytest.mark.parametrize("content,needle", [case[1:] for case in BAD_MANIFESTS], ids=[c[0] for c in BAD_MANIFESTS])
def test_a_loop_json_of_the_wrong_shape_is_one_line_for_every_reader(tmp_path, capsys, no_loop_runs, content,
                                                                      needle):
    """`points: "abc"`, `accuracy: "high"` and friends: loop report (both forms), loop export and loop --resume
    each say one line naming loop.json and the field; nothing is written."""
    run = tmp_path / "run"
    run.mkdir()
    (run / "loop.json").write_text(content if isinstance(content, str) else json.dumps(content))
    for argv in (["loop", "report", run], ["loop", "report", run, "--json"],
                 ["loop", "export", run, "--out", tmp_path / "set"], ["loop", "--out", run, "--resume", "-q"]):
        code, _, err = run_cli(capsys, *argv)
        one_line_error(code, err, str(run / "loop.json"), needle)
    assert sorted(p.name for p in run.iterdir()) == ["loop.json"] and not (tmp_path / "set").exists()
    with pytest.raises(RunError):
        read_manifest(run)


@pytest.mark.parametrize("header", [b"[" * 100_000 + b"]" * 100_000, b'{"a":' * 100_000 + b"1" + b"}" * 100_000],
                         ids=["arrays", "objects"])
def test_a_safetensors_header_nested_100000_deep_is_a_one_line_model_error(tmp_path, capsys, header):
    """The header is refused by its depth before JSON is parsed (it was a RecursionError)."""
    from tinydrive.storage import read_safetensors

    path = tmp_path / "deep.int8.safetensors"
    path.write_bytes(len(header).to_bytes(8, "little") + header)
    code, _, err = run_cli(capsys, "export", path, "--out", tmp_path / "c")
    one_line_error(code, err, str(path), "nested 100,000 levels deep: expected at most 64")
    with pytest.raises(ModelError, match="nested 100,000 levels deep"):
        read_safetensors(path, ModelError)
    assert not (tmp_path / "c").exists()


def test_a_safetensors_header_larger_than_the_bound_is_refused_by_its_size(tmp_path):
    """tinydrive's headers are a few KB: one of 2 MB (a valid file, all metadata) is refused before it is parsed,
    one of a few bytes is read."""
    from tinydrive.storage import read_safetensors

    path = tmp_path / "big.safetensors"
    save_file({"w": np.zeros(3, np.float32)}, str(path), metadata={"note": "x" * (2 << 20)})
    size = int.from_bytes(path.read_bytes()[:8], "little")
    with pytest.raises(ModelError, match=f"a header of {size:,} bytes; expected at most") as info:
        read_safetensors(path, ModelError)
    assert str(info.value).startswith(str(path))
    small = tmp_path / "small.safetensors"
    save_file({"w": np.zeros(3, np.float32)}, str(small), metadata={"note": "fits"})
    tensors, metadata = read_safetensors(small, ModelError)
    assert metadata == {"note": "fits"} and tensors["w"].shape == (3,)


@pytest.mark.parametrize("text, depth", [
    ('{"a": [1, {"b": "x[{"}]}', 3),       # brackets inside strings do not count
    ('"[[["', 0),
    ('[["a\\\\"], "\\"["]', 2),           # an escaped backslash ends its string; an escaped quote does not
    ('{"k": "\\\\\\"[[["}', 1),
    ("", 0), ("5", 0), ("{}", 1),
    ("[" * 1000 + "]" * 1000, 1000),
])
def test_json_nesting_counts_the_brackets_outside_strings(text, depth):
    from tinydrive.validate import json_nesting

    assert json_nesting(text) == depth
    if depth <= 64 and text:
        import json

        json.loads(text)  # each case is valid JSON of that depth


def test_a_megabyte_of_unterminated_strings_is_measured_in_one_pass(tmp_path):
    """The depth check itself must not be the CPU burn: '"\\"' repeated (every quote opens a string that never
    ends) took an hour per megabyte with a regular expression; one linear pass takes milliseconds."""
    from tinydrive.storage import read_safetensors

    header = b'"\\"' * 340_000  # 1,020,000 bytes, under the 1 MB header bound
    path = tmp_path / "quotes.safetensors"
    path.write_bytes(len(header).to_bytes(8, "little") + header)
    start = time.perf_counter()
    with pytest.raises(ModelError, match="not valid JSON"):
        read_safetensors(path, ModelError)
    assert time.perf_counter() - start < 5
