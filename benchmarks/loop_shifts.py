"""The loop's scenario, checked before the loop runs: which deployment shifts the initial student fails on.

The initial student is trained as the loop trains it (VNN4, 3 seeds, the default
schedule, with and without augmentation) on a simulated Dset-1.0 recorded in the
schedule's initial session (tinydrive.loop.schedule.INITIAL_SESSION: one circuit,
one light level, one speed, one camera mounting), quantized to int8 (tflite
scheme, calibrated on its training split). Then, for the initial session itself,
for each group of changes of the deployment environment alone (circuit, light,
shadows, floor and tape, speed, camera mounting), for spot lights, for the whole
deployment environment and for the +100 % phase's heavy lighting, a test set of
its own seeds is generated (300 frames per state, labelled by the map) and both
are scored on it: the int8 student on its Cam-VNN frames (1.0 ms), the expert on
its Cam-CVA frames (PID auto-exposure), while the expert drives. Beside them the
loop's second point: VNN4 trained (augmentation on) on the initial session's
2.0 + 1.5 + 1.0 ms sets (a simulated Dset-All recorded in the same lab).

Usage: python benchmarks/loop_shifts.py [--out DIR] [--per-class 300]
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from tinydrive.data import LoadConfig, combine, load_dataset
from tinydrive.car.generate import GenerateConfig, generate
from tinydrive.loop.schedule import DEPLOYMENT, HEAVY_LIGHT, INITIAL_SESSION, Environment, LoopSchedule
from tinydrive.quant import QuantConfig, quantize
from tinydrive.train import AugmentConfig, TrainConfig, train


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", help="keep the sets and runs here (default: a temporary folder)")
    parser.add_argument("--per-class", type=int, default=300, help="test frames per state of each shift")
    args = parser.parse_args()
    schedule = LoopSchedule()
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(args.out or tmp)
        initial_world = INITIAL_SESSION.world()
        start = time.perf_counter()
        generate(GenerateConfig(exposure_ms=schedule.initial_exposure_ms, per_class=schedule.initial_per_class,
                                test_per_class=args.per_class, seed=1, world=initial_world), root / "initial")
        print(f"initial set: {time.perf_counter() - start:.0f} s", flush=True)
        cases: dict[str, Environment] = {"initial session (no shift)": Environment()}
        cases.update({f"{name} alone": env for name, env in DEPLOYMENT.shifts().items()})
        cases["spot lights alone (not in the default)"] = Environment(spot_probability=1.0, spot_gain=(0.3, 1.0))
        cases["the deployment environment"] = DEPLOYMENT
        cases["deployment + heavy light (+100 % phase)"] = DEPLOYMENT.merged(HEAVY_LIGHT)
        sets = {}
        for i, (name, env) in enumerate(cases.items()):
            folder = root / f"shift-{i}"
            world = INITIAL_SESSION.merged(env).world() if env.changes() else initial_world
            generate(GenerateConfig(exposure_ms=schedule.initial_exposure_ms, per_class=20,
                                    test_per_class=args.per_class, seed=500 + i, world=world), folder)
            sets[name] = folder
        for exposure, seed in ((2.0, 3), (1.5, 4)):
            generate(GenerateConfig(exposure_ms=exposure, per_class=schedule.initial_per_class, test_per_class=1,
                                    seed=seed, world=initial_world), root / f"initial-{exposure}")
        data = load_dataset(root / "initial", LoadConfig(cache=False))
        students = {}
        for augment in (True, False):
            run = train(TrainConfig(model="vnn4", augment=AugmentConfig(enabled=augment)), data,
                        root / f"run-augment-{augment}", progress=False)
            lines = data.split("training").lines
            students[augment] = [quantize(net, lines, QuantConfig(scheme="tflite")) for net in run.load_models().values()]
        lab = combine([data] + [load_dataset(root / f"initial-{e}", LoadConfig(cache=False)) for e in (2.0, 1.5)])
        run = train(TrainConfig(model="vnn4"), lab, root / "run-dset-all", progress=False)
        students["dset-all"] = [quantize(net, lab.split("training").lines, QuantConfig(scheme="tflite"))
                                for net in run.load_models().values()]
        print(f"\nint8 VNN4 (3 seeds, mean +- std) and the expert, accuracy in % against the map, "
              f"{args.per_class} frames per state each")
        print(f"{'test frames':<42}{'student (augment)':>20}{'student (no augment)':>22}{'dset-all':>16}"
              f"{'expert':>9}{'gap':>7}")
        rows = []
        for name, folder in sets.items():
            test = load_dataset(folder, LoadConfig(cache=False)).split("test")
            expert = json.loads((folder / "generate.json").read_text())["expert_agreement"]["test"]
            scores = {a: [float((q.predict(test.lines) == test.states).mean()) for q in qs] for a, qs in students.items()}
            mean = {a: 100 * np.mean(s) for a, s in scores.items()}
            std = {a: 100 * np.std(s, ddof=1) for a, s in scores.items()}
            print(f"{name:<42}{mean[True]:>13.1f} +- {std[True]:<4.1f}{mean[False]:>15.1f} +- {std[False]:<4.1f}"
                  f"{mean['dset-all']:>9.1f} +- {std['dset-all']:<4.1f}{100 * expert:>9.1f}"
                  f"{100 * expert - mean[True]:>7.1f}", flush=True)
            rows.append({"shift": name, "student_augment": scores[True], "student_no_augment": scores[False],
                         "dset_all": scores["dset-all"], "expert": expert})
        print("\n" + json.dumps(rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
