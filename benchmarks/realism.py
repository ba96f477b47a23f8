"""How close simulated sets are to the published ones: per state, mean profile and pixel histogram.

Usage: python benchmarks/realism.py [--sim runs/realism] [--png docs/figures/realism.png]

Generates (once, under --sim) a Dset-2.0-like and a Dset-1.0-like set with
``tinydrive sim generate`` defaults (published lookup table, JPEG q75) and
compares each state's pixel values (columns 2..140) with the published
training split of the same exposure:

* W1: the 1-D Wasserstein distance between the two pixel-value
  distributions (in DN; 0 = identical histograms);
* profile: the mean absolute difference of the per-pixel mean profiles (DN).

For scale, the same distances are printed between two published sets
(Dset-2.0 vs Dset-1.0: different exposure and session) and between the
published training and test splits of one set (same session).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from tinydrive.paths import data_dir
from tinydrive.data import load_dataset
from tinydrive.data.published import published_set
from tinydrive.car.generate import GenerateConfig, generate
from tinydrive.report.realism import compare, realism_figure
from tinydrive.states import STATES

PAIRS = (("Dset-2.0", 2.0, 20), ("Dset-1.0", 1.0, 21))


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--data", default=str(data_dir()))
    parser.add_argument("--sim", default="runs/realism")
    parser.add_argument("--png", default=None)
    args = parser.parse_args()
    root, sim_root = Path(args.data), Path(args.sim)
    published, simulated, table = {}, {}, {}
    for name, exposure, seed in PAIRS:
        out = sim_root / name
        if not (out / "generate.json").is_file():
            generate(GenerateConfig(exposure_ms=exposure, seed=seed), out)
        published[name] = load_dataset(published_set(name, root))
        simulated[name] = load_dataset(out)
        p, s = published[name].split("training"), simulated[name].split("training")
        table[name] = compare(s.lines, s.states, p.lines, p.states)
    p20, p10 = published["Dset-2.0"].split("training"), published["Dset-1.0"].split("training")
    across = compare(p20.lines, p20.states, p10.lines, p10.states)
    t10 = published["Dset-1.0"].split("test")
    within = compare(t10.lines, t10.states, p10.lines, p10.states)

    head = f"{'state':<16}" + "".join(f"{h:>22}" for h in ("sim vs Dset-2.0", "sim vs Dset-1.0",
                                                           "Dset-2.0 vs Dset-1.0", "Dset-1.0 train/test"))
    print("W1 of pixel values / mean |profile difference|, in DN (training splits unless said)")
    print(head)
    rows = []
    for state in STATES:
        cells = [table["Dset-2.0"].get(state), table["Dset-1.0"].get(state), across.get(state), within.get(state)]
        print(f"{state:<16}" + "".join(f"{c[0]:>12.1f} / {c[1]:>6.1f}" if c else f"{'-':>22}" for c in cells))
        rows.append(cells)
    means = [np.mean([r[k][0] for r in rows if r[k]]) for k in range(4)]
    print(f"{'mean W1':<16}" + "".join(f"{m:>22.1f}" for m in means))

    if args.png:
        realism_figure([(name, simulated[name].split("training"), published[name].split("training"))
                        for name, _, _ in PAIRS], args.png)
        print(f"wrote {args.png}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
