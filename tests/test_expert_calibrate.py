"""The expert's calibration (``tinydrive expert calibrate``): what it measures, its file, and what it fixes."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest

from tinydrive.data.dataset import Split
from tinydrive.errors import ConfigError, DatasetError
from tinydrive.expert import CVA, CVAConfig
from tinydrive.expert import calibrate
from tinydrive.expert.calibrate import (
    CalibrationSettings,
    bright_border,
    expert_config,
    fit_calibration,
    load_calibration,
    write_calibration,
)
from tinydrive.expert.cva import run_streams
from tinydrive.expert.evaluate import split_accuracy, state_streams
from tinydrive.states import STATE_INDEX as S
from tinydrive.states import STATES

U = np.linspace(-1.0, 1.0, 143)
#: A camera's vignetting, known to the test: what the flat field must recover.
VIGNETTING = 1.0 - 0.25 * U ** 2 - 0.05 * U
#: A bright border at both ends (DN added), as a sensor's dead ends or the published files' constant columns.
BORDER = {1: 40.0, 2: 20.0, 3: 10.0, 139: 10.0, 140: 20.0, 141: 40.0}
WHITE_DN, FLOOR, TAPE, GREY = 100.0, 0.4, 0.04, 0.6
LEFT_LINE, RIGHT_LINE, LINE_PX = 30, 108, 3  # the edge lines' first pixels and width on Straight


def _scene(state: str, shift: int, rng: np.random.Generator, bright_floor: bool = False) -> np.ndarray:
    """Reflectance across the 143 pixels of one frame of ``state`` (the track moved by ``shift`` px)."""
    floor = 0.95 if bright_floor else FLOOR
    r = np.full(143, 1.0)
    lo, hi = LEFT_LINE + shift, RIGHT_LINE + shift
    if state in ("Straight", "StartSpeedLimit", "EndSpeedLimit", "FinishLine"):
        r[:lo], r[hi + LINE_PX:] = floor, floor
        r[lo:lo + LINE_PX], r[hi:hi + LINE_PX] = TAPE, TAPE
        mid = (lo + LINE_PX + hi) // 2
        if state == "StartSpeedLimit":
            for k in (-2, -1, 0, 1, 2):
                r[mid + 15 * k - 4: mid + 15 * k + 4] = TAPE
        elif state == "EndSpeedLimit":
            for k in (-1, 0, 1):
                r[mid + 16 * k - 4: mid + 16 * k + 4] = TAPE
        elif state == "FinishLine":  # grey stripes (another material)
            r[mid - 21: mid - 6] = GREY
            r[mid + 6: mid + 21] = GREY
    elif state == "LeftTurn":
        r[100 + shift:103 + shift], r[103 + shift:] = TAPE, FLOOR
    elif state == "RightTurn":  # a dark floor: its step down to the edge line is below the edge gate
        r[:40 + shift], r[40 + shift:43 + shift] = 0.12, TAPE
        speck = rng.integers(6, 27)  # a bright speck on the floor (a reflection)
        r[speck:speck + 3] = 0.9
    return r


def recording(frames: int = 120, noise_dn: float = 1.0, seed: int = 0, bright_floor_every: int = 4,
              border: dict[int, float] = BORDER) -> Split:
    """A labelled recording in the published layout's order, raw sensor values: every state one run of
    ``frames`` frames, the track swaying by a few pixels, a camera with :data:`VIGNETTING` and :data:`BORDER`,
    a dim white (the absolute edge gate misses the grey finish stripes), a bright floor on some Straight frames
    and bright specks beside the right turns."""
    rng = np.random.default_rng(seed)
    lines, states = [], []
    for state in STATES:
        for k in range(frames):
            shift = int(round(3 * np.sin(k / 15)))
            scene = _scene(state, shift, rng, bright_floor=state == "Straight" and k % bright_floor_every == 0)
            line = WHITE_DN * scene * VIGNETTING + rng.normal(0, noise_dn, 143)
            for col, dn in border.items():
                line[col] += dn
            line[0] = 255  # the byte that is not a pixel
            lines.append(np.clip(np.round(line), 0, 255).astype(np.uint8))
            states.append(S[state])
    n = len(lines)
    return Split(np.array(lines), np.array(states), [f"{STATES[s]}/{i}Image.jpeg" for i, s in enumerate(states)],
                 np.arange(n))


@pytest.fixture(scope="module")
def fitted():
    split = recording()
    return split, fit_calibration([("synthetic", split)], input="raw")


def test_calibrate_recovers_the_flat_field_border_and_track_width_of_simulated_lines(fitted):
    split, cal = fitted
    c = cal.config
    # the border: columns 1..3 on the left, 139..141 on the right, one column of margin
    assert (c.first_px, c.last_px) == (5, 137)
    assert bright_border(split.lines, "raw") == (5, 137)
    assert bright_border(recording(20, border={}).lines, "raw") == (1, 142)  # none: every pixel (0 is not one)
    truth = VIGNETTING[c.first_px:c.last_px + 1] / VIGNETTING[c.first_px:c.last_px + 1].mean()
    assert np.max(np.abs(np.asarray(c.flat_field) - truth)) < 0.01
    # the track between the edge lines' inner sides, within the smoothing's pixel or two
    inner = RIGHT_LINE - (LEFT_LINE + LINE_PX)
    assert abs(2 * c.half_width_px - inner) <= 2, c.half_width_px
    assert c.min_track_px == round(c.half_width_px)
    assert c.bright_floor_lines and c.stripes_inside and c.crossing_after_turns


def test_the_edge_gate_follows_the_white_surfaces_noise():
    quiet = fit_calibration([("quiet", recording(noise_dn=1.0))], input="raw").measured["white_edge_noise"]
    noisy = fit_calibration([("noisy", recording(noise_dn=4.0))], input="raw")
    ratio = noisy.measured["white_edge_noise"]["dn"] / quiet["dn"]
    assert 3.0 < ratio < 5.0, ratio  # the strongest noise edge scales with the noise
    floor = 1.5 * noisy.measured["white_edge_noise"]["relative"]
    assert noisy.config.edge_contrast >= floor  # the gate clears it
    assert all(row["edge_contrast"] >= floor for row in noisy.measured["edge_contrast_search"])


def test_calibration_improves_the_training_accuracy_of_a_recording(fitted):
    split, cal = fitted
    before = split_accuracy(split, CVAConfig(input="raw"), _crossing_gain(split, CVAConfig(input="raw")))
    after = split_accuracy(split, cal.config)
    assert before.accuracy < 0.9 and after.accuracy > 0.97, (before.accuracy, after.accuracy)
    assert cal.before[0]["accuracy"] == pytest.approx(before.accuracy)
    assert cal.after[0]["accuracy"] == pytest.approx(after.accuracy)
    for state in ("FinishLine", "Straight"):  # the grey stripes, the bright floor
        assert before.per_state()[state] < 0.9 and after.per_state()[state] > 0.95, state


def _crossing_gain(split: Split, config: CVAConfig) -> np.ndarray:
    cva = CVA(1, config)
    cva.calibrate(split.lines[split.states == S["Crossing"]])
    return cva.gain[0]


def test_calibration_improves_the_published_training_splits(published):
    from tinydrive.data import load_dataset

    for name, floor in (("Dset-2.0", 0.98), ("Dset-1.5", 0.98)):
        split = load_dataset(published / f"{name}.tar.gz").split("training")
        cal = fit_calibration([(name, split)])
        assert cal.before[0]["accuracy"] < 0.9 < floor < cal.after[0]["accuracy"], (name, cal.before, cal.after)
        assert (cal.config.first_px, cal.config.last_px) != (2, 140)  # the JPEG halo of the constant columns
        # every rule helps or is neutral there (each switched off alone)
        assert all(r["off"] <= r["on"] + 0.001 for r in cal.measured["rules"]), cal.measured["rules"]


@pytest.mark.parametrize("rule,state,lines", [
    ("bright_floor_lines", "Straight", lambda rng: _scene("Straight", 0, rng, bright_floor=True)),
    ("min_track_px", "RightTurn", lambda rng: _scene("RightTurn", 0, rng)),
    ("stripe_dark_level", "FinishLine", lambda rng: _scene("FinishLine", 0, rng)),
])
def test_each_calibrated_rule_fixes_the_frame_it_is_for(fitted, rule, state, lines):
    _split, cal = fitted
    line = np.clip(150 * lines(np.random.default_rng(1)), 0, 255).astype(np.uint8)
    off = replace(cal.config, **{rule: CVAConfig.__dataclass_fields__[rule].default})
    assert CVA(1, cal.config).analyse(line[None]).decision[0] == S[state]
    assert CVA(1, off).analyse(line[None]).decision[0] != S[state]


def test_a_calibration_file_round_trips(fitted, tmp_path):
    _split, cal = fitted
    path = write_calibration(cal, tmp_path / "car.json")
    assert load_calibration(path) == cal.config
    assert CVAConfig.from_json(cal.config.to_json()) == cal.config
    data = json.loads(path.read_text())
    assert data["format"] == "tinydrive-cva-calibration" and data["version"] == 1
    assert data["fitted_on"] == ["synthetic"] and data["measured"]["field_of_view_px"] == [5, 137]
    assert len(data["cva"]["flat_field"]) == 133
    # a bare configuration, fields left out at their defaults
    assert CVAConfig.from_json({"input": "published", "edge_contrast": 0.1}) == CVAConfig(input="published",
                                                                                         edge_contrast=0.1)


def _file(tmp_path, cva: dict | None = None, **top) -> str:
    data = {"format": "tinydrive-cva-calibration", "version": 1, "cva": {"input": "raw", **(cva or {})}, **top}
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(data))
    return str(path)


@pytest.mark.parametrize("make,message", [
    (lambda p: str(p / "none.json"), r"none\.json: no such calibration file"),
    (lambda p: (p / "x.json").write_text("{not json") and str(p / "x.json"), r"x\.json: not valid JSON"),
    (lambda p: _file(p, format="other"), r"bad\.json: field 'format' = 'other': expected 'tinydrive-cva-calibration'"),
    (lambda p: _file(p, version=7), r"bad\.json: field 'version' = 7: expected 1"),
    (lambda p: _file(p, {"edge_contrastt": 0.1}), r"bad\.json: field 'cva\.edge_contrastt' is not a CVAConfig field"),
    (lambda p: _file(p, {"min_track_px": "forty"}), r"bad\.json: field 'cva\.min_track_px' = \"forty\": expected an "
                                                    r"integer"),
    (lambda p: _file(p, {"min_track_px": True}), r"field 'cva\.min_track_px' = true: expected an integer"),
    (lambda p: _file(p, {"stripes_inside": 1}), r"field 'cva\.stripes_inside' = 1: expected true or false"),
    (lambda p: _file(p, {"narrow_px": [5, 8, 11]}), r"field 'cva\.narrow_px' = \[5, 8, 11\]: expected a list of 2"),
    (lambda p: _file(p, {"edge_contrast": 1.5}), r"bad\.json: CVAConfig\.edge_contrast = 1\.5: expected 0 <= value "
                                                 r"< 1"),
    (lambda p: _file(p, {"flat_field": [1.0, 1.0, 1.0]}), r"bad\.json: CVAConfig\.flat_field has 3 values: expected "
                                                          r"142 \(first_px\.\.last_px = 1\.\.142\)"),
    (lambda p: _file(p, {"flat_field": [0.0] * 142}), r"CVAConfig\.flat_field: expected finite values > 0"),
    (lambda p: _file(p, {"input": "jpeg"}), r"bad\.json: CVAConfig\.input = 'jpeg'"),
])
def test_a_bad_calibration_file_is_refused_naming_the_file_and_the_field(tmp_path, make, message):
    with pytest.raises(ConfigError, match=message):
        load_calibration(make(tmp_path))


def test_a_calibration_of_the_other_kind_of_lines_is_refused(fitted, tmp_path):
    _split, cal = fitted
    path = write_calibration(cal, tmp_path / "raw.json")
    assert expert_config(path, "raw") == cal.config
    assert expert_config(None, "published") == CVAConfig(input="published")
    with pytest.raises(ConfigError, match=r"raw\.json: field 'cva\.input' = 'raw': expected 'published'"):
        expert_config(path, "published")


def test_calibrating_needs_crossing_and_straight_frames():
    split = recording(20)
    with pytest.raises(DatasetError, match="no Crossing frames; the expert's calibration needs"):
        fit_calibration([("car", split.select(split.states != S["Crossing"]))], input="raw")
    with pytest.raises(DatasetError, match="no Straight frames"):
        fit_calibration([("car", split.select(split.states != S["Straight"]))], input="raw")
    with pytest.raises(DatasetError, match="no recordings"):
        fit_calibration([], input="raw")


def test_run_streams_is_the_expert_fed_frame_by_frame(fitted):
    split, cal = fitted
    rng = np.random.default_rng(0)
    streams = [split.lines[rng.choice(len(split), size=n)] for n in (50, 80, 1)]
    for config in (CVAConfig(input="raw"), cal.config):
        gain = CVA(1, config).gain[0]
        fast = run_streams(config, gain, streams)
        for lines, states in zip(streams, fast):
            cva = CVA(1, config)
            assert np.array_equal(states, [cva.update(line)[0] for line in lines])


def test_the_defaults_switch_every_calibrated_rule_off():
    c = CVAConfig()
    assert (c.edge_contrast, c.bright_floor_lines, c.min_track_px, c.stripes_inside, c.stripe_dark_level,
            c.crossing_after_turns, c.flat_field) == (0.0, False, 0, False, None, False, None)
    assert CalibrationSettings().edge_margin == 1.5


def test_the_cli_calibrates_a_recording_and_scores_with_the_file(tmp_path, capsys):
    from test_hardening import run_cli
    from tinydrive.data.writer import encode_line

    split = recording(60)
    for i, (line, state) in enumerate(zip(split.lines, split.states)):
        folder = tmp_path / "Car" / "training" / STATES[state]
        folder.mkdir(parents=True, exist_ok=True)
        (folder / f"{i}Image.jpeg").write_bytes(encode_line(line))
    out = tmp_path / "car.json"
    code, stdout, err = run_cli(capsys, "expert", "calibrate", "--data", tmp_path / "Car", "--raw", "--out", out)
    assert code == 0, err
    assert f"wrote {out}" in stdout and "Car after" in stdout and "Car before" in stdout
    code, stdout, err = run_cli(capsys, "expert", "eval", "--data", tmp_path / "Car", "--split", "training", "--raw",
                                "--calibration", out, "--json")
    assert code == 0, err
    (result,) = json.loads(stdout)
    assert result["calibration"] == str(out)
    assert result["accuracy"] == pytest.approx(json.loads(out.read_text())["training_accuracy"][0]["after"]["accuracy"])
    code, _stdout, err = run_cli(capsys, "expert", "eval", "--data", tmp_path / "Car", "--split", "training",
                                 "--calibration", out)
    assert code == 1 and "field 'cva.input' = 'raw': expected 'published'" in err


def _c_equals_python(config: CVAConfig, lines: np.ndarray, tmp_path) -> None:
    from tinydrive.targets.cva_c import build_cva_firmware, decode_cva_output
    from tinydrive.targets.qemu import run_qemu

    firmware = build_cva_firmware(CVA(1, config), tmp_path / "cva")
    states, centres = decode_cva_output(run_qemu(firmware, lines))
    ref = CVA(1, config)
    expected = [ref.update(line) for line in lines]
    assert np.array_equal(states, [s for s, _c in expected])
    assert np.array_equal(centres, [c for _s, c in expected], equal_nan=True)


RULES = ("edge_contrast", "bright_floor_lines", "min_track_px", "stripes_inside", "stripe_dark_level")


def _rules_matter(config: CVAConfig, lines: np.ndarray, rules=RULES) -> None:
    """Each calibrated rule changes the per-frame decision of some of ``lines`` (so that they test it)."""
    on = CVA(1, config).analyse(lines).decision
    for rule in rules:
        off = replace(config, **{rule: CVAConfig.__dataclass_fields__[rule].default})
        assert np.any(CVA(1, off).analyse(lines).decision != on), rule


from test_targets_cycles import needs_tools  # noqa: E402


@needs_tools
def test_the_c_twin_equals_the_python_expert_with_calibrated_rules(fitted, tmp_path):
    split, cal = fitted
    # (its light is steady: the DN gate does what the contrast gate does)
    _rules_matter(cal.config, split.lines, [r for r in RULES if r != "edge_contrast"])
    _c_equals_python(cal.config, split.lines, tmp_path)


@needs_tools
def test_the_c_twin_equals_the_python_expert_calibrated_on_a_published_training_split(published, tmp_path):
    from tinydrive.data import load_dataset

    split = load_dataset(published / "Dset-2.0.tar.gz").split("training")
    config = fit_calibration([("Dset-2.0", split)]).config
    lines = split.lines[np.concatenate([rows[::4] for rows in state_streams(split)])]
    _rules_matter(config, lines)
    _c_equals_python(config, lines, tmp_path)


@pytest.mark.slow
def test_calibrating_on_a_simulated_cars_own_recording_keeps_its_accuracy():
    """A team's car in the simulator: 4000 frames of the expert driving (Cam-CVA, auto-exposure) and 200 of the
    white target, labelled by the map. The calibration leaves out what the recording does not support."""
    from tinydrive.car.drive import DriveConfig, ExpertDrive
    from tinydrive.sim.camera import SceneRanges
    from tinydrive.sim.world import VectorWorld, WorldConfig

    drive = ExpertDrive(VectorWorld(1, WorldConfig().with_scene(SceneRanges.nominal()), seed=11), DriveConfig())
    step = drive.reset()
    lines, states = list(drive.world.calibration_lines(200)[:, 0]), [S["Crossing"]] * 200
    for _ in range(4000):
        lines.append(step.frame.expert[0])
        states.append(int(step.frame.truth[0]))
        step = drive.step()
    frames = np.arange(len(lines))
    split = Split(np.array(lines), np.array(states), [f"{i}Image.jpeg" for i in frames], frames)
    cal = fit_calibration([("simulated car", split)], input="raw")
    assert cal.after[0]["accuracy"] >= cal.before[0]["accuracy"] - 0.005, (cal.before, cal.after)
    assert (cal.config.first_px, cal.config.last_px) == (1, 142)  # a raw camera: no bright border
    assert [r["rule"] for r in cal.measured["rules"]] == list(calibrate.RULES)


def test_a_recording_of_the_other_kind_of_lines_than_asked_is_warned_of_by_name():
    """Raw lines fitted as published ones (without --raw), or the reverse, give a poor calibration: named."""
    from tinydrive.data.lut import apply_published_lut
    from tinydrive.expert.calibrate import lines_kind_warning

    rng = np.random.default_rng(0)
    raw = np.full((50, 143), 20, np.uint8)
    raw[:, 30:110] = rng.uniform(60, 200, (50, 1)) * np.linspace(0.7, 1.0, 80)  # the track's white spans the knee
    split = Split(raw, np.zeros(50, np.int64), [f"{i}Image.jpeg" for i in range(50)], np.arange(50))
    through = Split(apply_published_lut(raw), split.states, split.files, split.frames)
    assert lines_kind_warning([("MYCAR", split)], "raw") is None
    assert lines_kind_warning([("MYCAR", through)], "published") is None
    assert "MYCAR: its lines look raw" in lines_kind_warning([("MYCAR", split)], "published")
    assert "MYCAR: its lines look passed through the published table" in \
        lines_kind_warning([("MYCAR", through)], "raw")
