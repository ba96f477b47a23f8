"""The accuracy table of docs/results.md: five networks x three test sets, mean +- std over 3 seeds.

Each network is trained exactly as ``tinydrive train --model NAME`` trains by
default (Dset-2.0 + Dset-1.5 + Dset-1.0 training sets, seeds 0,1,2, the
``fast`` schedule) and evaluated as ``tinydrive eval RUN --data ... --json``
on the three published test sets; the Dset-2.0 test set also with
``--dedupe`` (1129 of its 2567 rows are copies of Dset-2.0 training rows).

Usage: python benchmarks/accuracy_table.py [--runs runs/table] [--write docs/results.md]
Existing complete runs under --runs are reused, not retrained.
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time
from pathlib import Path

from tinydrive.paths import data_dir
from tinydrive import __version__
from tinydrive.data import load_dataset, load_datasets
from tinydrive.data.published import published_set
from tinydrive.nets import MODEL_NAMES
from tinydrive.train import TrainConfig, load_run, train
from tinydrive.train.evaluate import evaluate_run

SETS = ("Dset-2.0", "Dset-1.5", "Dset-1.0")
# The paper's Fig. 3A (text, reference/paper.tex): Dset-1.0 test after the closed loop.
PAPER_DSET10 = {"vnn3": 94.1, "vnn4": 97.4, "lenet5": 98.3}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--data", default=str(data_dir()))
    parser.add_argument("--runs", default="runs/table")
    parser.add_argument("--write", default=None, help="write the markdown table to this file")
    args = parser.parse_args()
    root, runs = Path(args.data), Path(args.runs)
    data = load_datasets([published_set(name, root) for name in SETS])
    tests = [(name, load_dataset(published_set(name, root))) for name in SETS]

    rows, seconds = [], {}
    for model in MODEL_NAMES:
        out = runs / model
        if (out / "run.json").is_file() and load_run(out).complete:
            run = load_run(out)
        else:
            start = time.perf_counter()
            run = train(TrainConfig(model=model, seeds=(0, 1, 2)), data, out, resume=(out / "run.json").is_file())
            seconds[model] = time.perf_counter() - start
        plain = evaluate_run(run, tests)["results"]
        dedup = evaluate_run(run, tests[:1], dedupe=True)["results"][0]
        cells = {r["name"]: (r["accuracy_mean"], r["accuracy_std"]) for r in plain}
        rows.append((model, cells, (dedup["accuracy_mean"], dedup["accuracy_std"], dedup["n"]),
                     run.meta["metrics"]["train_seconds"]))
        print(model, {k: f"{100 * m:.2f}+-{100 * s:.2f}" for k, (m, s) in cells.items()}, flush=True)

    def pct(mean, std):
        return f"{100 * mean:.2f} ± {100 * std:.2f}"

    n_dedup = rows[0][2][2]
    lines = [
        "| network | Dset-2.0 test | Dset-2.0 test, dedupe (n=%d) | Dset-1.5 test | Dset-1.0 test | paper, Dset-1.0 "
        "(after closed loop) | training time (3 seeds) |" % n_dedup,
        "|---|---|---|---|---|---|---|",
    ]
    for model, cells, (dm, ds, _), train_s in rows:
        paper = f"{PAPER_DSET10[model]:.1f}" if model in PAPER_DSET10 else "–"
        lines.append(f"| {model} | {pct(*cells['Dset-2.0'])} | {pct(dm, ds)} | {pct(*cells['Dset-1.5'])} | "
                     f"{pct(*cells['Dset-1.0'])} | {paper} | {train_s:.0f} s |")
    table = "\n".join(lines)
    header = (f"Accuracy in %, mean ± sample std over seeds 0, 1, 2; tinydrive {__version__}, "
              f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores; "
              f"produced by `python benchmarks/accuracy_table.py`.")
    print()
    print(header)
    print(table)
    if args.write:
        path = Path(args.write)
        text = path.read_text() if path.exists() else ""
        start, end = "<!-- accuracy-table:start -->", "<!-- accuracy-table:end -->"
        block = f"{start}\n{header}\n\n{table}\n{end}"
        if start in text and end in text:
            text = text[: text.index(start)] + block + text[text.index(end) + len(end):]
        else:
            text = text + "\n" + block + "\n"
        path.write_text(text)
        print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
