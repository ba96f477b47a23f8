"""The closed loop's figures: Fig. 3A and 3B of the paper as PNG, and their table in ``report.md``.

- Fig. 3A: every network's int8 accuracy (mean +- std over seeds) at every
  point, on the deployment test and on the simulated Dset-1.0 test.
- Fig. 3B: the deployed network at every point on the simulated Dset-1.0 and
  Dset-2.0 tests (learning the 1 ms conditions, forgetting the 2 ms ones once
  the phases add only 1 ms data). With ``compare`` (for example the same loop
  run with ``--rehearsal N``), the other runs' curves are drawn dashed beside
  this run's, each labelled with how its configuration differs.
- The test drives of ``tinydrive loop wheel`` (``wheel.json``), when there are any.
"""

from __future__ import annotations

import io
from pathlib import Path
from typing import Any

from tinydrive.storage import write_atomic

#: The test sets of Fig. 3A and Fig. 3B.
FIG_3A_TESTS = ("deployment", "sim-1.0")
FIG_3B_TESTS = ("sim-1.0", "sim-2.0")


def _figure_png(fig) -> bytes:
    buffer = io.BytesIO()
    fig.savefig(buffer, dpi=110, format="png", bbox_inches="tight")
    return buffer.getvalue()


def _points(manifest: dict[str, Any]) -> list[dict[str, Any]]:
    return [p for p in manifest["points"] if p.get("status") == "complete"]


def _label(manifest: dict[str, Any], base: dict[str, Any]) -> str:
    """How ``manifest``'s configuration differs from ``base``'s, in a few words."""
    mine, theirs = manifest["config"], base["config"]
    diff = [f"{k} {_shown(k, mine.get(k))}" for k in sorted(mine) if mine.get(k) != theirs.get(k)]
    return ", ".join(diff) or "same configuration"


def _shown(key: str, value: Any) -> Any:
    """A configuration value as a label shows it: the expert (every field of a calibration) as calibrated or
    default."""
    if key == "expert":
        return "default" if value is None else "calibrated"
    return value


def students_at_chance(run_dir: str | Path, manifest: dict[str, Any]) -> list[str]:
    """One line per student of a finished point whose training ended at chance (its training run's
    :meth:`~tinydrive.train.run.Run.seeds_at_chance`): ``"vnn1 at +25%: warning: seed 0 ..."``. Its
    figures at that point are a guess, not the loop's effect. A seed the loop drew again
    (``LoopConfig.redraw_at_chance``: its first training kept in ``<model>-at-chance``) is named with the
    seed that replaced it. A point whose runs are not on disk (a manifest read elsewhere) is passed over."""
    from tinydrive.errors import RunError
    from tinydrive.loop.imitation import AT_CHANCE_SUFFIX
    from tinydrive.train.run import chance_notes, chance_story, load_run

    lines = []
    for point in (p for p in _points(manifest) if p.get("folder")):
        for model in manifest["config"]["models"]:
            folder = Path(run_dir) / point["folder"]
            try:
                run = load_run(folder / model)
            except RunError:
                continue
            try:
                first = load_run(folder / f"{model}{AT_CHANCE_SUFFIX}") if (
                    folder / f"{model}{AT_CHANCE_SUFFIX}").is_dir() else None
            except RunError:
                first = None
            chance = run.seeds_at_chance()
            if first is not None:
                for seed, s in first.seeds_at_chance().items():
                    again = run.seeds[first.seeds.index(seed)] if len(run.seeds) == len(first.seeds) \
                        else "another seed"
                    lines.append(f"{model} at {point['name']}: seed {seed} ended its first training at chance "
                                 f"({chance_story(s)}); the loop drew it again as seed {again}, whose figures "
                                 "these are")
            lines += [f"{model} at {point['name']}: {note}" for note in chance_notes(chance)]
    return lines


def write_loop_report(run_dir: str | Path, manifest: dict[str, Any],
                      compare: list[dict[str, Any]] | None = None) -> list[Path]:
    """Write ``fig3a.png``, ``fig3b.png`` and ``report.md`` into the loop run; return their paths.

    Args:
        compare: manifests of other loop runs drawn beside this one in Fig. 3B and tabled in report.md.
    """
    from tinydrive.loop.wheel import read_wheel, render_wheel

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    run_dir = Path(run_dir)
    points = _points(manifest)
    names = [p["name"] for p in points]
    models = manifest["config"]["models"]
    deployed = manifest["config"]["deployed"]
    expert = manifest.get("expert", {})
    written = []

    fig, axes = plt.subplots(1, len(FIG_3A_TESTS), figsize=(11, 4), sharey=True)
    for ax, test in zip(axes, FIG_3A_TESTS):
        for model in models:
            means = [100 * p["accuracy"][test][model]["int8"]["mean"] for p in points]
            stds = [100 * p["accuracy"][test][model]["int8"]["std"] for p in points]
            ax.errorbar(range(len(points)), means, yerr=stds, marker="o", capsize=3, label=model.upper())
        if test in expert:
            ax.axhline(100 * expert[test], color="k", linestyle="--", linewidth=1, label="expert (CVA)")
        ax.set_xticks(range(len(points)), names)
        ax.set_title(f"{test} test (int8)")
        ax.set_ylabel("accuracy %")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    fig.suptitle("Fig. 3A: the closed loop, every network at every point")
    written.append(write_atomic(run_dir / "fig3a.png", _figure_png(fig)))
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(6, 4))
    styles = ("--", ":", "-.")
    runs = [("", manifest, "-")] + [(f" ({_label(other, manifest)})", other, styles[i % len(styles)])
                                    for i, other in enumerate(compare or [])]
    for suffix, run, style in runs:
        their = _points(run)
        for colour, test in zip(("C0", "C1"), FIG_3B_TESTS):
            means = [100 * p["accuracy"][test][deployed]["int8"]["mean"] for p in their]
            stds = [100 * p["accuracy"][test][deployed]["int8"]["std"] for p in their]
            ax.errorbar(range(len(their)), means, yerr=stds, marker="o", capsize=3, linestyle=style, color=colour,
                        label=f"{test} test{suffix}")
    ax.set_xticks(range(len(points)), names)
    ax.set_ylabel("accuracy %")
    ax.set_title(f"Fig. 3B: {deployed.upper()} (int8) on the 1.0 and 2.0 ms tests")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    written.append(write_atomic(run_dir / "fig3b.png", _figure_png(fig)))
    plt.close(fig)

    shown = {k: _shown(k, v) for k, v in manifest["config"].items()}
    lines = ["# Closed loop report", "", f"Configuration: `{shown}`", "",
             "| point | visited | kept | discovery rate | seconds | " + " | ".join(
                 f"{m} {t} int8 %" for t in FIG_3A_TESTS for m in models) + " |",
             "|---|---|---|---|---|" + "---|" * (len(FIG_3A_TESTS) * len(models))]
    for p in points:
        rate = p.get("discovery_rate")
        cells = [f"{100 * p['accuracy'][t][m]['int8']['mean']:.1f} +- {100 * p['accuracy'][t][m]['int8']['std']:.1f}"
                 for t in FIG_3A_TESTS for m in models]
        lines.append(f"| {p['name']} | {p.get('visited', 0)} | {p.get('kept', 0)} | "
                     f"{'-' if rate is None else f'{100 * rate:.1f} %'} | {sum(p['seconds'].values()):.0f} | "
                     + " | ".join(cells) + " |")
    for p in manifest["points"]:
        if p.get("status") == "stopped":
            lines += ["", f"Point {p['name']} stopped collecting: {p.get('stopped', '')}"]
    for note in students_at_chance(run_dir, manifest):
        lines += ["", note]
    whose = ("The default expert (CVA, its own camera under its PID; it generated the test sets: the loop's "
             "calibrated expert, which labels the collections, is not scored on them)"
             if manifest["config"].get("expert") is not None else "Expert (CVA, its own camera under its PID)")
    lines += ["", f"{whose} on the same test frames: "
              + ", ".join(f"{k} {100 * v:.1f} %" for k, v in expert.items()), "",
              "![Fig. 3A](fig3a.png)", "", "![Fig. 3B](fig3b.png)", ""]
    if compare:
        lines += [f"Fig. 3B data, {deployed} int8 (mean +- std over seeds):", "",
                  "| run | " + " | ".join(f"{p['name']} {t}" for p in points for t in FIG_3B_TESTS) + " |",
                  "|---|" + "---|" * (len(points) * len(FIG_3B_TESTS))]
        for label, run in [("this run", manifest)] + [(_label(o, manifest), o) for o in compare]:
            by_name = {p["name"]: p for p in _points(run)}
            cells = []
            for p in points:
                q = by_name.get(p["name"])
                for t in FIG_3B_TESTS:
                    cell = q["accuracy"][t][deployed]["int8"] if q else None
                    cells.append("-" if cell is None else f"{100 * cell['mean']:.1f} +- {100 * cell['std']:.1f}")
            lines.append(f"| {label} | " + " | ".join(cells) + " |")
        lines.append("")
    for drive in read_wheel(run_dir).values():
        lines += [f"Test drive (`tinydrive loop wheel`), the {drive['point']} student against the expert, "
                  f"{drive['config']['laps']} laps x {drive['config']['cars']} cars, "
                  f"{drive['config'].get('environment', 'deployment')} environment:", "", render_wheel(drive), ""]
    written.append(write_atomic(run_dir / "report.md", "\n".join(lines)))
    return written
