"""Where the default demo's time goes: ``tinydrive demo`` in a fresh run directory, stage by stage.

Runs the console command (nothing cached from an earlier run: a private
``TINYDRIVE_CACHE``) and prints, from the run's ``demo.json`` and ``loop.json``
files, the seconds of every stage, and inside the loop and rules stages those
of every point (collect, train, quantize, evaluate) and the rest (generating
and loading the simulated sets, copying them). The target of issue 20: the
whole demo within 5 minutes on a 2-core machine.

Usage: python benchmarks/demo_time.py [--keep DIR] [-- extra demo options]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

PARTS = ("collect", "train", "quantize", "evaluate")


def _loop_rows(name: str, folder: Path) -> list[tuple[str, dict[str, float]]]:
    manifest = json.loads((folder / "loop.json").read_text())
    return [(f"{name} {p['name']}", p.get("seconds", {})) for p in manifest["points"]]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--keep", help="run into this (new) directory and keep it")
    parser.add_argument("extra", nargs="*", help="options for tinydrive demo")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(args.keep) if args.keep else Path(tmp) / "demo"
        env = {**os.environ, "TINYDRIVE_CACHE": str(Path(tmp) / "cache")}
        start = time.perf_counter()
        subprocess.run([sys.executable, "-m", "tinydrive.cli", "demo", "--out", str(out), "-q", *args.extra],
                       check=True, env=env, stdout=subprocess.DEVNULL)
        wall = time.perf_counter() - start
        state = json.loads((out / "demo.json").read_text())
        points = _loop_rows("loop", out / "loop")
        for rule in sorted(p.name for p in (out / "rules").iterdir() if p.is_dir()):
            points += _loop_rows(f"rules/{rule}", out / "rules" / rule)
    stages = {k: v["seconds"] for k, v in state["stages"].items()}
    print(f"{'stage':<10}{'seconds':>10}")
    for name, seconds in stages.items():
        print(f"{name:<10}{seconds:>10.1f}")
    print(f"{'total':<10}{sum(stages.values()):>10.1f}   (wall {wall:.1f} s, with start-up and checks)")
    print(f"\n{'point':<32}" + "".join(f"{p:>10}" for p in PARTS) + f"{'total':>10}")
    sums = {"loop": 0.0, "rules": 0.0}
    for label, seconds in points:
        sums["loop" if label.startswith("loop ") else "rules"] += sum(seconds.values())
        print(f"{label:<32}" + "".join(f"{seconds.get(p, 0.0):>10.1f}" for p in PARTS)
              + f"{sum(seconds.values()):>10.1f}")
    print(f"loop: points {sums['loop']:.1f} s, the rest (sets generated, loaded) {stages['loop'] - sums['loop']:.1f} s")
    print(f"rules: points {sums['rules']:.1f} s over its loops, which run two at a time: the stage took "
          f"{stages['rules']:.1f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
