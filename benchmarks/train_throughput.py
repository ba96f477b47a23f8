"""Training throughput and time-to-accuracy, against the paper's way of training, in one run.

Measured on the three published training sets (Dset-2.0 + 1.5 + 1.0, 21,000 lines):

1. baseline: a torch DataLoader that opens and decodes every JPEG from disk
   each epoch, batch 128, SGD lr 0.001 momentum 0.9 (how the paper's
   published code trains; PyTorch's default num_workers=0);
2. plain: the same network and optimiser on in-memory tensors (a plain
   PyTorch loop, for reference);
3. tinydrive: ``tinydrive train`` as it runs by default (3 seeds at once,
   fused engine, augmentation), samples counted over all seeds.

Then time-to-accuracy: VNN4 from scratch with the default schedule, evaluated
on the Dset-1.0 test set after every epoch (evaluation time excluded), until
97.0 %; and the baseline trained the paper's way for ``--baseline-epochs``.

Usage: python benchmarks/train_throughput.py [--repeats 3] [--baseline-epochs 20]
The three throughputs are measured in interleaved rounds; figures are medians
over rounds, ratios the median of the per-round ratios (the machine is noisy).
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tarfile
import tempfile
import time
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from PIL import Image

from tinydrive.data import load_dataset, load_datasets
from tinydrive.nets import build, lines_to_input
from tinydrive.states import STATE_INDEX
from tinydrive.train import Schedule, TrainConfig, Trainer

SETS = ("Dset-2.0", "Dset-1.5", "Dset-1.0")
TARGET = 0.970


class JpegFolder(torch.utils.data.Dataset):
    """ImageFolder-style: decode each JPEG from disk on every access, x / 255 as float."""

    def __init__(self, files):
        self.files = files

    def __len__(self):
        return len(self.files)

    def __getitem__(self, i):
        path = self.files[i]
        line = np.asarray(Image.open(path).convert("L"), dtype=np.float32) / 255.0
        return torch.from_numpy(line), STATE_INDEX[path.parent.name]


def baseline_epoch(model, loader, opt):
    model.train()
    n = 0
    for x, y in loader:
        opt.zero_grad()
        F.cross_entropy(model(x), y).backward()
        opt.step()
        n += len(y)
    return n


def baseline_rate(name, files, seed):
    model = build(name, seed=seed)
    opt = torch.optim.SGD(model.parameters(), lr=0.001, momentum=0.9)
    loader = torch.utils.data.DataLoader(JpegFolder(files), batch_size=128, shuffle=True)
    start = time.perf_counter()
    n = baseline_epoch(model, loader, opt)
    return n / (time.perf_counter() - start)


def plain_rate(name, lines, states, seed):
    x_all, y_all = torch.from_numpy(lines), torch.from_numpy(states)
    model = build(name, seed=seed).train()
    opt = torch.optim.SGD(model.parameters(), lr=0.001, momentum=0.9)
    perm = torch.randperm(len(x_all))
    start = time.perf_counter()
    for i in range(0, len(perm), 128):
        idx = perm[i:i + 128]
        opt.zero_grad()
        F.cross_entropy(model(lines_to_input(x_all[idx])), y_all[idx]).backward()
        opt.step()
    return len(perm) / (time.perf_counter() - start)


def tinydrive_rate(name, data, workdir, tag, epochs=2):
    config = TrainConfig(model=name, schedule=Schedule(epochs=epochs))
    run = Trainer(config, data, Path(workdir) / f"tp-{name}-{tag}", progress=False).fit()
    return run.meta["metrics"]["samples_per_second"], run.meta["engine"]


def measure(name, files, train, data, workdir, repeats):
    """Interleave the three measurements, so each round's ratio compares the same minute of a noisy machine."""
    rounds = []
    for r in range(repeats):
        base = baseline_rate(name, files, r)
        plain = plain_rate(name, train.lines, train.states, r)
        ours, engine = tinydrive_rate(name, data, workdir, r)
        rounds.append((base, plain, ours))
    base, plain, ours = (statistics.median(col) for col in zip(*rounds))
    ratio = statistics.median(o / b for b, _, o in rounds)
    plain_ratio = statistics.median(p / b for b, p, _ in rounds)
    return base, plain, ours, ratio, plain_ratio, engine, rounds


def time_to_accuracy(data, test, workdir, seeds):
    """Train VNN4 with the default schedule; return (seconds, epoch) when every seed reaches TARGET."""
    state = {"seconds": 0.0, "hit": None, "curve": []}

    def check(trainer, record):
        state["seconds"] += record.seconds
        accs = [float((lg.argmax(1) == test.states).mean()) for lg in trainer.logits(test.lines)]
        state["curve"].append((record.epoch, state["seconds"], accs))
        if min(accs) >= TARGET and state["hit"] is None:
            state["hit"] = (state["seconds"], record.epoch, accs)
            return True
        return False

    config = TrainConfig(model="vnn4", seeds=seeds)
    Trainer(config, data, Path(workdir) / f"tta-{len(seeds)}", progress=False, callbacks=[check]).fit()
    return state


def baseline_time_to_accuracy(files, test, epochs):
    model = build("vnn4", seed=0)
    opt = torch.optim.SGD(model.parameters(), lr=0.001, momentum=0.9)
    loader = torch.utils.data.DataLoader(JpegFolder(files), batch_size=128, shuffle=True)
    seconds, curve = 0.0, []
    x_test = lines_to_input(torch.from_numpy(test.lines))
    for epoch in range(1, epochs + 1):
        start = time.perf_counter()
        baseline_epoch(model, loader, opt)
        seconds += time.perf_counter() - start
        model.eval()
        with torch.no_grad():
            acc = float((model(x_test).argmax(1).numpy() == test.states).mean())
        curve.append((epoch, seconds, acc))
        if acc >= TARGET:
            return seconds, epoch, curve
    return None, None, curve


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--data", default=os.environ.get("TINYDRIVE_DATA", "../shared/data/robust-navigation"))
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--baseline-epochs", type=int, default=20,
                        help="epochs of paper-style baseline training for its time-to-accuracy (0 skips)")
    parser.add_argument("--models", default="vnn4,lenet5")
    args = parser.parse_args()
    root = Path(args.data)
    torch.set_num_threads(os.cpu_count() or 1)
    print(f"machine: {os.cpu_count()} cores, torch {torch.__version__}, {torch.get_num_threads()} torch threads")

    with tempfile.TemporaryDirectory() as tmp:
        for name in SETS:
            with tarfile.open(root / f"{name}.tar.gz") as tf:
                tf.extractall(tmp, filter="data")
        files = sorted(Path(tmp).glob("Dset-*/training/*/*.jpeg"))
        data = load_datasets([root / f"{name}.tar.gz" for name in SETS])
        train = data.split("training")
        test = load_dataset(root / "Dset-1.0.tar.gz").split("test")
        print(f"training lines: {len(files)} JPEG files on disk, {len(train)} rows in memory")

        print("\n== throughput (training samples per second, median of", args.repeats, "runs)")
        print(f"{'model':<8}{'baseline':>12}{'plain':>12}{'tinydrive':>12}{'tiny/base':>11}{'plain/base':>11}")
        for name in args.models.split(","):
            base, plain, ours, ratio, plain_ratio, engine, rounds = measure(name, files, train, data, tmp,
                                                                            args.repeats)
            print(f"{name:<8}{base:>12,.0f}{plain:>12,.0f}{ours:>12,.0f}{ratio:>10.1f}x{plain_ratio:>10.1f}x"
                  f"   (tinydrive: 3 seeds, {engine} engine, augmentation on)", flush=True)
            print("        rounds (baseline, plain, tinydrive): "
                  + "; ".join(f"{b:,.0f}, {p:,.0f}, {o:,.0f}" for b, p, o in rounds))
        print(f"\n== time to {100 * TARGET:.1f} % on the Dset-1.0 test set, VNN4 from scratch (default schedule)")
        for seeds in ((0,), (0, 1, 2)):
            state = time_to_accuracy(data, test, tmp, seeds)
            if state["hit"]:
                seconds, epoch, accs = state["hit"]
                shown = ", ".join(f"{100 * a:.2f}" for a in accs)
                print(f"tinydrive, {len(seeds)} seed(s) at once: {seconds:.1f} s of training (epoch {epoch}; "
                      f"accuracy {shown} %)")
            else:
                epoch, seconds, accs = state["curve"][-1]
                print(f"tinydrive, {len(seeds)} seed(s): NOT reached in {epoch} epochs ({seconds:.1f} s); "
                      f"last {', '.join(f'{100 * a:.2f}' for a in accs)} %")
        if args.baseline_epochs:
            seconds, epoch, curve = baseline_time_to_accuracy(files, test, args.baseline_epochs)
            if seconds is not None:
                print(f"baseline (paper's way): {seconds:.1f} s (epoch {epoch})")
            else:
                last = curve[-1]
                best = max(c[2] for c in curve)
                print(f"baseline (paper's way): not reached after {last[0]} epochs ({last[1]:.1f} s); "
                      f"last {100 * last[2]:.2f} %, best {100 * best:.2f} %")
    return 0


if __name__ == "__main__":
    sys.exit(main())
