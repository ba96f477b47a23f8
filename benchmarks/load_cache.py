"""First (decoding) and second (cached) load of a 10,000-image published set, from archive and folder.

Usage: python benchmarks/load_cache.py [--repeats 5]
Prints medians over repeats; each repeat uses a fresh cache folder.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tarfile
import tempfile
import time
from pathlib import Path

from tinydrive.paths import data_dir
from tinydrive.data import LoadConfig, load_dataset

NAME = "Dset-2.0+I2"  # 10,468 images


def timed(path, config):
    start = time.perf_counter()
    ds = load_dataset(path, config)
    return time.perf_counter() - start, sum(len(s) for s in ds.splits.values())


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--data", default=str(data_dir()))
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    archive = Path(args.data) / f"{NAME}.tar.gz"
    with tempfile.TemporaryDirectory() as tmp:
        with tarfile.open(archive) as tf:
            tf.extractall(tmp, filter="data")
        folder = Path(tmp) / NAME
        for label, path in (("archive", archive), ("folder", folder)):
            first, second = [], []
            for r in range(args.repeats):
                config = LoadConfig(cache_dir=Path(tmp) / f"cache-{label}-{r}")
                t1, n = timed(path, config)
                t2, _ = timed(path, config)
                first.append(t1)
                second.append(t2)
            f, s = statistics.median(first), statistics.median(second)
            print(f"{NAME} ({n} images) from {label}: first load {f:.3f} s, cached load {s:.3f} s "
                  f"({f / s:.0f}x faster), median of {args.repeats}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
