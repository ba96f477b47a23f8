"""Per-task time of a sweep and the projected wall time of the paper's full protocol on 1, 8 and 64 nodes.

Measures, on this machine, one task (one network, one seed, the fast schedule)
per network on each published training set of the replay (Dset-2.0, +I1,
+I2, +I3; 7,000 to 13,934 rows) with the local executor, and the same tasks
on a local Ray instance (its per-task overhead: worker start, imports, the
run directory shipped back). Then projects the full protocol, networks x
seeds x points x lighting schedules tasks, onto N nodes like this one (each
runs one task at a time on its cores): the makespan of longest-task-first
scheduling of the measured task times plus the Ray overhead per task.

Usage: python benchmarks/sweep_scale.py [--data PATH] [--schedules 4] [--no-ray]
"""

from __future__ import annotations

import argparse
import heapq
import statistics
import tempfile
import time

from tinydrive.loop.replay import REPLAY_TEST_SETS, REPLAY_TRAIN_SETS
from tinydrive.nets import MODEL_NAMES
from tinydrive.paths import data_dir
from tinydrive.jobs.sweep import LocalExecutor, RayExecutor, make_tasks, run_sweep


def makespan(times: list[float], nodes: int) -> float:
    """Wall time of longest-task-first scheduling of ``times`` on ``nodes`` identical nodes."""
    loads = [0.0] * nodes
    heapq.heapify(loads)
    for t in sorted(times, reverse=True):
        heapq.heappush(loads, heapq.heappop(loads) + t)
    return max(loads)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", default=str(data_dir()))
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--points", type=int, default=5)
    parser.add_argument("--schedules", type=int, default=4)
    parser.add_argument("--no-ray", action="store_true")
    args = parser.parse_args()
    tasks = make_tasks(args.data, tuple(MODEL_NAMES), (0,), [(n,) for n in REPLAY_TRAIN_SETS], REPLAY_TEST_SETS)
    with tempfile.TemporaryDirectory() as tmp:
        start = time.perf_counter()
        local = run_sweep(tasks, LocalExecutor(), f"{tmp}/local")
        local_wall = time.perf_counter() - start
        per_model = {m: [r["seconds"] for r in local["results"].values() if r["task"]["model"] == m]
                     for m in MODEL_NAMES}
        overhead = 0.0
        if not args.no_ray:
            executor = RayExecutor("local", num_cpus=1)  # one task at a time: the per-task overhead, not parallelism
            start = time.perf_counter()
            remote = run_sweep(tasks, executor, f"{tmp}/ray")
            ray_wall = time.perf_counter() - start
            executor.shutdown()
            same = all(remote["results"][k]["accuracy"] == r["accuracy"] for k, r in local["results"].items())
            overhead = max(0.0, (ray_wall - local_wall) / len(tasks))
            print(f"ray (local instance, one task at a time): {ray_wall:.0f} s for {len(tasks)} tasks against "
                  f"{local_wall:.0f} s locally: {overhead:.1f} s overhead per task; results equal: {same}")
    print(f"per-task seconds on this machine (one seed, fast schedule, 7,000-13,934 rows; mean over the "
          f"{len(REPLAY_TRAIN_SETS)} published training sets):")
    for model, times in per_model.items():
        print(f"  {model:<7} {statistics.mean(times):6.1f} s  (min {min(times):.1f}, max {max(times):.1f})")
    n_tasks = len(MODEL_NAMES) * args.seeds * args.points * args.schedules
    times = [statistics.mean(per_model[m]) + overhead for m in MODEL_NAMES
             for _ in range(args.seeds * args.points * args.schedules)]
    print(f"full protocol: {len(MODEL_NAMES)} networks x {args.seeds} seeds x {args.points} points x "
          f"{args.schedules} lighting schedules = {n_tasks} tasks, {sum(times) / 3600:.2f} task-hours")
    for nodes in (1, 8, 64):
        print(f"  {nodes:>3} node(s): {makespan(times, nodes) / 60:7.1f} min")


if __name__ == "__main__":
    main()
