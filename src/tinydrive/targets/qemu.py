"""Running a firmware on QEMU's ``mps2-an386`` Cortex-M4 board (Debian's ``qemu-system-arm``).

``run_qemu(firmware, lines)`` writes the lines where the harness reads them
(``lines.bin`` in a private working directory), boots the ELF with
semihosting, and returns the logits the firmware wrote. A firmware that does
not finish within the time budget is killed and reported, never waited for.
"""

from __future__ import annotations

import shutil
import subprocess
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from tinydrive.errors import TargetError
from tinydrive.states import LINE_WIDTH, NUM_STATES
from tinydrive.targets.firmware import Firmware

QEMU = "qemu-system-arm"
BOARD = "mps2-an386"
#: Seconds a firmware run may take per 1,000 lines before it is stopped (plus a fixed start-up allowance).
SECONDS_PER_1000_LINES = 30.0


def qemu_binary() -> str:
    """Return the path of ``qemu-system-arm``.

    Raises:
        TargetError: it is not installed (says which package to install).
    """
    found = shutil.which(QEMU)
    if found is None:
        raise TargetError(f"{QEMU} not found: install Debian's qemu-system-arm (apt-get install qemu-system-arm)")
    return found


@dataclass(frozen=True)
class QemuRun:
    """What a firmware run gave: the logits and the stack's high-water mark (bytes)."""

    logits: np.ndarray
    stack_bytes: int


def run_qemu(firmware: Firmware, lines: np.ndarray, timeout_s: float | None = None) -> np.ndarray:
    """Run ``firmware`` on ``lines`` ``(N, 143)`` uint8 in QEMU; return the int8 logits ``(N, 7)``.

    Raises:
        TargetError: as :func:`run_firmware`.
    """
    return run_firmware(firmware, lines, timeout_s).logits


def run_firmware(firmware: Firmware, lines: np.ndarray, timeout_s: float | None = None) -> QemuRun:
    """Run ``firmware`` on ``lines`` ``(N, 143)`` uint8 in QEMU; return the logits and the stack used.

    Raises:
        TargetError: no QEMU, the firmware failed (its exit status), hung (the budget named) or
            wrote a different number of logits.
    """
    qemu = qemu_binary()
    lines = np.ascontiguousarray(lines, dtype=np.uint8)
    if lines.ndim != 2 or lines.shape[1] != LINE_WIDTH:
        raise TargetError(f"lines of shape {lines.shape}: expected (N, {LINE_WIDTH})")
    budget = timeout_s if timeout_s is not None else 10.0 + SECONDS_PER_1000_LINES * len(lines) / 1000
    with tempfile.TemporaryDirectory(prefix="tinydrive-qemu-") as tmp:
        work = Path(tmp)
        (work / "lines.bin").write_bytes(lines.tobytes())
        command = [qemu, "-M", BOARD, "-nographic", "-monitor", "none", "-serial", "none",
                   "-semihosting-config", "enable=on,target=native", "-kernel", str(firmware.elf.resolve())]
        try:
            result = subprocess.run(command, cwd=work, capture_output=True, text=True, timeout=budget)
        except subprocess.TimeoutExpired:
            raise TargetError(f"{firmware.elf}: the firmware did not finish within {budget:.0f} s in QEMU "
                              f"({len(lines)} lines); stopped") from None
        if result.returncode != 0:
            raise TargetError(f"{firmware.elf}: the firmware ended with status {result.returncode} in QEMU "
                              f"(2: could not open its files, 3: a fault, 4: a failed write) "
                              f"{result.stderr.strip()[:300]}")
        out = (work / "logits.bin").read_bytes() if (work / "logits.bin").exists() else b""
        stack = (work / "stack.bin").read_bytes() if (work / "stack.bin").exists() else b""
    logits = np.frombuffer(out, dtype=np.int8)
    if logits.size != len(lines) * NUM_STATES:
        raise TargetError(f"{firmware.elf}: wrote {logits.size} logits for {len(lines)} lines, expected "
                          f"{len(lines) * NUM_STATES}")
    if len(stack) != 4:
        raise TargetError(f"{firmware.elf}: did not report its stack high-water mark (stack.bin)")
    return QemuRun(logits=logits.reshape(len(lines), NUM_STATES).copy(), stack_bytes=int.from_bytes(stack, "little"))


__all__ = ["BOARD", "QemuRun", "qemu_binary", "run_firmware", "run_qemu"]
