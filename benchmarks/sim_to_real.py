"""Sim-to-real: VNN4 trained only on simulated sets, evaluated on the published test sets.

Usage: python benchmarks/sim_to_real.py [--sim runs/sim2real] [--seeds 0,1,2] [--model vnn4]
       [--world training|default]

Generates (once, under --sim/<world>-<key>, the key a hash of the configurations and of the
generating code) three sets: Dset-2.0-, Dset-1.5- and Dset-1.0-like (exposures 2.0 / 1.5 / 1.0 ms;
labelled from the map; 2,000 training frames per state from 128 cars in the training world, 1,000
from 64 in the default one), from the world ``tinydrive train --sim`` uses
(``--world training``, :func:`tinydrive.car.generate.training_configs`, the
default) or from ``tinydrive sim generate``'s defaults (``--world default``,
the simulator before its training world was widened), trains the
network on their training splits exactly as ``tinydrive train`` does (fast
schedule, augmentation on), and evaluates it on the published Dset-2.0 / 1.5
/ 1.0 test sets it never saw. Goal (issue 3): >= 80 % on each, stretch 90 %.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from tinydrive.paths import data_dir
from tinydrive.data import load_dataset, load_datasets
from tinydrive.data.published import published_set
from tinydrive.car.generate import SIM_SETS, GenerateConfig, default_sim_sets, sim_sets_key, training_configs
from tinydrive.train import TrainConfig, load_run, train
from tinydrive.train.evaluate import evaluate_run


def configs(world: str) -> list[GenerateConfig]:
    """The three sets' configurations in ``SIM_SETS`` order, from the training world or the defaults."""
    if world == "training":
        return training_configs()
    return [GenerateConfig(exposure_ms=exposure, seed=seed) for _, exposure, seed in SIM_SETS]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--data", default=str(data_dir()))
    parser.add_argument("--sim", default="runs/sim2real")
    parser.add_argument("--seeds", default="0,1,2")
    parser.add_argument("--model", default="vnn4")
    parser.add_argument("--world", choices=("training", "default"), default="training")
    args = parser.parse_args()
    chosen = configs(args.world)
    # one folder per configuration and generating code (a changed simulator never reuses old sets)
    sim, root = Path(args.sim) / f"{args.world}-{sim_sets_key(chosen)}", Path(args.data)
    start = time.perf_counter()
    paths = default_sim_sets(sim, configs=chosen)
    generated = time.perf_counter() - start
    seeds = tuple(int(s) for s in args.seeds.split(","))
    run_dir = sim / f"{args.model}-seeds{'-'.join(map(str, seeds))}"
    if (run_dir / "run.json").is_file() and load_run(run_dir).complete:
        run = load_run(run_dir)
    else:
        run = train(TrainConfig(model=args.model, seeds=seeds), load_datasets(paths, name="sim"), run_dir,
                    resume=(run_dir / "run.json").is_file(), progress=False)
    tests = [(name, load_dataset(published_set(name, root))) for name, _, _ in SIM_SETS]
    report = evaluate_run(run, tests)
    print(f"{args.model} trained on simulated Dset-2.0/1.5/1.0-like sets of the {args.world} world only "
          f"(seeds {list(seeds)}; "
          f"generation {generated:.0f} s), published test sets:")
    for r in report["results"]:
        per = "  ".join(f"{s[:8]} {100 * v['accuracy_mean']:.1f}" for s, v in r["per_state"].items())
        print(f"  {r['name']}  {100 * r['accuracy_mean']:5.1f} +- {100 * r['accuracy_std']:.1f} %   {per}")
    worst = min(r["accuracy_mean"] for r in report["results"])
    print(f"goal >= 80 % on each: {'met' if worst >= 0.8 else 'NOT met'} (worst {100 * worst:.1f} %); "
          f"stretch 90 %: {'met' if worst >= 0.9 else 'not met'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
