"""The demo interrupted in each stage and rerun writes the report figures of an uninterrupted demo.

Runs ``tinydrive demo`` once to its end (the reference), then twice more as
chains: in each chain every stage (loop, rules, deploy, targets, report) is
interrupted once, by SIGINT in one chain and SIGKILL in the other, at a random
moment inside the stage (a fraction of the reference's time for it), and the
same command is run again, as a user would, until it finishes. Then every
figure of ``report.md`` (every table cell, time columns left out: seconds are
not results) and the files the report is made from (``loop.json`` and each rule
loop's figures without their seconds, ``deploy/deploy.json``,
``targets/estimate.json``, ``targets/check-paper.json``) are compared with the
reference's. Prints where each interruption landed and what differs (nothing,
if the demo resumes as it should).

Usage: python benchmarks/demo_interrupt.py [--out DIR] [--epochs N] [--seed S]
(``--epochs`` is passed to every demo run; the default is the demo's own.)
"""

from __future__ import annotations

import argparse
import json
import random
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

STAGES = ("loop", "rules", "deploy", "targets", "report")
SIGNALS = {"SIGINT": signal.SIGINT, "SIGKILL": signal.SIGKILL}


def _demo(out: Path, epochs: int | None) -> list[str]:
    argv = [sys.executable, "-m", "tinydrive.cli", "demo", "--out", str(out), "-q"]
    return argv + (["--epochs", str(epochs)] if epochs else [])


def _stages_done(out: Path) -> list[str]:
    try:
        state = json.loads((out / "demo.json").read_text())
    except (OSError, ValueError):
        return []
    return [s for s in STAGES if state.get("stages", {}).get(s, {}).get("status") == "complete"]


def _tables(report_md: str) -> list[list[list[str]]]:
    """Every markdown table of a report, as rows of cells, without the columns of seconds and the stages table."""
    tables, current = [], []
    for line in report_md.splitlines() + [""]:
        if line.startswith("|"):
            current.append([c.strip() for c in line.strip().strip("|").split("|")])
            continue
        if current:
            header, rows = current[0], [r for r in current[1:] if not set("".join(r)) <= set("-: ")]
            if header != ["stage", "seconds"]:
                keep = [i for i, h in enumerate(header) if h != "seconds"]
                tables.append([[header[i] for i in keep]] + [[r[i] for i in keep if i < len(r)] for r in rows])
            current = []
    return tables


def _loop_figures(folder: Path) -> list[dict]:
    manifest = json.loads((folder / "loop.json").read_text())
    return [{k: v for k, v in p.items() if k != "seconds"} for p in manifest["points"]]


def figures(out: Path) -> dict[str, object]:
    """What a demo run's report says, seconds left out, by where it comes from."""
    found: dict[str, object] = {"report.md tables": _tables((out / "report.md").read_text()),
                                "loop/loop.json points": _loop_figures(out / "loop")}
    for folder in sorted((out / "rules").iterdir()):
        found[f"rules/{folder.name}/loop.json points"] = _loop_figures(folder)
    for name in ("deploy/deploy.json", "targets/estimate.json", "targets/check-paper.json"):
        found[name] = json.loads((out / name).read_text())
    return found


def _differences(a: object, b: object, where: str = "") -> list[str]:
    if isinstance(a, dict) and isinstance(b, dict):
        return [d for k in sorted(set(a) | set(b), key=str) for d in _differences(a.get(k), b.get(k), f"{where}.{k}")]
    if isinstance(a, list) and isinstance(b, list) and len(a) == len(b):
        return [d for i, (x, y) in enumerate(zip(a, b)) for d in _differences(x, y, f"{where}[{i}]")]
    return [] if a == b else [f"{where}: {a!r} != {b!r}"[:300]]


def interrupted_chain(out: Path, how: str, seconds: dict[str, float], epochs: int | None,
                      rng: random.Random) -> list[dict]:
    """Interrupt each stage once with ``how``, rerunning the demo after each; return where each landed."""
    log = []
    for stage in STAGES:
        proc = subprocess.Popen(_demo(out, epochs), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        lines: list[str] = []
        reader = threading.Thread(target=lambda: lines.extend(proc.stderr), daemon=True)
        reader.start()
        before = STAGES[:STAGES.index(stage)]
        # this stage has begun once every stage before it said "done in" or "done before" on stderr
        while proc.poll() is None and not all(any(l.startswith(f"{s}: done") for l in list(lines)) for s in before):
            time.sleep(0.01)
        moment = rng.uniform(0.2, 0.8) * seconds[stage]
        time.sleep(moment)
        if proc.poll() is not None:
            landed = "finished before"
        else:
            landed = stage if not any(l.startswith(f"{stage}: done") for l in list(lines)) else f"after {stage}"
            proc.send_signal(SIGNALS[how])
        proc.wait()
        reader.join(timeout=10)
        log.append({"stage": stage, "signal": how, "after_s": round(moment, 1), "landed": landed,
                    "exit": proc.returncode, "last_line": ("".join(lines).strip().splitlines() or [""])[-1][:160]})
    done = subprocess.run(_demo(out, epochs), capture_output=True, text=True)
    if done.returncode != 0:
        raise SystemExit(f"the demo did not finish after the interruptions: {done.stderr[-2000:]}")
    return log


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", default="runs/bench-demo-interrupt", help="a new folder for the three demo runs")
    parser.add_argument("--epochs", type=int, default=None)
    parser.add_argument("--seed", type=int, default=19)
    args = parser.parse_args()
    base = Path(args.out)
    if base.exists():
        shutil.rmtree(base)
    base.mkdir(parents=True)
    rng = random.Random(args.seed)
    start = time.perf_counter()
    ref = subprocess.run(_demo(base / "reference", args.epochs), capture_output=True, text=True)
    if ref.returncode != 0:
        raise SystemExit(f"the reference demo failed: {ref.stderr[-2000:]}")
    state = json.loads((base / "reference" / "demo.json").read_text())
    seconds = {s: state["stages"][s]["seconds"] for s in STAGES}
    print(f"reference demo: {time.perf_counter() - start:.0f} s; stages " +
          ", ".join(f"{s} {v:.0f} s" for s, v in seconds.items()))
    expected = figures(base / "reference")
    failures = 0
    for how in SIGNALS:
        out = base / how.lower()
        start = time.perf_counter()
        log = interrupted_chain(out, how, seconds, args.epochs, rng)
        print(f"\n{how} chain ({time.perf_counter() - start:.0f} s in all):")
        print(f"  {'stage':<8} {'after s':>8}  {'landed in':<16} {'exit':>5}  last line")
        for entry in log:
            print(f"  {entry['stage']:<8} {entry['after_s']:>8}  {entry['landed']:<16} {entry['exit']:>5}  "
                  f"{entry['last_line']}")
        got = figures(out)
        diffs = _differences(expected, got)
        cells = sum(len(row) for table in expected["report.md tables"] for row in table)
        print(f"  report.md: {len(expected['report.md tables'])} tables, {cells} cells; the files behind it: "
              f"{', '.join(k for k in expected if k != 'report.md tables')}")
        print(f"  differences from the uninterrupted demo: {len(diffs)}")
        for d in diffs[:20]:
            print(f"    {d}")
        failures += bool(diffs)
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
