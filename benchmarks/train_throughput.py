"""Training throughput and time-to-accuracy, against the best PyTorch alternative, in one run.

Measured on the three published training sets (Dset-2.0 + 1.5 + 1.0, 21,000
lines), every engine on the same work: batch 256, the 3 default seeds at once,
the default schedule's SGD (Nesterov momentum 0.9, weight decay 5e-4),
augmentation on for all (``--no-augment`` turns it off for all); samples are
counted over all seeds, warm-up excluded:

1. vmap: what a PyTorch user would write today to train several seeds at
   once: ``torch.func.stack_module_state`` + ``vmap(grad(functional_call),
   randomness="different")`` over the 3 seeds, ``torch.optim.SGD`` on the
   stacked parameters, tinydrive's numpy augmentation per seed, in-memory
   uint8 lines (the best PyTorch baseline; 5 warm-up steps excluded);
2. fused: ``tinydrive train`` as it runs by default (the C kernels);
3. torch: ``tinydrive train --engine torch`` (the fallback without a C compiler);
4. paper: the paper's loop, for reference: a torch DataLoader that opens and
   decodes every JPEG from disk each epoch, batch 128, one seed, SGD lr 0.001
   momentum 0.9, no augmentation (how the authors' published code trains).

The tinydrive engines train 3 epochs and the first (warm-up) is excluded. The
headline ratio is fused / vmap (fused over the best PyTorch way); the
measurements are interleaved in rounds, figures are medians over rounds and
ratios the median of the per-round ratios (the machine is noisy).

Then time-to-accuracy: VNN4 from scratch with the default schedule, evaluated
on the Dset-1.0 test set after every epoch (evaluation time excluded), until
97.0 %; and the paper's loop for ``--baseline-epochs``.

Usage: python benchmarks/train_throughput.py [--repeats 3] [--baseline-epochs 20] [--no-augment]
"""

from __future__ import annotations

import argparse
import copy
import math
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
from torch.func import functional_call, grad, stack_module_state, vmap
from PIL import Image

from tinydrive.paths import data_dir
from tinydrive.data import load_dataset, load_datasets
from tinydrive.data.published import published_set
from tinydrive.nets import build, lines_to_input
from tinydrive.states import STATE_INDEX
from tinydrive.train import AugmentConfig, Schedule, TrainConfig, Trainer, apply_augment, draw_augment

SETS = ("Dset-2.0", "Dset-1.5", "Dset-1.0")
TARGET = 0.970
SEEDS = TrainConfig().seeds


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
    """The paper's loop: one epoch of JPEG decoding from disk, batch 128, one seed."""
    model = build(name, seed=seed)
    opt = torch.optim.SGD(model.parameters(), lr=0.001, momentum=0.9)
    loader = torch.utils.data.DataLoader(JpegFolder(files), batch_size=128, shuffle=True)
    start = time.perf_counter()
    n = baseline_epoch(model, loader, opt)
    return n / (time.perf_counter() - start)


def vmap_rate(name, train, seeds, augment, warmup_steps=5):
    """The best PyTorch alternative: all seeds in one vmap(grad(functional_call)) call; one timed epoch."""
    nets = [build(name, seed=s).train() for s in seeds]
    params, buffers = stack_module_state(nets)
    template = copy.deepcopy(nets[0]).to("meta")

    def loss(p, b, x, y):
        return F.cross_entropy(functional_call(template, (p, b), (x,)), y)

    step_grads = vmap(grad(loss), randomness="different")
    sch = Schedule()
    opt = torch.optim.SGD(list(params.values()), lr=sch.lr, momentum=sch.momentum, nesterov=sch.nesterov,
                          weight_decay=sch.weight_decay)
    config = AugmentConfig(enabled=augment)
    rngs = [np.random.default_rng(s) for s in seeds]
    n, bs = len(train), sch.batch_size

    def plan():
        out = []
        for rng in rngs:
            perm = rng.permutation(n)
            aug, y = draw_augment(train.states[perm], rng, config)
            out.append((train.lines[perm], aug, y, rng.integers(0, 2**63, size=n // bs + 1)))
        return out

    def step(plans, i):
        a, b = i * bs, min(n, (i + 1) * bs)
        if augment:
            x = np.stack([apply_augment(ln[a:b], aug.rows(a, b, int(ns[i]))) for ln, aug, _, ns in plans])
        else:
            x = np.stack([ln[a:b] for ln, _, _, _ in plans]).astype(np.float32) / 255.0
        y = torch.from_numpy(np.stack([y[a:b] for _, _, y, _ in plans]))
        grads = step_grads(params, buffers, torch.from_numpy(x).unsqueeze(2), y)
        for key, tensor in params.items():
            tensor.grad = grads[key]
        opt.step()

    warm = plan()
    for i in range(warmup_steps):
        step(warm, i)
    plans = plan()
    start = time.perf_counter()
    for i in range(math.ceil(n / bs)):
        step(plans, i)
    return n * len(seeds) / (time.perf_counter() - start)


def tinydrive_rate(name, data, workdir, tag, backend, augment, epochs=3):
    """``tinydrive train`` (3 default seeds); samples per second over all seeds, the first epoch excluded."""
    config = TrainConfig(model=name, schedule=Schedule(epochs=epochs), backend=backend,
                         augment=AugmentConfig(enabled=augment))
    run = Trainer(config, data, Path(workdir) / f"tp-{name}-{backend}-{tag}", progress=False).fit()
    seconds = sum(h["seconds"] for h in run.meta["history"][1:])
    return run.meta["data"]["rows"] * len(config.seeds) * (epochs - 1) / seconds, run.meta["engine"]


COLUMNS = ("paper", "vmap", "fused", "torch")


def measure(name, files, train, data, workdir, repeats, augment):
    """Interleave the measurements, so each round's ratios compare the same minute of a noisy machine."""
    rounds = []
    for r in range(repeats):
        row = {"paper": baseline_rate(name, files, r),
               "vmap": vmap_rate(name, train, SEEDS, augment)}
        row["fused"], engine = tinydrive_rate(name, data, workdir, r, "auto", augment)
        if engine != "fused":
            raise SystemExit(f"the fused kernels are unavailable here ({engine}); nothing to compare")
        row["torch"], _ = tinydrive_rate(name, data, workdir, r, "torch", augment)
        rounds.append(row)
    medians = {k: statistics.median(r[k] for r in rounds) for k in COLUMNS}
    ratios = {
        "fused/vmap": statistics.median(r["fused"] / r["vmap"] for r in rounds),
        "vmap/torch": statistics.median(r["vmap"] / r["torch"] for r in rounds),
        "fused/paper": statistics.median(r["fused"] / r["paper"] for r in rounds),
    }
    return medians, ratios, rounds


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
    parser.add_argument("--data", default=str(data_dir()))
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--baseline-epochs", type=int, default=20,
                        help="epochs of paper-style baseline training for its time-to-accuracy (0 skips)")
    parser.add_argument("--models", default="vnn4,lenet5")
    parser.add_argument("--no-augment", dest="augment", action="store_false",
                        help="measure every engine without augmentation (default: with, for all)")
    args = parser.parse_args()
    root = Path(args.data)
    torch.set_num_threads(os.cpu_count() or 1)
    print(f"machine: {os.cpu_count()} cores, torch {torch.__version__}, {torch.get_num_threads()} torch threads")

    with tempfile.TemporaryDirectory() as tmp:
        for name in SETS:
            with tarfile.open(root / f"{name}.tar.gz") as tf:
                tf.extractall(tmp, filter="data")
        files = sorted(Path(tmp).glob("Dset-*/training/*/*.jpeg"))
        data = load_datasets([published_set(name, root) for name in SETS])
        train = data.split("training")
        test = load_dataset(published_set("Dset-1.0", root)).split("test")
        print(f"training lines: {len(files)} JPEG files on disk, {len(train)} rows in memory")

        aug = "on" if args.augment else "off"
        print(f"\n== throughput (training samples per second over all seeds, median of {args.repeats} rounds; "
              f"batch 256 x 3 seeds, augmentation {aug}; paper: batch 128, 1 seed, JPEG decoding)")
        print(f"{'model':<8}" + "".join(f"{c:>10}" for c in COLUMNS)
              + f"{'fused/vmap':>12}{'vmap/torch':>12}{'fused/paper':>13}")
        for name in args.models.split(","):
            medians, ratios, rounds = measure(name, files, train, data, tmp, args.repeats, args.augment)
            print(f"{name:<8}" + "".join(f"{medians[c]:>10,.0f}" for c in COLUMNS)
                  + f"{ratios['fused/vmap']:>11.2f}x{ratios['vmap/torch']:>11.2f}x{ratios['fused/paper']:>12.1f}x",
                  flush=True)
            print(f"        rounds ({', '.join(COLUMNS)}): "
                  + "; ".join(", ".join(f"{r[c]:,.0f}" for c in COLUMNS) for r in rounds), flush=True)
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
