"""The link between the track world and the real recordings: simulated against published sets, per state.

For each state: the 1-D Wasserstein distance ``W1`` between the two sets'
pixel-value distributions (columns 2..140, in DN; 0 = identical histograms)
and the mean absolute difference of their per-pixel mean profiles (DN). For
scale, the same distances between two published sets (Dset-2.0 vs Dset-1.0:
another exposure and session) and between one set's training and test splits.
"""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np

from tinydrive.states import STATES

#: The columns compared (0, 1 and 142 are constants in the published files).
COLS = slice(2, 141)


def w1(a: np.ndarray, b: np.ndarray) -> float:
    """1-D Wasserstein distance between two samples (mean |quantile difference|)."""
    q = np.linspace(0.0005, 0.9995, 2000)
    return float(np.mean(np.abs(np.quantile(a, q) - np.quantile(b, q))))


def compare(x: np.ndarray, sx: np.ndarray, y: np.ndarray, sy: np.ndarray) -> dict[str, tuple[float, float]]:
    """Per state present in both: (W1 of pixel values, mean |profile difference|), both in DN."""
    out = {}
    for i, state in enumerate(STATES):
        a, b = x[sx == i][:, COLS].astype(float), y[sy == i][:, COLS].astype(float)
        if len(a) and len(b):
            out[state] = (w1(a.ravel(), b.ravel()), float(np.mean(np.abs(a.mean(0) - b.mean(0)))))
    return out


def realism_figure(pairs: list[tuple[str, object, object]], png: str | Path | None = None) -> bytes:
    """Mean profiles and pixel histograms per state, simulated (red) over published (black), a row pair per
    ``(name, simulated split, published split)``; PNG bytes (also written to ``png`` when given)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(2 * len(pairs), len(STATES), figsize=(21, 5.5 * len(pairs)), constrained_layout=True,
                           squeeze=False)
    bins = np.arange(0, 257, 8)
    for r, (name, s, p) in enumerate(pairs):
        table = compare(s.lines, s.states, p.lines, p.states)
        for i, state in enumerate(STATES):
            a, b = s.lines[s.states == i].astype(float), p.lines[p.states == i].astype(float)
            if not len(a) or not len(b):
                continue
            ax[2 * r, i].plot(b.mean(0), "k", label="published")
            ax[2 * r, i].plot(a.mean(0), "r", label="simulated")
            ax[2 * r, i].set_title(f"{name} {state}\nW1 {table[state][0]:.1f} DN", fontsize=9)
            ax[2 * r, i].set_ylim(0, 260)
            ax[2 * r + 1, i].hist(b[:, COLS].ravel(), bins, density=True, color="k", alpha=0.5)
            ax[2 * r + 1, i].hist(a[:, COLS].ravel(), bins, density=True, color="r", alpha=0.5)
            ax[2 * r + 1, i].set_yticks([])
    ax[0, 0].legend(fontsize=8)
    ax[0, 0].set_ylabel("mean profile")
    ax[1, 0].set_ylabel("pixel values")
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=70)
    plt.close(fig)
    data = buffer.getvalue()
    if png is not None:
        from tinydrive.storage import write_atomic

        write_atomic(png, data)
    return data


__all__ = ["COLS", "compare", "realism_figure", "w1"]
