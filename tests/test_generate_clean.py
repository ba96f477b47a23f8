"""Generated sets hold no repeated row, no test row from training and no degenerate line, and say what they dropped.

The judge is ``tinydrive data audit`` (what users see), on the rows as the reader reads them back.
"""

from __future__ import annotations

import json
import re
from dataclasses import replace
from types import SimpleNamespace

import numpy as np
import pytest
from typer.testing import CliRunner

import tinydrive.car.generate as record
from tinydrive.cli import app
from tinydrive.data import load_dataset
from tinydrive.data.audit import audit
from tinydrive.data.lut import apply_published_lut
from tinydrive.data.reader import decode_line
from tinydrive.data.writer import encode_line
from tinydrive.errors import SimError
from tinydrive.car.generate import GenerateConfig, generate
from tinydrive.states import NUM_STATES, STATES

#: At 2.0 ms the white clips: before the fix this set held 3 training rows and 6 test rows repeating a
#: saturated line (with 16 cars: 19 and 6, and 7 test rows that were also training rows).
SATURATING = GenerateConfig(exposure_ms=2.0, per_class=20, test_per_class=8, cars=32, seed=5)


def _stored(raw: np.ndarray) -> np.ndarray:
    """The row the reader reads back from a raw line written by the generator (table, then JPEG)."""
    return decode_line(encode_line(apply_published_lut(raw[None])[0]))


def _span(lines: np.ndarray) -> np.ndarray:
    pixels = lines[:, 2:142].astype(int)  # columns 0, 1 and 142 are held at 255 by the published table
    return pixels.max(axis=1) - pixels.min(axis=1)


def _assert_clean(out) -> None:
    (report,) = audit([out]).datasets
    assert [d["rows"] for d in report.duplicates_within] == [0, 0], report.duplicates_within
    assert [(d["a"], d["b"], d["rows"]) for d in report.duplicates_across] == [("training", "test", 0)]


def test_a_saturating_set_holds_no_repeated_row_no_test_row_from_training_and_full_quotas(tmp_path):
    out = tmp_path / "Dset-2.0"
    summary = generate(SATURATING, out)
    _assert_clean(out)
    ds = load_dataset(out)
    assert ds.split("training").counts() == {s: 20 for s in STATES}  # dropped frames did not fill a quota
    assert ds.split("test").counts() == {s: 8 for s in STATES}
    for split in ("training", "test"):  # no line without contrast or light kept
        lines = ds.split(split).lines
        assert _span(lines).min() > record.FLAT_SPAN_DN and lines[:, 2:142].max(axis=1).min() > record.BLACK_MAX_DN
    meta = json.loads((out / "generate.json").read_text())
    assert meta["dropped"] == summary["dropped"]
    for split in ("training", "test"):  # the saturated crossings were dropped, and counted
        assert meta["dropped"][split]["flat"].get("Crossing", 0) > 0
    assert set(meta["dropped"]["why"]) == {"black", "flat", "repeat", "in_training"}


def test_a_set_with_dropped_frames_is_byte_identical_for_the_same_seed(tmp_path):
    def digest(root):
        return {p.relative_to(root).as_posix(): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}

    first = generate(SATURATING, tmp_path / "a" / "Dset-2.0")
    generate(SATURATING, tmp_path / "b" / "Dset-2.0")
    assert sum(first["dropped"]["training"]["flat"].values()) > 0  # the drops happened, and happened alike
    assert digest(tmp_path / "a" / "Dset-2.0") == digest(tmp_path / "b" / "Dset-2.0")


def test_repeats_are_judged_on_the_stored_rows_even_with_the_contrast_rule_off(tmp_path, monkeypatch):
    # keep saturated lines: only repeats are dropped (raising=False: on code without the rules, the audit judges)
    monkeypatch.setattr(record, "FLAT_SPAN_DN", -1, raising=False)
    monkeypatch.setattr(record, "BLACK_MAX_DN", -1, raising=False)
    out = tmp_path / "Dset-2.0"
    summary = generate(SATURATING, out)
    _assert_clean(out)
    assert load_dataset(out).split("training").counts() == {s: 20 for s in STATES}
    assert summary["dropped"]["training"]["repeat"].get("Crossing", 0) > 0
    assert summary["dropped"]["training"]["flat"] == summary["dropped"]["training"]["black"] == {}


class _ScriptedDrive:
    """A fleet of seven cars, car i always in state i, showing the raw lines a script gives per step."""

    def __init__(self, script):
        self.script, self.t = script, 0

    def _step(self):
        lines = self.script(self.t)
        n = len(lines)
        frame = SimpleNamespace(student=lines, truth=np.arange(n), time_s=0.005 * self.t,
                                student_exposure_ms=np.full(n, 2.0, np.float32),
                                expert_exposure_ms=np.full(n, 2.0, np.float32),
                                light_dn_per_ms=np.full(n, 100.0, np.float32))
        return SimpleNamespace(frame=frame, expert_state=np.arange(n))

    def reset(self):
        self.t = 0
        return self._step()

    def step(self):
        self.t += 1
        return self._step()


def _contrasty(k: int, t: int) -> np.ndarray:
    """A raw line with track white, two dark edge lines and a block whose level tells car and step apart."""
    line = np.full(143, 140, np.uint8)
    line[20:24] = line[118:122] = 10
    line[60:70] = 10 + 2 * k + 14 * t
    return line


def test_the_generator_drops_exactly_the_frames_it_counts_and_fills_every_quota(tmp_path, monkeypatch):
    x = _contrasty(0, 0)
    x_rounded = x.copy()
    x_rounded[40] += 1  # one pixel 1 DN up: a different raw line the JPEG rounds to the same stored row
    assert not np.array_equal(x, x_rounded) and np.array_equal(_stored(x), _stored(x_rounded))
    saturated = np.full(143, 200, np.uint8)  # raw 200: 255 after the table
    black = (2 + np.arange(143) // 8 % 2 * 11).astype(np.uint8)  # 2 and 13 DN: too much span to be flat, no light

    def training(t):  # Crossing (car 0): saturated, x, x again after the JPEG, then a new line
        lines = np.stack([_contrasty(k, t) for k in range(NUM_STATES)])
        lines[0] = [saturated, x, x_rounded, _contrasty(0, 5)][min(t, 3)]
        if t == 0:  # LeftTurn (car 3) first sees black: the offset and a little noise, no light
            lines[3] = black
        return lines

    def test(t):  # Crossing first shows a training row, then new ones; the others differ from training
        lines = np.stack([_contrasty(k, t + 7) for k in range(NUM_STATES)])
        lines[0] = [x_rounded, _contrasty(0, 8), _contrasty(0, 9)][min(t, 2)]
        return lines

    scripts = iter([training, test])
    monkeypatch.setattr(record, "VectorWorld", lambda cars, world, seed: None)
    monkeypatch.setattr(record, "ExpertDrive", lambda world, drive: _ScriptedDrive(next(scripts)))
    out = tmp_path / "set"
    summary = generate(GenerateConfig(exposure_ms=2.0, per_class=2, test_per_class=2, cars=NUM_STATES, stride=1), out)
    _assert_clean(out)
    ds = load_dataset(out)
    assert ds.split("training").counts() == ds.split("test").counts() == {s: 2 for s in STATES}
    crossing = ds.split("training").lines[ds.split("training").states == 0]
    assert {r.tobytes() for r in crossing} == {_stored(x).tobytes(), _stored(_contrasty(0, 5)).tobytes()}
    assert summary["dropped"]["training"] == {"black": {"LeftTurn": 1}, "flat": {"Crossing": 1},
                                              "repeat": {"Crossing": 1}}
    assert summary["dropped"]["test"] == {"black": {}, "flat": {}, "repeat": {}, "in_training": {"Crossing": 1}}


def test_an_exposure_that_leaves_no_contrast_is_refused_naming_the_dropped_frames(tmp_path):
    dark = replace(SATURATING, exposure_ms=0.01, max_steps=40)  # black: the offset and read noise only
    with pytest.raises(SimError) as error:
        generate(dark, tmp_path / "out")
    text = str(error.value)
    assert "short of their quota" in text and "0.01 ms" in text
    assert all(f"{s} 0/20" in text for s in STATES)  # not one frame kept: every one was black
    assert re.search(r"frames dropped: \d+ black\)", text)
    assert not (tmp_path / "out").exists() and not (tmp_path / ".out.partial").exists()


def test_cli_generate_says_what_it_dropped(tmp_path):
    out = tmp_path / "Dset-2.0"
    result = CliRunner().invoke(app, ["sim", "generate", "--exposure-ms", "2.0", "--per-class", "10",
                                      "--test-per-class", "0", "--cars", "32", "--seed", "5", "--out", str(out),
                                      "-q"])
    assert result.exit_code == 0, result.output
    dropped = json.loads((out / "generate.json").read_text())["dropped"]
    n = sum(dropped["training"]["flat"].values())
    assert n > 0 and f"training 0 black, {n} flat, 0 repeat" in result.output
