"""VNN2's CMSIS-NN latency on the K64F and the STM32L476, which calibrates those boards' powers.

Measures it now (CMSIS-NN firmware in unicorn, :func:`tinydrive.targets.estimate.calibration_latencies`),
prints it beside the figures stored with the package (used when CMSIS-NN is not on a machine) and their
ratio; ``--write`` stores the new measurement.

Usage: python benchmarks/calibration.py [--write] [--cmsis-nn DIR]
"""

from __future__ import annotations

import argparse
import json
import platform
import subprocess

from tinydrive.targets.estimate import (CALIBRATION_FORMAT, STORED_CALIBRATION, calibration_latencies,
                                        stored_calibration_latencies)
from tinydrive.targets.firmware import cross_compiler


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--write", action="store_true", help="store the measurement with the package")
    parser.add_argument("--cmsis-nn", default=None)
    args = parser.parse_args()
    live = calibration_latencies(args.cmsis_nn)
    try:
        stored = stored_calibration_latencies()
    except Exception as exc:  # none stored yet
        stored = {}
        print(f"stored: none ({exc})")
    for mcu, seconds in live.items():
        was = stored.get(mcu)
        ratio = f"{seconds / was:.6f}" if was else "-"
        print(f"{mcu:<10} measured {1e3 * seconds:.6f} ms   stored {'-' if was is None else f'{1e3 * was:.6f}'} ms"
              f"   ratio {ratio}")
    if args.write:
        cc = cross_compiler()
        version = subprocess.run([cc, "--version"], capture_output=True, text=True).stdout.splitlines()[0]
        STORED_CALIBRATION.write_text(json.dumps({
            "format": CALIBRATION_FORMAT,
            "vnn2_cmsis_nn_latency_s": live,
            "measured_with": {"compiler": version, "machine": platform.machine(),
                              "how": "benchmarks/calibration.py: VNN2 (seeded weights, tflite scheme) as CMSIS-NN "
                                     "firmware counted in unicorn with each board's flash wait states"},
        }, indent=1) + "\n")
        print(f"written {STORED_CALIBRATION}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
