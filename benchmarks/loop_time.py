"""How long the closed loop takes: ``tinydrive loop --models vnn4`` (defaults otherwise), point by point.

Runs the console command in a fresh run directory (the simulated sets are
generated inside it, so nothing is cached from an earlier run) and prints, from
its loop.json, the seconds of each stage (collect, train, quantize, evaluate)
of every point, the total wall time, and VNN4's int8 accuracy on the deployment
test against the expert's. The issue's target: at most 10 minutes on a 2-core
machine.

Usage: python benchmarks/loop_time.py [--models vnn4] [--keep DIR]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

STAGES = ("collect", "train", "quantize", "evaluate")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--models", default="vnn4")
    parser.add_argument("--keep", help="run into this (new) directory and keep it")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(args.keep) if args.keep else Path(tmp) / "loop"
        start = time.perf_counter()
        subprocess.run([sys.executable, "-m", "tinydrive.cli", "loop", "--models", args.models, "--deploy",
                        args.models.split(",")[0], "--quiet", "--out", str(out)], check=True)
        wall = time.perf_counter() - start
        manifest = json.loads((out / "loop.json").read_text())
    deployed = manifest["config"]["deployed"]
    print(f"\n{'point':<10}" + "".join(f"{s:>10}" for s in STAGES) + f"{'total':>10}   {deployed} int8 deployment")
    for p in manifest["points"]:
        sec = p["seconds"]
        acc = p["accuracy"]["deployment"][deployed]["int8"]
        print(f"{p['name']:<10}" + "".join(f"{sec.get(s, 0.0):>10.1f}" for s in STAGES)
              + f"{sum(sec.values()):>10.1f}   {100 * acc['mean']:.1f} +- {100 * acc['std']:.1f} %")
    print(f"wall time {wall:.0f} s (sets generated inside the run included); expert on the deployment test "
          f"{100 * manifest['expert']['deployment']:.1f} %")
    return 0


if __name__ == "__main__":
    sys.exit(main())
