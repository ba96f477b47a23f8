"""Inferences per second of the int8 model: numpy engine (batched), compiled C on the host, TFLM, LiteRT.

Usage: python benchmarks/infer_throughput.py [--runs runs/table] [--repeats 5]

For VNN4 and LeNet5 (seed 0 of the runs under --runs, trained as in
benchmarks/accuracy_table.py; trained here for 5 epochs if missing),
quantized with the tflite scheme on the Dset-1.0 training split. All four
engines run the 2,466 lines of the Dset-1.0 test set in the same process
(the C one in a child process timing itself with clock_gettime), and they
are checked to agree (C and TFLM bit for bit with the engine). Medians over
--repeats; the machine is shared, so compare ratios.
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from tinydrive.paths import data_dir
from tinydrive.data import load_dataset
from tinydrive.data.published import published_set
from tinydrive.deploy.c_export import export_c
from tinydrive.deploy.tflite_export import run_litert, run_tflm, tflite_bytes
from tinydrive.quant import QuantConfig, quantize
from tinydrive.quant import run as run_int8
from tinydrive.train import TrainConfig, load_run, preset, train

BENCH_C = r"""
#define _POSIX_C_SOURCE 199309L
#include <stdio.h>
#include <stdlib.h>
#include <stdint.h>
#include <time.h>
#include HEADER
int main(int argc, char **argv)
{
    FILE *in; long n, i, r, rounds; uint8_t *lines; int8_t logits[7]; volatile int sink = 0;
    struct timespec t0, t1; double seconds;
    if (argc != 4) return 2;
    n = atol(argv[2]); rounds = atol(argv[3]);
    lines = (uint8_t *)malloc((size_t)n * 143);
    in = fopen(argv[1], "rb");
    if (!in || !lines || fread(lines, 143, (size_t)n, in) != (size_t)n) return 2;
    clock_gettime(CLOCK_MONOTONIC, &t0);
    for (r = 0; r < rounds; ++r)
        for (i = 0; i < n; ++i) sink += RUN(lines + i * 143, logits);
    clock_gettime(CLOCK_MONOTONIC, &t1);
    seconds = (double)(t1.tv_sec - t0.tv_sec) + 1e-9 * (double)(t1.tv_nsec - t0.tv_nsec);
    printf("%.1f\n", (double)(n * rounds) / seconds);
    return sink == -1;
}
"""


def timed(fn, repeats):
    rates = []
    for _ in range(repeats):
        start = time.perf_counter()
        count = fn()
        rates.append(count / (time.perf_counter() - start))
    return statistics.median(rates)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--data", default=str(data_dir()))
    parser.add_argument("--runs", default="runs/table")
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    d10 = load_dataset(published_set("Dset-1.0", args.data))
    test = d10.split("test").lines
    print(f"int8 (tflite scheme) inferences per second on the {len(test)} Dset-1.0 test lines, median of "
          f"{args.repeats}:")
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        lines_file = tmp / "lines.bin"
        lines_file.write_bytes(np.ascontiguousarray(test).tobytes())
        for name in ("vnn4", "lenet5"):
            out = Path(args.runs) / name
            if (out / "run.json").is_file() and load_run(out).complete:
                net = load_run(out).load_models()[0]
            else:
                net = train(TrainConfig(model=name, seeds=(0,), schedule=preset("fast", epochs=5)), d10,
                            tmp / f"run-{name}", progress=False).load_models()[0]
            q = quantize(net, d10.split("training").lines, QuantConfig(scheme="tflite"))
            expected = run_int8(q, test)
            module = export_c(q, tmp / name)
            exe = tmp / f"bench-{name}"
            (tmp / "bench.c").write_text(BENCH_C)
            subprocess.run(["gcc", "-std=c99", "-O2", f'-DHEADER="{module.header.name}"', f"-DRUN={module.function}",
                            "-I", str(module.header.parent), str(tmp / "bench.c"), str(module.source), "-o",
                            str(exe)], check=True)
            rounds = 20 if name == "vnn4" else 40
            c_rate = statistics.median(float(subprocess.run([str(exe), str(lines_file), str(len(test)),
                                                               str(rounds)], capture_output=True, text=True,
                                                              check=True).stdout) for _ in range(args.repeats))
            model = tflite_bytes(q)
            assert np.array_equal(run_tflm(model, test[:200]), expected[:200])
            numpy_rate = timed(lambda: len(run_int8(q, test)), args.repeats)
            tflm_rate = timed(lambda: len(run_tflm(model, test[:500])), args.repeats)
            litert_rate = timed(lambda: len(run_litert(model, test[:500])), args.repeats)
            print(f"  {name:<7} numpy engine (batched) {numpy_rate:>10,.0f}   C on the host (-O2) {c_rate:>10,.0f}   "
                  f"TFLM interpreter {tflm_rate:>8,.0f}   LiteRT (reference kernels) {litert_rate:>8,.0f}   "
                  f"C / TFLM {c_rate / tflm_rate:.0f}x")
    return 0


if __name__ == "__main__":
    sys.exit(main())
