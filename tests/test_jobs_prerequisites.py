"""A job checks what all its stages need before the first one; CMSIS-NN is optional and its rows are skipped."""

from __future__ import annotations

import json
import os
import shutil
import sys
import time

import pytest

from tinydrive.jobs.prerequisites import check_demo


def _path_without(tmp_path, *tools: str) -> str:
    """A PATH holding every tool of this one but ``tools`` (links in a folder of their own)."""
    folder = tmp_path / "bin"
    folder.mkdir()
    for entry in os.environ["PATH"].split(os.pathsep):
        if not os.path.isdir(entry):
            continue
        for name in os.listdir(entry):
            target = folder / name
            if name in tools or target.exists() or not os.access(os.path.join(entry, name), os.X_OK):
                continue
            target.symlink_to(os.path.join(entry, name))
    return str(folder)


def test_the_demo_refuses_at_once_without_the_arm_toolchain_naming_each_part_and_the_apt_line(
        tmp_path, monkeypatch, capsys):
    from test_hardening import run_cli

    monkeypatch.setenv("PATH", _path_without(tmp_path, "arm-none-eabi-gcc", "qemu-system-arm"))
    out = tmp_path / "demo"
    start = time.perf_counter()
    code, _stdout, err = run_cli(capsys, "demo", "--out", out, "-q")
    assert code == 1, err
    assert time.perf_counter() - start < 30  # before any stage: nothing trained
    assert "MISSING" in err and "Arm cross-compiler" in err and "QEMU" in err
    assert "sudo apt-get install -y --no-install-recommends" in err and "gcc-arm-none-eabi" in err \
        and "qemu-system-arm" in err
    assert "nothing was run" in err
    assert not out.exists()  # nothing written


def test_without_cmsis_nn_the_demo_checks_pass_and_say_what_is_skipped_and_how_to_get_it(tmp_path, monkeypatch):
    empty = tmp_path / "no-cmsis"
    empty.mkdir()
    monkeypatch.setenv("TINYDRIVE_CMSIS_NN", str(empty))
    checks = check_demo(tmp_path / "run")
    checks.require()  # optional: no refusal
    (cmsis,) = checks.skipped
    assert cmsis.name == "CMSIS-NN sources" and str(empty) in cmsis.fix and "TINYDRIVE_CMSIS_NN" in cmsis.fix
    assert "CMSIS-NN" in checks.render() and "absent (optional)" in checks.render()
    assert not checks.has("CMSIS-NN sources")


def test_a_run_directory_on_a_full_disk_is_refused_before_anything_runs(tmp_path, monkeypatch):
    from tinydrive.errors import PrerequisiteError
    from tinydrive.jobs import prerequisites

    monkeypatch.setattr(prerequisites, "DEMO_DISK_BYTES", shutil.disk_usage(tmp_path).free * 2)
    checks = check_demo(tmp_path / "run")
    with pytest.raises(PrerequisiteError, match="disk space"):
        checks.require()


@pytest.fixture
def no_cmsis_nn(tmp_path, monkeypatch):
    from tinydrive.targets import estimate

    empty = tmp_path / "no-cmsis"
    empty.mkdir()
    monkeypatch.setenv("TINYDRIVE_CMSIS_NN", str(empty))
    monkeypatch.setattr(estimate, "_CALIBRATION", {})
    yield
    estimate._CALIBRATION.clear()


def test_without_cmsis_nn_the_targets_rows_skip_it_and_check_paper_marks_its_figures_skipped(no_cmsis_nn):
    from tinydrive.targets.estimate import (CMSIS_NN_BACKENDS, backends_without_cmsis_nn, calibrate, estimate,
                                            estimate_lines, reference_model)
    from tinydrive.targets.paper import check_paper

    lines, _ = estimate_lines(n=4)
    rows = estimate([reference_model("vnn1")], backends=backends_without_cmsis_nn(), lines=lines)
    assert rows and not {r["backend"] for r in rows} & set(CMSIS_NN_BACKENDS)
    assert {r["backend"] for r in rows} == {"tinydrive", "reference", "pulp-nn", "pulp-nn-1core"}
    assert all(r["energy_uj"] > 0 for r in rows)
    # check-paper's other rows are GAP8's (modelled): every network there, no firmware needed
    rows += estimate([reference_model(m) for m in ("vnn2", "vnn3", "vnn4", "lenet5")], mcus=("gap8",), lines=lines)
    assert "stored (CMSIS-NN not found here)" in calibrate()["k64f.power_w"].source
    paper = check_paper(rows)
    skipped = [r for r in paper if r.skipped]
    assert skipped and any(not r.skipped for r in paper)  # the GAP8 rows stay
    assert all("CMSIS-NN" in r.skipped and r.to_json()["ours"] is None for r in skipped)
    json.dumps([r.to_json() for r in paper], allow_nan=False)  # no NaN reaches check-paper.json


def test_the_stored_power_calibration_is_what_cmsis_nn_measures_here():
    from tinydrive.paths import cmsis_nn_candidates
    from tinydrive.targets.estimate import calibration_latencies, stored_calibration_latencies

    if not any((p / "Include" / "arm_nnfunctions.h").is_file() for p in cmsis_nn_candidates()):
        if os.environ.get("CI") == "true":
            pytest.fail("CMSIS-NN not found (../shared/third_party/CMSIS-NN or TINYDRIVE_CMSIS_NN)")
        pytest.skip("CMSIS-NN not found")
    stored = stored_calibration_latencies()
    live = calibration_latencies()
    assert live == pytest.approx(stored, rel=1e-9), (live, stored)


def test_the_report_of_a_demo_before_its_first_stage_names_every_stage_still_to_come(tmp_path):
    from tinydrive.report.document import DEMO_SECTIONS, write_demo_report

    state = {"stages": {}, "config": {"full": False}, "prerequisites": check_demo(tmp_path).to_json()}
    md, page = write_demo_report(tmp_path, state, ("vnn1", "vnn4"))
    text = md.read_text()
    assert "Still to come" in text and all(f"`{s}`" in text for s in DEMO_SECTIONS if s != "report")
    assert "| vnn4 |" in text and page.is_file()


if __name__ == "__main__":
    sys.exit(pytest.main([__file__, "-q"]))
