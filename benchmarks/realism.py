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
from tinydrive.loop.generate import GenerateConfig, generate
from tinydrive.states import STATES

COLS = slice(2, 141)
PAIRS = (("Dset-2.0", 2.0, 20), ("Dset-1.0", 1.0, 21))


def w1(a: np.ndarray, b: np.ndarray) -> float:
    """1-D Wasserstein distance between two samples (mean |quantile difference|)."""
    q = np.linspace(0.0005, 0.9995, 2000)
    return float(np.mean(np.abs(np.quantile(a, q) - np.quantile(b, q))))


def compare(x, sx, y, sy) -> dict[str, tuple[float, float]]:
    """Per state: (W1 of pixel values, mean |profile difference|)."""
    out = {}
    for i, state in enumerate(STATES):
        a, b = x[sx == i][:, COLS].astype(float), y[sy == i][:, COLS].astype(float)
        if len(a) and len(b):
            out[state] = (w1(a.ravel(), b.ravel()), float(np.mean(np.abs(a.mean(0) - b.mean(0)))))
    return out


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
        published[name] = load_dataset(root / f"{name}.tar.gz")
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
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(4, 7, figsize=(21, 11), constrained_layout=True)
        for r, (name, _, _) in enumerate(PAIRS):
            p, s = published[name].split("training"), simulated[name].split("training")
            for i, state in enumerate(STATES):
                a, b = s.lines[s.states == i].astype(float), p.lines[p.states == i].astype(float)
                ax[2 * r, i].plot(b.mean(0), "k", label="published")
                ax[2 * r, i].plot(a.mean(0), "r", label="simulated")
                ax[2 * r, i].set_title(f"{name} {state}\nW1 {table[name][state][0]:.1f} DN", fontsize=9)
                ax[2 * r, i].set_ylim(0, 260)
                bins = np.arange(0, 257, 8)
                ax[2 * r + 1, i].hist(b[:, COLS].ravel(), bins, density=True, color="k", alpha=0.5)
                ax[2 * r + 1, i].hist(a[:, COLS].ravel(), bins, density=True, color="r", alpha=0.5)
                ax[2 * r + 1, i].set_yticks([])
        ax[0, 0].legend(fontsize=8)
        ax[0, 0].set_ylabel("mean profile")
        ax[1, 0].set_ylabel("pixel values")
        fig.savefig(args.png, dpi=70)
        print(f"wrote {args.png}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
