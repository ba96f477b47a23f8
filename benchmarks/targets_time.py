"""How long the MCU estimates take, and the per-layer cycle table of docs/targets.md.

1. ``estimate`` of the five networks x both schemes x every target/backend
   pair (calibration and the CVA's measurement included, each recomputed per
   round; the CMSIS-NN static library is built once before, as it is cached on
   disk for every later run): the median over ``--rounds`` against the
   2-minute target.
2. One VNN4 inference emulated in unicorn, per measured backend (build
   excluded): the median over ``--rounds`` against the 10-second target.
3. With ``--table``: per network, our DSP kernels' and CMSIS-NN's core cycles
   per inference (tflite scheme, zero wait states) and their ratio, and VNN4
   per stage (a conv with its pool) with MAC/cycle, as markdown.

The weights are seeded initial ones quantized on seeded random lines: the
cycles depend on the layer shapes, not on training (the firmware's logits
are still checked against the host engine's).

Usage: python benchmarks/targets_time.py [--rounds 3] [--table]
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time

import numpy as np

from tinydrive.nets import MODEL_NAMES
from tinydrive.nets.models import build, layer_shapes
from tinydrive.quant import QuantConfig, quantize
from tinydrive.states import LINE_WIDTH
from tinydrive.targets import estimate as est
from tinydrive.targets import cva_c
from tinydrive.targets.cycles import count_cycles
from tinydrive.targets.firmware import FirmwareConfig, build_firmware


def _models() -> list:
    rng = np.random.default_rng(0)
    lines = rng.integers(0, 256, size=(64, LINE_WIDTH), dtype=np.uint8)
    return [quantize(build(name, seed=0), lines, QuantConfig(scheme=scheme))
            for name in MODEL_NAMES for scheme in ("tflite", "pow2")]


def _fresh() -> None:
    est._CALIBRATION.clear()
    cva_c._CVA_COUNT.clear()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--table", action="store_true")
    args = parser.parse_args()
    models = _models()
    lines, source = est.estimate_lines()
    est.calibrate()  # builds (or finds) the cached CMSIS-NN library: not part of an estimate's time
    times, rows = [], []
    for _ in range(args.rounds):
        _fresh()
        start = time.perf_counter()
        rows = est.estimate(models, lines=lines, layers=True)
        times.append(time.perf_counter() - start)
    summary = [r for r in rows if "stage" not in r]
    print(f"estimate: {len(models)} models (5 networks x 2 schemes) x their target/backend pairs = {len(summary)} "
          f"rows on {len(lines)} lines of {source}; median {statistics.median(times):.1f} s over {args.rounds} rounds "
          f"({', '.join(f'{t:.1f}' for t in times)}); target <= 120 s")
    assert all(r["equal_to_host"] for r in summary if r["measured"]), "a firmware's logits differ from the host's"

    vnn4 = next(m for m in models if m.model == "vnn4" and m.scheme == "tflite")
    one = lines[:1]
    for backend in ("tinydrive", "cmsis-nn", "reference"):
        with tempfile.TemporaryDirectory() as tmp:
            firmware = build_firmware(vnn4, tmp, FirmwareConfig(backend=backend))
            runs = []
            for _ in range(args.rounds):
                start = time.perf_counter()
                count = count_cycles(firmware, one)
                runs.append(time.perf_counter() - start)
        print(f"one VNN4 inference in unicorn, {backend}: median {statistics.median(runs):.2f} s over {args.rounds} "
              f"rounds ({count.cycles:,.0f} core cycles, {count.instructions:,.0f} instructions; boot and harness "
              "included in the time); target <= 10 s")

    if not args.table:
        return
    by = {(r["model"], r["scheme"], r["mcu"], r["backend"]): r for r in summary}
    print("\n| network | MACs | tinydrive cycles | CMSIS-NN cycles | CMSIS-NN / tinydrive | tinydrive MAC/cycle | "
          "reference (plain C) cycles |")
    print("|---|---|---|---|---|---|---|")
    for name in MODEL_NAMES:
        ours = by[(name, "tflite", "k64f", "tinydrive")]
        arm = by[(name, "tflite", "k64f", "cmsis-nn")]
        ref = by[(name, "tflite", "k64f", "reference")]
        print(f"| {name} | {ours['macs']:,} | {ours['core_cycles']:,} | {arm['core_cycles']:,} | "
              f"{arm['core_cycles'] / ours['core_cycles']:.2f} | {ours['macs'] / ours['core_cycles']:.3f} | "
              f"{ref['core_cycles']:,} |")
    fused = est.fused_stages(rows)
    shapes = layer_shapes("vnn4")
    for scheme in ("tflite", "pow2"):
        ours = fused[("vnn4", scheme, "k64f", "tinydrive")]
        arm = fused.get(("vnn4", scheme, "k64f", "cmsis-nn"), {})
        print(f"\nVNN4 ({scheme}), core cycles per stage (a conv with the max pool after it; zero wait states)\n")
        print("| stage | MACs | tinydrive | MAC/cycle | CMSIS-NN | MAC/cycle |")
        print("|---|---|---|---|---|---|")
        for stage in sorted(ours, key=lambda s: (s == "other", int(s.split("@")[1]) if "@" in s else 0)):
            first = int(stage.split("@")[1]) if "@" in stage else None
            macs = shapes[first].macs if first is not None else 0
            a = arm.get(stage)
            print(f"| {stage} | {macs:,} | {ours[stage]:,.0f} | {macs / ours[stage]:.3f} | "
                  f"{'-' if a is None else f'{a:,.0f}'} | {'-' if a is None else f'{macs / a:.3f}'} |")


if __name__ == "__main__":
    main()
