"""int8 inference on the host: the numpy reference engine against the generated C compiled for this machine.

The closed loop's fleets run the deployed student on every frame (16-64 lines
per call). For each network (quantized, tflite scheme, calibrated on the
published Dset-1.0 training split; the weights of a short training, which do
not change the work) this prints the median time per call over interleaved
rounds (warm-up excluded) at batch 16 and 64, for the engine and for
:class:`tinydrive.deploy.host.HostModel`, their ratio, and checks that both
give the same logits.

Usage: python benchmarks/int8_predict.py [--rounds 30] [--data PATH]
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time

import numpy as np

from tinydrive.data import load_dataset
from tinydrive.data.published import published_set
from tinydrive.deploy.host import HostModel
from tinydrive.nets import MODEL_NAMES
from tinydrive.quant import QuantConfig, quantize
from tinydrive.quant import run as run_engine
from tinydrive.train import Schedule, TrainConfig, train


def _median_ms(fn, lines, rounds: int) -> float:
    times = []
    for _ in range(rounds):
        start = time.perf_counter()
        fn(lines)
        times.append(time.perf_counter() - start)
    return 1e3 * statistics.median(times)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--rounds", type=int, default=30)
    parser.add_argument("--data", default=None, help="folder of the published sets (default: $TINYDRIVE_DATA)")
    args = parser.parse_args()
    data = load_dataset(published_set("Dset-1.0", args.data))
    lines = data.split("test").lines
    print(f"{'network':<8} {'batch':>5} {'engine ms':>10} {'host C ms':>10} {'ratio':>6}")
    with tempfile.TemporaryDirectory() as tmp:
        for name in MODEL_NAMES:
            run = train(TrainConfig(model=name, seeds=(0,), schedule=Schedule(epochs=2)), data, f"{tmp}/{name}",
                        progress=False)
            q = quantize(run.load_models()[0], data.split("training").lines, QuantConfig(scheme="tflite"))
            host = HostModel(q)
            assert np.array_equal(host(lines), run_engine(q, lines)), name
            for batch in (16, 64):
                x = lines[:batch]
                run_engine(q, x), host(x)  # warm-up
                engine_ms, host_ms = [], []
                for _ in range(3):  # interleaved rounds
                    engine_ms.append(_median_ms(lambda v: run_engine(q, v), x, args.rounds))
                    host_ms.append(_median_ms(host, x, args.rounds))
                e, h = statistics.median(engine_ms), statistics.median(host_ms)
                print(f"{name:<8} {batch:>5} {e:>10.2f} {h:>10.2f} {e / h:>6.1f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
