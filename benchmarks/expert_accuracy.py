"""The expert's accuracy: on the simulated stream against the map, and on the published test sets.

Usage: python benchmarks/expert_accuracy.py [--cars 32] [--frames 4000] [--png docs/figures/expert.png]
                                            [--json out.json]

Prints (and plots):
1. nominal light (100 DN/ms): Cam-CVA with PID auto-exposure, and fixed
   exposures 0.5 ... 2.0 ms (the curve of accuracy against exposure);
2. accuracy against the light level (40 ... 160 DN/ms), auto-exposure and fixed 1.0 ms;
3. the expert on the published Dset-2.0 / 1.5 / 1.0 test sets, one stream per
   state in file-number order, flat field from the training split's Crossing frames.
Frames are counted over all cars; the same seed drives every configuration.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from tinydrive.paths import data_dir
from tinydrive.data import load_dataset
from tinydrive.data.published import published_path
from tinydrive.expert.evaluate import published_accuracy
from tinydrive.car.stream import fixed_exposure, stream_accuracy
from tinydrive.sim.camera import SceneRanges
from tinydrive.sim.world import WorldConfig
from tinydrive.states import STATES

EXPOSURES = (0.5, 0.75, 1.0, 1.25, 1.5, 1.75, 2.0)
LIGHTS = (40.0, 60.0, 80.0, 100.0, 130.0, 160.0)
SETS = ("Dset-2.0", "Dset-1.5", "Dset-1.0")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--data", default=str(data_dir()))
    parser.add_argument("--cars", type=int, default=32)
    parser.add_argument("--frames", type=int, default=4000)
    parser.add_argument("--curve-frames", type=int, default=1500, help="frames per car for the curves")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--png", default=None)
    parser.add_argument("--json", default=None)
    args = parser.parse_args()
    nominal = WorldConfig().with_scene(SceneRanges.nominal())
    out: dict = {"cars": args.cars, "frames": args.frames, "curve_frames": args.curve_frames, "seed": args.seed}
    start = time.perf_counter()

    print(f"1. nominal light 100 DN/ms, {args.cars} cars x {args.frames} frames")
    auto = stream_accuracy(nominal, cars=args.cars, frames=args.frames, seed=args.seed)
    w2, d2 = fixed_exposure(2.0, world_config=nominal)
    fixed2 = stream_accuracy(w2, d2, cars=args.cars, frames=args.frames, seed=args.seed)
    out["auto"], out["fixed_2.0"] = auto.to_json(), fixed2.to_json()
    for label, score in (("auto-exposure", auto), ("fixed 2.0 ms", fixed2)):
        per = "  ".join(f"{s[:8]} {100 * v:.1f}" for s, v in score.per_state().items() if v is not None)
        print(f"   {label:<14} {100 * score.accuracy:6.2f} %  ({score.frames:,} frames, off track "
              f"{100 * score.off_track:.1f} %)  {per}")
    print(f"   curve against exposure ({args.cars} cars x {args.curve_frames} frames each):")
    curve = []
    for e in EXPOSURES:
        w, d = fixed_exposure(e, world_config=nominal)
        score = stream_accuracy(w, d, cars=args.cars, frames=args.curve_frames, seed=args.seed)
        acc = score.accuracy
        curve.append(acc)
        print(f"     {e:4.2f} ms  {100 * acc:6.2f} %   (car off the track in {100 * score.off_track:5.1f} % of frames)")
    out["exposure_curve"] = dict(zip(map(str, EXPOSURES), curve))

    print("2. against the light level (DN per ms of white at the centre):")
    light_auto, light_1 = [], []
    for light in LIGHTS:
        world = nominal.with_scene(nominal.scene.with_light(light))
        sa = stream_accuracy(world, cars=args.cars, frames=args.curve_frames, seed=args.seed)
        w, d = fixed_exposure(1.0, world_config=world)
        sf = stream_accuracy(w, d, cars=args.cars, frames=args.curve_frames, seed=args.seed)
        a, f = sa.accuracy, sf.accuracy
        light_auto.append(a)
        light_1.append(f)
        print(f"     {light:5.0f} DN/ms  auto {100 * a:6.2f} % (off track {100 * sa.off_track:4.1f} %)   fixed 1.0 ms "
              f"{100 * f:6.2f} % (off track {100 * sf.off_track:4.1f} %)")
    out["light_curve"] = {"light": list(LIGHTS), "auto": light_auto, "fixed_1.0": light_1}

    print("3. published test sets (one stream per state, file-number order):")
    published = {}
    root = Path(args.data)
    for name in SETS:
        path = published_path(name, root)
        if not path.exists():
            print(f"   {name}: not found in {root}")
            continue
        score = published_accuracy(load_dataset(path))
        published[name] = score.to_json()
        per = "  ".join(f"{s[:8]} {100 * v:.1f}" for s, v in score.per_state().items() if v is not None)
        print(f"   {name}  {100 * score.accuracy:6.2f} %  ({score.frames} frames)  {per}")
    out["published"] = published
    print(f"({time.perf_counter() - start:.0f} s)")

    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=1))
    if args.png:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(1, 3, figsize=(15, 4.2), constrained_layout=True)
        ax[0].plot(EXPOSURES, 100 * np.array(curve), "o-", label="fixed exposure")
        ax[0].axhline(100 * auto.accuracy, color="g", ls="--", label=f"auto-exposure {100 * auto.accuracy:.2f} %")
        ax[0].axhline(99, color="grey", lw=0.8, ls=":")
        ax[0].set(xlabel="Cam-CVA exposure (ms)", ylabel="expert accuracy on the stream (%)",
                  title="nominal light (100 DN/ms)")
        ax[0].legend()
        ax[1].plot(LIGHTS, 100 * np.array(light_auto), "o-", label="auto-exposure")
        ax[1].plot(LIGHTS, 100 * np.array(light_1), "s-", label="fixed 1.0 ms")
        ax[1].set(xlabel="light level (DN per ms)", ylabel="accuracy (%)", title="against the light level")
        ax[1].legend()
        if published:
            x = np.arange(len(STATES))
            for k, (name, score) in enumerate(published.items()):
                vals = [100 * (v or 0) for v in score["per_state"].values()]
                ax[2].bar(x + (k - 1) * 0.27, vals, 0.27, label=f"{name} {100 * score['accuracy']:.1f} %")
            ax[2].set_xticks(x, [s[:9] for s in STATES], rotation=30)
            ax[2].set(ylabel="recall (%)", title="published test sets")
            ax[2].legend(fontsize=8)
        fig.savefig(args.png, dpi=90)
        print(f"wrote {args.png}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
