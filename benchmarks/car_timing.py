"""The car's processors' work per line on the K64F (120 MHz) and the STM32L476 (80 MHz), against the cameras.

Counts in unicorn, with the Cortex-M4 cycle model and flash wait states of ``tinydrive.targets``: the
controller's work per frame (both cameras' LINEs and the accelerator's PREDICTION decoded, the expert,
the exposure, the driver, the keep rule, a SAMPLE and the COMMAND), with the student and with the expert
at the wheel, against the CVA camera's 2.0 ms frame; and the accelerator's (each network with our DSP
kernels, plus decoding its LINE and encoding the PREDICTION) against the student camera's 1.0 ms frame.
Prints a Markdown table (docs/car.md, "Timing") and, with ``--json``, the rows.

Usage: python benchmarks/car_timing.py [--json]
"""

from __future__ import annotations

import argparse
import json
import time

from tinydrive.car.timing import timing_rows


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--json", action="store_true", help="print the rows as JSON")
    args = parser.parse_args()
    start = time.perf_counter()
    rows = timing_rows()
    if args.json:
        print(json.dumps(rows, indent=2))
        return 0
    print("| MCU | processor | work per frame | cycles | ms | frame period ms | keeps up | frames/s |")
    print("|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['mcu']} ({r['clock_mhz']:.0f} MHz) | {r['processor']} | {r['job']} | {r['cycles']:,.0f} | "
              f"{r['ms']:.3f} | {r['period_ms']:.1f} | {'yes' if r['keeps_up'] else 'no'} | {r['fps']:,.0f} |")
    print(f"\n(measured in {time.perf_counter() - start:.0f} s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
