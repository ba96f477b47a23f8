"""The main job (``tinydrive demo``) and its report: Markdown and a self-contained HTML page, checked in Chromium."""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import time
from pathlib import Path

import pytest

from tinydrive.report.document import render_html, render_markdown, write_report

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
needs_chromium = pytest.mark.skipif(CHROMIUM is None and os.environ.get("CI") != "true",
                                    reason="needs Debian's chromium (installed by .ci/run)")
#: Appended to a copy of the page: after load, the number of images and of broken ones become attributes.
_CHECKER = """<script>window.addEventListener("load", () => { const imgs = [...document.images];
document.body.setAttribute("data-images", imgs.length);
document.body.setAttribute("data-broken", imgs.filter(i => !(i.complete && i.naturalWidth > 0)).length); });
</script>"""


def artifacts_dir() -> Path:
    """Where tests keep what a person may want to look at (``$TINYDRIVE_ARTIFACTS``, default runs/test-artifacts)."""
    folder = Path(os.environ.get("TINYDRIVE_ARTIFACTS", Path(__file__).resolve().parent.parent / "runs" /
                                 "test-artifacts"))
    folder.mkdir(parents=True, exist_ok=True)
    return folder


def render_in_chromium(page: Path, screenshot: Path) -> tuple[int, int, list[str]]:
    """Load ``page`` in headless Chromium: (images, broken images, console messages of the page); screenshot it."""
    probe = page.with_name(page.stem + ".probe.html")
    probe.write_text(page.read_text().replace("</body>", _CHECKER + "</body>"))
    flags = [CHROMIUM or "chromium", "--headless", "--no-sandbox", "--disable-gpu", "--allow-file-access-from-files"]
    dom = subprocess.run([*flags, "--enable-logging=stderr", "--v=0", "--dump-dom", probe.as_uri()],
                         capture_output=True, text=True, timeout=120)
    assert dom.returncode == 0, dom.stderr[-2000:]
    images = int(re.search(r'data-images="(\d+)"', dom.stdout).group(1))
    broken = int(re.search(r'data-broken="(\d+)"', dom.stdout).group(1))
    console = [line for line in dom.stderr.splitlines() if ":CONSOLE" in line and probe.name in line]
    shot = subprocess.run([*flags, f"--screenshot={screenshot}", "--window-size=1200,2400", page.as_uri()],
                          capture_output=True, text=True, timeout=120)
    assert shot.returncode == 0 and screenshot.stat().st_size > 1000, shot.stderr[-2000:]
    probe.unlink()
    return images, broken, console


def _png(path: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(3, 2))
    ax.plot([0, 1, 2], [1, 0, 1])
    fig.savefig(path, format="png")
    plt.close(fig)
    return path


def test_one_list_of_blocks_renders_as_markdown_and_as_a_self_contained_page(tmp_path):
    png = _png(tmp_path / "fig.png")
    blocks = [("h1", "Title"), ("p", "a `code` word & <angle>"), ("table", ["a", "b"], [[1, "x|y"], [2, "z"]]),
              ("img", png, "a figure"), ("code", "tinydrive demo")]
    md = render_markdown(blocks, tmp_path)
    assert "# Title" in md and "| a | b |" in md and "![a figure](fig.png)" in md and "```\ntinydrive demo\n```" in md
    page = render_html(blocks, "T")
    assert "<code>code</code>" in page and "&amp; &lt;angle&gt;" in page
    assert 'src="data:image/png;base64,' in page and "fig.png" not in page  # nothing outside the file
    md_path, html_path = write_report(tmp_path, blocks, "T")
    assert md_path.read_text() == md and html_path.read_text() == page


@needs_chromium
def test_chromium_loads_every_figure_of_a_report(tmp_path):
    blocks = [("h1", "Report"), ("img", _png(tmp_path / "a.png"), "first"), ("img", _png(tmp_path / "b.png"), "b")]
    _md, page = write_report(tmp_path, blocks, "Report")
    images, broken, console = render_in_chromium(page, tmp_path / "shot.png")
    assert (images, broken, console) == (2, 0, [])
    # and the check would see a broken figure
    bad = tmp_path / "bad.html"
    bad.write_text(page.read_text().replace("</body>", '<img src="missing.png"></body>'))
    assert render_in_chromium(bad, tmp_path / "bad.png")[:2] == (3, 1)


def test_the_loop_reports_name_a_student_whose_training_ended_at_chance(tmp_path):
    """The demo's loop once showed VNN1 at 14.3 % on both tests at +25 % and said nothing: its training had
    never left a guess by the states' shares. Now the loop's pages name it."""
    import numpy as np

    from tinydrive.data import Dataset, Split
    from tinydrive.report.loop import students_at_chance
    from tinydrive.train import Schedule, TrainConfig, train

    rng = np.random.default_rng(0)
    lines = rng.integers(0, 256, (420, 143), dtype=np.uint8)  # nothing in a line tells its state
    rows = Split(lines, np.arange(420) % 7, [f"{k}.jpeg" for k in range(420)], np.arange(420))
    data = Dataset("noise", {"training": rows}, sources=[{"path": "noise", "sha256": "0"}])
    train(TrainConfig(model="vnn1", seeds=(0,), schedule=Schedule(epochs=2)), data,
          tmp_path / "points" / "02-plus-25pc" / "vnn1", progress=False)
    manifest = {"config": {"models": ["vnn1", "vnn2"]},  # vnn2's run is not on disk: passed over
                "points": [{"name": "+25%", "status": "complete", "folder": "points/02-plus-25pc"},
                           {"name": "+50%", "status": "running", "folder": "points/03-plus-50pc"}]}
    (note,) = students_at_chance(tmp_path, manifest)
    assert note.startswith("vnn1 at +25%: warning: seed 0 ended its training at chance") and "never learned" in note


@pytest.mark.slow
@needs_chromium
def test_the_demo_runs_the_whole_flow_resumes_at_once_and_its_report_renders(tmp_path, capsys, monkeypatch):
    from test_hardening import run_cli

    from tinydrive.jobs.pipeline import STAGES, Demo, read_demo

    out = tmp_path / "demo"
    # the page as a user finds it while the demo runs: written after the loop, before the rules stage starts
    seen: dict[str, str] = {}
    rules = Demo._rules

    def watched(self, state):
        seen["md"] = (out / "report.md").read_text()
        return rules(self, state)

    monkeypatch.setattr(Demo, "_rules", watched)
    # how long it takes is measured by benchmarks/demo_time.py, not here: a wall-clock bound in a test that
    # shares two cores with the rest of the suite fails on a slow or busy machine, not on a slower demo
    code, stdout, err = run_cli(capsys, "demo", "--out", out, "-q")
    assert code == 0, err
    assert stdout.strip().endswith("report.html")
    state = read_demo(out)
    assert [s for s in STAGES if state["stages"][s]["status"] == "complete"] == list(STAGES)
    for stage in STAGES:  # one line per finished stage with its time
        assert re.search(rf"^{stage}: done in \d+ s$", err, re.M), err
    early = seen["md"]
    assert "The closed loop (Fig. 3A, 3B)" in early and "Still to come" in early
    assert all(f"`{s}`" in early for s in ("rules", "deploy", "targets")) and "The students as Cortex-M4 firmware" not in early
    import json

    deploy = json.loads((out / "deploy" / "deploy.json").read_text())
    assert [r["model"] for r in deploy] == ["vnn1", "vnn2", "vnn3", "vnn4"] and all(r["equal_to_host"] for r in deploy)
    for name in ("report.md", "report.html", "loop/fig3a.png", "targets/pareto.png", "targets/check-paper.json"):
        assert (out / name).is_file(), name
    md = (out / "report.md").read_text()
    from tinydrive.report.loop import students_at_chance

    # every student whose training ended at chance is named on the page, beside the loop's table
    assert all(note in md for note in students_at_chance(out / "loop", json.loads((out / "loop" / "loop.json")
                                                                                   .read_text())))
    rules = re.search(r"^\| rule \|.*\n\|.*\n((?:\|.*\n)+)", md, re.M)
    assert rules and {line.split("|")[1].strip() for line in rules.group(1).splitlines()} == \
        {"disagreement", "every", "low-confidence", "random"}  # the rules table, one loop per rule
    # the rule loops copied the first loop's sets instead of generating them again
    assert (out / "rules" / "every" / "sets" / "initial" / "generate.json").read_text() == \
        (out / "loop" / "sets" / "initial" / "generate.json").read_text()
    # issue 19: the demo's audit of its simulated Dset-2.0 showed 757 repeated rows and 174 leaked test rows
    from tinydrive.data.audit import audit

    sets = sorted(p for p in (out / "loop" / "sets").iterdir() if (p / "generate.json").is_file())
    assert {p.name for p in sets} == {"initial", "deployment-test", "sim-2.0", "sim-1.5"}
    report = audit(sets)
    for d in report.datasets:
        assert [x["rows"] for x in d.duplicates_within] == [0, 0], (d.name, d.duplicates_within)
        assert [x["rows"] for x in d.duplicates_across] == [0], (d.name, d.duplicates_across)
    assert report.across_datasets == [] and report.ok
    start = time.perf_counter()
    code, _stdout, err = run_cli(capsys, "demo", "--out", out, "-q")
    assert code == 0 and time.perf_counter() - start < 30
    assert all(f"{stage}: done before" in err for stage in STAGES)
    from tinydrive.data.published import published_sets_available

    link = published_sets_available(("Dset-2.0", "Dset-1.0"))  # the sim-to-real figure, where the link exists
    images, broken, console = render_in_chromium(out / "report.html", artifacts_dir() / "demo-report.png")
    assert images == 3 + link and broken == 0 and console == []
    # a directory holding something else is refused, and nothing in it is touched
    other = tmp_path / "other"
    other.mkdir()
    (other / "notes.txt").write_text("mine")
    code, _stdout, err = run_cli(capsys, "demo", "--out", other, "-q")
    assert code == 1 and "is not empty (notes.txt) and holds no demo run" in err
    assert sorted(p.name for p in other.iterdir()) == ["notes.txt"]
    code, _stdout, err = run_cli(capsys, "demo", "--out", tmp_path / "none", "--resume", "-q")
    assert code == 1 and "no demo run here" in err


@pytest.mark.slow
@needs_chromium
def test_reproduce_puts_the_papers_figures_beside_ours_on_the_published_recordings(published, tmp_path, capsys):
    import json

    from test_hardening import run_cli

    from tinydrive.jobs.pipeline import REPRODUCE_STAGES, read_reproduce

    out = tmp_path / "reproduce"
    code, _stdout, err = run_cli(capsys, "reproduce", "--sets", published, "--out", out, "--models", "vnn2",
                                 "--seeds", "0", "-q")
    assert code == 0, err
    state = read_reproduce(out)
    assert all(state["stages"][s]["status"] == "complete" for s in REPRODUCE_STAGES)
    quant = json.loads((out / "quant.json").read_text())
    assert [(r["model"], r["scheme"]) for r in quant] == [("vnn2", "tflite"), ("vnn2", "pow2")]
    replay = json.loads((out / "replay" / "replay.json").read_text())
    assert sorted(replay["runs"]) == ["Dset-2.0+I1/vnn2", "Dset-2.0+I2/vnn2", "Dset-2.0+I3/vnn2", "Dset-2.0/vnn2"]
    md = (out / "report.md").read_text()
    for heading in ("Table I", "audit", "float and int8", "Fig. 3A on real data", "The link", "Fig. 4",
                    "deployment figures"):
        assert heading in md, heading
    images, broken, console = render_in_chromium(out / "report.html", artifacts_dir() / "reproduce-report.png")
    assert images == 2 and broken == 0 and console == []
    code, _stdout, err = run_cli(capsys, "reproduce", "--sets", published, "--out", out, "--models", "vnn2",
                                 "--seeds", "0", "-q")
    assert code == 0 and all(f"{s}: done before" in err for s in REPRODUCE_STAGES)
    code, _stdout, err = run_cli(capsys, "reproduce", "--sets", tmp_path / "empty", "--out", tmp_path / "r2", "-q")
    assert code == 1 and "Dset-2.0 was not found in" in err and not (tmp_path / "r2").exists()
