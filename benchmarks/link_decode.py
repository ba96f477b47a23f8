"""The link decoders' speed on the car's stream: Python's and C's, in frames per second and MB/s.

Usage: python benchmarks/link_decode.py [--lines 20000] [--repeats 7] [--m4]

The stream is what one car sends for ``--lines`` camera lines: per line a
LINE (152-byte payload), a PREDICTION (16 bytes), a COMMAND (22 bytes), and a
SAMPLE (168 bytes) for one line in ten (a disagreement sent to the PC),
numbered by one :class:`tinydrive.link.codec.Encoder`. Each figure is the
median over repeats (after one warm-up run) of the time to decode the whole
stream with a fresh decoder: the Python decoder (``Decoder().feed``, the
whole stream in one call), the C decoder converting every message back to
Python (``CDecoder().feed``), and the C decoder alone (``CDecoder().feed_codes``:
one C call, verdict codes only, i.e. what an MCU's byte loop does). Each run
checks that every frame was accepted. The process is pinned to one core.

With ``--m4`` it also runs ``td_link.c``'s decoder cross-compiled for the
Cortex-M4 (``c/td_link_emu.c`` with ``-DTD_EMU_DECODE_ONLY``, ``-Os`` and
``-O2``) in unicorn on the first 64 KB of the stream, and prices every executed
basic block with the Cortex-M4 timing table of :mod:`tinydrive.targets.cycles`
(zero wait states; a branch refill for every block not entered by falling
through): cycles per byte and per frame, and what share of an 80 MHz core
the car's stream at 1,000 lines per second takes.
"""

from __future__ import annotations

import argparse
import os
import random
import statistics
import struct
import subprocess
import tempfile
import time
from pathlib import Path

from tinydrive.link import Command, Decoder, Encoder, Line, Prediction, Sample
from tinydrive.link.native import CDecoder


def car_stream(lines: int, seed: int = 0) -> tuple[bytes, int]:
    """The frames one car sends for ``lines`` lines (see the module docstring), and how many there are."""
    rng = random.Random(seed)
    encoder, out, frames = Encoder(), bytearray(), 0
    for frame_id in range(lines):
        pixels = bytes(rng.randrange(256) for _ in range(143))
        state = rng.randrange(7)
        messages = [Line(frame_id=frame_id, camera=1, exposure_ms=1.0, pixels=pixels),
                    Prediction(frame_id=frame_id, model_version=3, state=state,
                               logits=tuple(rng.randrange(-128, 128) for _ in range(7))),
                    Command(frame_id=frame_id, steering_deg=rng.uniform(-20, 20), speed_m_s=1.2,
                            exposure_ms=rng.uniform(0.5, 4.0), aim_px=rng.uniform(20, 123), state=state,
                            aim_known=1)]
        if frame_id % 10 == 0:
            messages.append(Sample(frame_id=frame_id, car=0, expert_state=state, student_state=(state + 1) % 7,
                                   truth=255, driver=1, exposure_ms=1.0, expert_exposure_ms=2.0,
                                   light_dn_per_ms=90.0, confidence=0.5, pixels=pixels))
        for message in messages:
            out += encoder.encode(message)
            frames += 1
    return bytes(out), frames


def _python(stream: bytes) -> int:
    return len(Decoder().feed(stream))


def _c_messages(stream: bytes) -> int:
    return len(CDecoder().feed(stream))


def _c_codes(stream: bytes) -> int:
    decoder = CDecoder()
    decoder.feed_codes(stream)
    return decoder.stats.accepted


def m4_cycles(stream: bytes, opt: str, folder: Path) -> tuple[int, int]:
    """(Cortex-M4 cycles, instructions) of the emulated decoder's main over ``stream`` (see the module docstring)."""
    import capstone
    import unicorn

    from tinydrive.link.native import C_DIR
    from tinydrive.targets.cycles import BRANCH_REFILL, CODE_BASE, board_emulator, price_block, read_elf
    from tinydrive.targets.firmware import C_DIR as FIRMWARE_C
    from tinydrive.targets.firmware import CPU_FLAGS, cross_compiler

    cc, flags = cross_compiler(), [*CPU_FLAGS, opt, "-ffreestanding", "-std=c99", f"-I{C_DIR}", "-DTD_EMU_DECODE_ONLY"]
    sources = [FIRMWARE_C / "startup.c", C_DIR / "td_link_emu.c", C_DIR / "td_link.c"]
    elf_path = folder / f"emu{opt}.elf"
    subprocess.run([cc, *flags, "-nostdlib", "-T", str(FIRMWARE_C / "link.ld"), *map(str, sources), "-lgcc", "-o",
                    str(elf_path)], check=True)
    elf = read_elf(elf_path)
    symbols = elf.symbols
    uc = board_emulator(elf.segments)
    reset = struct.unpack("<I", bytes(uc.mem_read(CODE_BASE + 4, 4)))[0]
    main, exit_ = symbols["main"] & ~1, symbols["td_exit"] & ~1
    uc.emu_start(reset | 1, main)
    uc.mem_write(symbols["td_emu_input"], stream)
    uc.mem_write(symbols["td_emu_length"], struct.pack("<I", len(stream)))
    md = capstone.Cs(capstone.CS_ARCH_ARM, capstone.CS_MODE_THUMB | capstone.CS_MODE_MCLASS)
    md.detail = True
    priced: dict[tuple[int, int], tuple[int, int]] = {}
    total = {"cycles": 0, "instructions": 0, "next": None}

    def on_block(uc, address, size, _):
        if (address, size) not in priced:
            segments_, _, n, _ = price_block(md, bytes(uc.mem_read(address, size)), address)
            priced[(address, size)] = (sum(c for _, c in segments_), n)
        cycles, n = priced[(address, size)]
        total["cycles"] += cycles + (BRANCH_REFILL if total["next"] != address else 0)
        total["instructions"] += n
        total["next"] = address + size

    uc.hook_add(unicorn.UC_HOOK_BLOCK, on_block)
    uc.emu_start(main | 1, exit_, count=2000 * len(stream))
    return total["cycles"], total["instructions"]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--lines", type=int, default=20_000)
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--m4", action="store_true", help="also count the Cortex-M4 cycles (unicorn)")
    args = parser.parse_args()
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})
    stream, frames = car_stream(args.lines)
    runs = {"Python Decoder.feed": _python, "C, messages to Python": _c_messages, "C batch, verdict codes": _c_codes}
    times: dict[str, list[float]] = {name: [] for name in runs}
    for name, run in runs.items():  # warm-up: the C library's build and load, caches
        assert run(stream) == frames, name
    for _ in range(args.repeats):  # interleaved so that machine load hits all alike
        for name, run in runs.items():
            start = time.perf_counter()
            accepted = run(stream)
            times[name].append(time.perf_counter() - start)
            assert accepted == frames, name
    print(f"one core; {args.lines:,} lines: {frames:,} frames (LINE, PREDICTION, COMMAND, SAMPLE for 1 in 10), "
          f"{len(stream) / 1e6:.2f} MB; median of {args.repeats} repeats")
    medians = {name: statistics.median(t) for name, t in times.items()}
    for name, seconds in medians.items():
        print(f"  {name:<24}: {frames / seconds:>12,.0f} frames/s {len(stream) / seconds / 1e6:>8.2f} MB/s "
              f"(range {frames / max(times[name]):,.0f}-{frames / min(times[name]):,.0f} frames/s)")
    base = medians["Python Decoder.feed"]
    print(f"  C batch / Python: {base / medians['C batch, verdict codes']:.0f}x; "
          f"C with messages / Python: {base / medians['C, messages to Python']:.1f}x")
    if args.m4:
        head = stream[:stream.rindex(0, 0, 65536) + 1]
        head_frames = head.count(0)
        per_line = len(stream) / args.lines  # bytes of the car's stream per camera line
        print(f"Cortex-M4 (unicorn, zero wait states), the first {len(head):,} bytes ({head_frames:,} frames):")
        with tempfile.TemporaryDirectory() as tmp:
            for opt in ("-Os", "-O2"):
                cycles, instructions = m4_cycles(head, opt, Path(tmp))
                print(f"  {opt}: {cycles / len(head):.1f} cycles/byte, {cycles / head_frames:,.0f} cycles/frame, "
                      f"{instructions / len(head):.1f} instructions/byte; the car's stream at 1,000 lines/s "
                      f"({per_line * 1000 / 1e3:.0f} kB/s) takes {cycles / len(head) * per_line * 1000 / 80e6:.1%} "
                      f"of an 80 MHz core")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
