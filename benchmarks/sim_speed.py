"""Frames per second of the vectorized world on one core: both cameras and the true state, no JPEG.

Usage: python benchmarks/sim_speed.py [--cars 256,1024,4096] [--steps 30] [--repeats 5]

Each figure is the median over repeats of (cars x steps) / time of
``VectorWorld.step()`` (oracle steering; rendering, both sensors' noise and
readout, ground truth, vehicle dynamics). The process is pinned to one core.
The baseline, run in the same process, is the same world stepped one car at
a time (``VectorWorld(num_cars=1)``), i.e. what a per-car simulator loop gives.
Target (issue 3): at least 50,000 frames per second.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time

for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[var] = "1"

from tinydrive.sim.world import VectorWorld  # noqa: E402


def frames_per_second(cars: int, steps: int) -> float:
    world = VectorWorld(cars, seed=0)
    world.step()  # warm-up: caches, first allocation
    start = time.perf_counter()
    for _ in range(steps):
        world.step()
    return cars * steps / (time.perf_counter() - start)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--cars", default="256,1024,4096")
    parser.add_argument("--steps", type=int, default=30)
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})
    sizes = [int(x) for x in args.cars.split(",")]
    results = {n: [] for n in sizes}
    baseline = []
    for _ in range(args.repeats):  # interleaved so that machine load hits all alike
        baseline.append(frames_per_second(1, 300))
        for n in sizes:
            results[n].append(frames_per_second(n, args.steps))
    base = statistics.median(baseline)
    print(f"one core; median of {args.repeats} repeats; frames = cars x steps, both cameras + ground truth")
    print(f"  baseline, one car per step : {base:>10,.0f} frames/s")
    for n in sizes:
        fps = statistics.median(results[n])
        lo, hi = min(results[n]), max(results[n])
        print(f"  {n:>5} cars per step         : {fps:>10,.0f} frames/s  ({fps / base:.0f}x the baseline; "
              f"range {lo:,.0f}-{hi:,.0f})")
    best = max(statistics.median(results[n]) for n in sizes)
    print(f"target 50,000 frames/s: {'met' if best >= 50_000 else 'NOT met'} (best {best:,.0f})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
