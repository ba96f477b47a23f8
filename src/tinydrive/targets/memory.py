"""What a firmware needs of a board's memory: ROM and RAM from the ELF and the run, and whether it fits.

ROM is what the image stores in flash: the vector table, ``.text``,
``.rodata`` (weights and requantization tables) and the load image of
``.data``. RAM is ``.data`` + ``.bss`` (activations, scratch) + the stack's
high-water mark measured by the run, without the harness's I/O buffers
(``td_lines``, ``td_logits``: on a car the line comes from the camera driver).
"""

from __future__ import annotations

import shutil
import subprocess
from dataclasses import dataclass

from tinydrive.errors import ConfigError, TargetError
from tinydrive.targets.firmware import Firmware

#: Boards a firmware is checked against: flash and SRAM bytes (clocks and wait states: tinydrive.targets.constants).
#: STM32L476: 1 MB flash, 128 KB SRAM (96 KB SRAM1 + 32 KB SRAM2) (ST datasheet DS10198);
#: NXP K64F (MK64FN1M0VLL12): 1 MB flash, 256 KB SRAM (NXP K64P144M120SF5 data sheet).
BOARDS = {
    "stm32l476": {"flash_bytes": 1024 * 1024, "sram_bytes": 128 * 1024},
    "k64f": {"flash_bytes": 1024 * 1024, "sram_bytes": 256 * 1024},
}
#: The harness's I/O buffers (not part of the model's RAM on a car).
HARNESS_SYMBOLS = ("td_lines", "td_logits")
_ROM_SECTIONS = (".vectors", ".text", ".rodata", ".ARM.exidx", ".data")
_RAM_SECTIONS = (".data", ".bss")


@dataclass(frozen=True)
class Memory:
    """A firmware's memory needs in bytes."""

    rom_bytes: int
    static_ram_bytes: int
    stack_bytes: int
    harness_bytes: int

    @property
    def ram_bytes(self) -> int:
        """Static RAM + stack, the harness's I/O buffers excluded."""
        return self.static_ram_bytes + self.stack_bytes

    def fits(self, board: str) -> bool:
        """Return whether the firmware fits ``board``'s flash and SRAM.

        Raises:
            ConfigError: an unknown board (the known ones listed).
        """
        spec = board_spec(board)
        return self.rom_bytes <= spec["flash_bytes"] and self.ram_bytes <= spec["sram_bytes"]


def board_spec(board: str) -> dict[str, int]:
    """Return a board's flash, SRAM and clock.

    Raises:
        ConfigError: an unknown board (the known ones listed).
    """
    if board not in BOARDS:
        raise ConfigError(f"board {board!r}: expected one of {', '.join(BOARDS)}")
    return BOARDS[board]


def _tool(name: str) -> str:
    found = shutil.which(name)
    if found is None:
        raise TargetError(f"{name} not found: install Debian's binutils-arm-none-eabi")
    return found


def firmware_memory(firmware: Firmware, stack_bytes: int) -> Memory:
    """Return the ROM and RAM of ``firmware`` (sections from ``arm-none-eabi-size -A``, the harness's buffers
    from ``arm-none-eabi-nm``) with the measured ``stack_bytes``.

    Raises:
        TargetError: binutils missing or the ELF unreadable.
    """
    result = subprocess.run([_tool("arm-none-eabi-size"), "-A", str(firmware.elf)], capture_output=True, text=True)
    if result.returncode != 0:
        raise TargetError(f"{firmware.elf}: arm-none-eabi-size failed: {result.stderr.strip()[:300]}")
    sections: dict[str, int] = {}
    for line in result.stdout.splitlines():
        parts = line.split()
        if len(parts) == 3 and parts[1].isdigit():
            sections[parts[0]] = int(parts[1])
    result = subprocess.run([_tool("arm-none-eabi-nm"), "-S", str(firmware.elf)], capture_output=True, text=True)
    if result.returncode != 0:
        raise TargetError(f"{firmware.elf}: arm-none-eabi-nm failed: {result.stderr.strip()[:300]}")
    harness = 0
    for line in result.stdout.splitlines():
        parts = line.split()
        if len(parts) == 4 and parts[3] in HARNESS_SYMBOLS:
            harness += int(parts[1], 16)
    rom = sum(sections.get(name, 0) for name in _ROM_SECTIONS)
    ram = sum(sections.get(name, 0) for name in _RAM_SECTIONS) - harness
    return Memory(rom_bytes=rom, static_ram_bytes=ram, stack_bytes=int(stack_bytes), harness_bytes=harness)


__all__ = ["BOARDS", "HARNESS_SYMBOLS", "Memory", "board_spec", "firmware_memory"]
