"""The vehicle's model store as Cortex-M4 firmware in unicorn, and the power-cut test of its updates.

``build_link_firmware(network, out)`` cross-compiles the device's C
(``link/c/td_link.c``, ``td_device.c``, the image interpreters) with the
harness ``targets/c/td_link_harness.c`` into ``out/link.elf``, with the
startup code and linker script of :mod:`tinydrive.targets.firmware`.
:func:`run_device` boots it in unicorn with the model flash as a memory
region of its own (:data:`FLASH_BASE`), given as bytes and read back after the
run, so that it survives a "power cut": the emulator stops, the flash bytes
are kept, RAM and registers go with the emulator, and the next boot is a fresh
emulator with only the flash carried over.

A recording run (``record=True``) hooks every store into the flash: each one
is checked against NOR rules (a 32-bit aligned word; a program only onto an
erased word; erasing only as a whole sector's run of 0xFFFFFFFF words, in
order, with no program in between) and listed with the index of the
instruction that made it. Since a cut after instruction N leaves the flash as
the last store at or before N left it, the initial flash and the flash after
each store that changed it are every state a cut can leave;
:func:`power_cut_sweep` reboots each (or a sample) and checks what the device
then runs, and checks the equivalence itself by stopping fresh runs after N
instructions (``emu_start(..., count=N)``) for a sample of N.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from tinydrive.deploy.csource import copy_c_sources
from tinydrive.errors import TargetError
from tinydrive.link.device import FLASH_BYTES, SECTOR_BYTES, SLOT_MAGIC, device_sources, header_offset, image_offset
from tinydrive.link.messages import NO_SLOT
from tinydrive.states import LINE_WIDTH, NUM_STATES
from tinydrive.targets.cycles import CODE_BASE, _emulation_modules, board_emulator, read_elf
from tinydrive.targets.firmware import C_DIR, CPU_FLAGS, cross_compiler

#: Where the model flash is mapped (the K64's FlexNVM address; any region apart from code and RAM would do).
FLASH_BASE = 0x10000000
#: The harness's I/O block in RAM (td_link_harness.c: td_harness_io, then the receive and transmit buffers).
IO_BASE = 0x20200000
RX_OFFSET, RX_BYTES = 0x1000, 0x100000
TX_OFFSET, TX_BYTES = RX_OFFSET + RX_BYTES, 0x40000
MODE_FEED, MODE_BOOT = 1, 2
#: Instructions a run may take before it is stopped as runaway.
BUDGET = 400_000_000
ERASED = 0xFFFFFFFF
_SYS_EXIT_EXTENDED, _EXCP_BKPT = 0x20, 7
HARNESS = "td_link_harness.c"
#: The model flash as a memory region (shared with the accelerator firmware).
FLASH_HEADER = "td_flash_m4.h"


@dataclass(frozen=True)
class LinkFirmware:
    """A built device firmware: its ELF, the network whose layer table it accepts, its loadable segments."""

    elf: Path
    network: str
    segments: tuple[tuple[int, bytes], ...]
    stack: int
    reset: int


def compile_device_firmware(network: str, out: str | Path, main_source: str, elf_name: str, opt: str,
                            defines: list[str], flash_base: int, extra_sources: tuple[Path, ...] = ()) -> Path:
    """Cross-compile a firmware around the link's device code for ``network``: ``main_source`` (in
    ``targets/c``) with the startup, the linker script and the model flash at ``flash_base``, into
    ``out/elf_name``; return the ELF's path.

    Raises:
        TargetError: no cross compiler, or the build failed (its first lines of error output quoted).
        ModelError: an unknown network.
    """
    import subprocess

    cc = cross_compiler()
    out = Path(out)
    src = out / "src"
    src.mkdir(parents=True, exist_ok=True)
    copy_c_sources(C_DIR, ["link.ld", "startup.c", main_source, FLASH_HEADER, "td_uart.h", "td_semihost_exit.h"], src)
    sources, includes = device_sources(network, src)
    elf = out / elf_name
    command = [cc, *CPU_FLAGS, opt, "-std=c99", "-ffreestanding", "-nostdlib", "-Wall", "-Wextra",
               "-ffunction-sections", "-fdata-sections", "-Wl,--gc-sections", "-T", str(src / "link.ld"), *includes,
               f"-DTD_FLASH_BASE=0x{flash_base:08X}u", *defines, str(src / "startup.c"), str(src / main_source),
               *map(str, sources), *map(str, extra_sources), "-lgcc", "-o", str(elf)]
    result = subprocess.run(command, capture_output=True, text=True)
    if result.returncode != 0:
        raise TargetError(f"{network}: the firmware build ({main_source}) failed: {result.stderr.strip()[:800]}")
    return elf


def build_link_firmware(network: str, out: str | Path, opt: str = "-O2") -> LinkFirmware:
    """Cross-compile the device firmware for ``network`` into ``out/link.elf``.

    Raises:
        TargetError: no cross compiler, or the build failed (its first lines of error output quoted).
        ModelError: an unknown network.
    """
    elf = compile_device_firmware(network, out, HARNESS, "link.elf", opt, [f"-DTD_HARNESS_IO=0x{IO_BASE:08X}u"],
                                  FLASH_BASE)
    segments = read_elf(elf).segments
    code = dict(segments).get(CODE_BASE, b"")
    if len(code) < 8:
        raise TargetError(f"{elf}: no vector table at 0x{CODE_BASE:x}")
    return LinkFirmware(elf=elf, network=network, segments=tuple(segments),
                        stack=int.from_bytes(code[0:4], "little"), reset=int.from_bytes(code[4:8], "little"))


@dataclass(frozen=True)
class FlashStore:
    """One store into the flash: the instruction that made it (1 = the first executed), where, what."""

    instruction: int
    offset: int
    value: int
    previous: int


@dataclass
class DeviceRun:
    """What one run of the firmware left: its exit status (``"stopped"``: it was cut), the flash, what it
    sent, what it reported (active slot, version, image size and CRC, the line's state and logits), and, for a
    recording run, its instructions and flash stores."""

    status: int | str
    flash: bytes
    tx: bytes = b""
    slot: int = NO_SLOT
    version: int = 0
    size: int = 0
    image_crc: int = 0
    state: int = -1
    logits: np.ndarray = field(default_factory=lambda: np.zeros(NUM_STATES, np.int8), repr=False)
    instructions: int | None = None
    stores: list[FlashStore] | None = None


class _Recorder:
    """The hooks of a recording run: every instruction counted (a code hook, as unicorn's own ``count`` counts
    them), each flash store listed with the index of the instruction making it and checked against NOR rules."""

    def __init__(self, flash: bytes):
        self.shadow = bytearray(flash)
        self.count = 0
        self.stores: list[FlashStore] = []
        self.erase_next: int | None = None
        self.violations: list[str] = []

    def on_code(self, _uc, _address, _size, _user):
        self.count += 1

    def on_write(self, uc, _access, address, size, value, _user):
        instruction = self.count  # the code hook has counted the storing instruction already
        offset = address - FLASH_BASE
        if size != 4 or offset % 4:
            self.violations.append(f"a {size}-byte store at flash offset 0x{offset:x} (instruction {instruction}): "
                                   "the flash takes aligned 32-bit words")
            return
        value &= 0xFFFFFFFF
        previous = int.from_bytes(self.shadow[offset:offset + 4], "little")
        if value == ERASED:
            if offset % SECTOR_BYTES == 0:
                if self.erase_next is not None:
                    self.violations.append(f"an erase of sector 0x{offset:x} began before the erase ending at "
                                           f"0x{self.erase_next:x} finished (instruction {instruction})")
            elif offset != self.erase_next:
                self.violations.append(f"0xFFFFFFFF stored at 0x{offset:x} outside a sector erase (instruction "
                                       f"{instruction}): NOR flash cannot erase one word")
            self.erase_next = None if (offset + 4) % SECTOR_BYTES == 0 else offset + 4
        else:
            if self.erase_next is not None:
                self.violations.append(f"a program at 0x{offset:x} during the erase of the sector of "
                                       f"0x{self.erase_next:x} (instruction {instruction})")
            if previous != ERASED:
                self.violations.append(f"a program of 0x{value:08x} onto 0x{offset:x} holding 0x{previous:08x}, not "
                                       f"erased (instruction {instruction})")
        self.shadow[offset:offset + 4] = value.to_bytes(4, "little")
        self.stores.append(FlashStore(instruction, offset, value, previous))


def run_device(firmware: LinkFirmware, flash: bytes, stream: bytes = b"", boot_only: bool = False,
               line: np.ndarray | None = None, count: int | None = None, record: bool = False) -> DeviceRun:
    """Boot ``firmware`` in a fresh unicorn Cortex-M4 with ``flash`` (:data:`FLASH_BYTES`) and zeroed RAM; feed it
    ``stream`` (unless ``boot_only``); run ``line`` through the active model when given; stop after ``count``
    instructions when given (a power cut). Returns the flash as the run left it and what the firmware reported.

    Raises:
        TargetError: unicorn or capstone missing, a flash of the wrong size, a stream over the receive buffer,
            the firmware faulted or ran away, or (recording) broke a NOR rule (each violation named).
    """
    _capstone, unicorn, A = _emulation_modules()
    if len(flash) != FLASH_BYTES:
        raise TargetError(f"a flash of {len(flash)} bytes, expected {FLASH_BYTES}")
    if len(stream) > RX_BYTES:
        raise TargetError(f"a received stream of {len(stream)} bytes, over the harness's {RX_BYTES}")
    uc = board_emulator(list(firmware.segments), ((FLASH_BASE, FLASH_BYTES),))
    uc.mem_write(FLASH_BASE, bytes(flash))
    words = [MODE_BOOT if boot_only else MODE_FEED, len(stream), 0, 0 if line is None else 1]
    uc.mem_write(IO_BASE, b"".join(w.to_bytes(4, "little") for w in words))
    if line is not None:
        pixels = np.ascontiguousarray(line, dtype=np.uint8)
        if pixels.shape != (LINE_WIDTH,):
            raise TargetError(f"line of shape {pixels.shape}: expected ({LINE_WIDTH},)")
        uc.mem_write(IO_BASE + 44, pixels.tobytes())
    if stream and not boot_only:
        uc.mem_write(IO_BASE + RX_OFFSET, bytes(stream))
    status: list[int | str] = []

    def on_interrupt(uc_, intno, _user):
        pc = uc_.reg_read(A.UC_ARM_REG_PC)
        if intno == _EXCP_BKPT and bytes(uc_.mem_read(pc, 2)) == b"\xab\xbe" and \
                uc_.reg_read(A.UC_ARM_REG_R0) == _SYS_EXIT_EXTENDED:
            block = uc_.reg_read(A.UC_ARM_REG_R1)
            status.append(int.from_bytes(uc_.mem_read(block + 4, 4), "little"))
        else:
            status.append(f"fault (exception {intno} at 0x{pc:x})")
        uc_.emu_stop()

    uc.hook_add(unicorn.UC_HOOK_INTR, on_interrupt)
    recorder = None
    if record:
        recorder = _Recorder(flash)
        uc.hook_add(unicorn.UC_HOOK_CODE, recorder.on_code)
        uc.hook_add(unicorn.UC_HOOK_MEM_WRITE, recorder.on_write, begin=FLASH_BASE, end=FLASH_BASE + FLASH_BYTES - 1)
    uc.reg_write(A.UC_ARM_REG_SP, firmware.stack)
    try:
        uc.emu_start(firmware.reset | 1, 0xFFFFFFFF, count=count if count is not None else BUDGET)
    except unicorn.UcError as exc:
        pc = uc.reg_read(A.UC_ARM_REG_PC)
        raise TargetError(f"{firmware.elf}: the device faulted in unicorn at 0x{pc:x} ({exc})") from None
    if recorder is not None and recorder.violations:
        raise TargetError(f"{firmware.elf}: the device broke the flash's NOR rules: " + "; ".join(recorder.violations[:5]))
    run = DeviceRun(status=status[0] if status else "stopped", flash=bytes(uc.mem_read(FLASH_BASE, FLASH_BYTES)))
    if recorder is not None:
        run.instructions, run.stores = recorder.count, recorder.stores
    if count is None and run.status != 0:
        raise TargetError(f"{firmware.elf}: the device ended with status {run.status!r} in unicorn"
                          + (" (out of its instruction budget)" if run.status == "stopped" else ""))
    if run.status == 0:
        io = bytes(uc.mem_read(IO_BASE, 44))
        w = [int.from_bytes(io[i:i + 4], "little") for i in range(0, 36, 4)]
        run.tx = bytes(uc.mem_read(IO_BASE + TX_OFFSET, w[2])) if w[2] else b""
        run.slot, run.version, run.size, run.image_crc = w[4], w[5], w[6], w[7]
        run.state = int.from_bytes(io[32:36], "little", signed=True)
        run.logits = np.frombuffer(io[36:36 + NUM_STATES], np.int8).copy()
    return run


# ---- the power-cut test --------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Model:
    """A model the flash may hold: its version and image."""

    version: int
    image: bytes


def states_after(flash: bytes, stores: list[FlashStore]) -> list[tuple[int, int]]:
    """The distinct flash states a cut can leave, as ``(store index, instruction)``: ``(-1, 0)`` the flash before
    any store, then each store that changed the flash (a store of what a word already held leaves the same
    state as the store before it)."""
    out = [(-1, 0)]
    for i, store in enumerate(stores):
        if store.value != store.previous:
            out.append((i, store.instruction))
    return out


def flash_at(flash: bytes, stores: list[FlashStore], upto: int) -> bytearray:
    """The flash after stores ``0..upto`` (``upto`` = -1: none) applied to ``flash``."""
    out = bytearray(flash)
    for store in stores[:upto + 1]:
        out[store.offset:store.offset + 4] = store.value.to_bytes(4, "little")
    return out


def check_boot(firmware: LinkFirmware, flash: bytes, models: tuple[Model, ...]) -> DeviceRun:
    """Reboot ``flash`` in a fresh emulator; return the run when the device chose a slot whose image is
    byte for byte one of ``models`` (the version its header gives matching).

    Raises:
        TargetError: no slot chosen, a version that is none of the models', an image that is not that model's
            bytes (a mix), or a boot that wrote the flash.
    """
    run = run_device(firmware, flash, boot_only=True)
    if run.slot == NO_SLOT:
        raise TargetError("the device booted with no valid model")
    model = next((m for m in models if m.version == run.version), None)
    if model is None:
        raise TargetError(f"the device booted version {run.version} from slot {run.slot}: none of "
                          f"{[m.version for m in models]}")
    start = image_offset(run.slot)
    if run.size != len(model.image) or flash[start:start + run.size] != model.image:
        raise TargetError(f"the device booted version {run.version} from slot {run.slot}, but the slot's "
                          f"{run.size} bytes are not that model's image ({len(model.image)} bytes)")
    if run.flash != bytes(flash):
        raise TargetError("booting wrote the flash")
    return run


@dataclass
class PowerCutReport:
    """What a power-cut sweep did: the run's instructions and flash stores, the distinct states a cut can leave,
    how many were rebooted and what booted (runs per version), the literal cuts (``count=N``) that matched, the
    instruction of the commit (of the last store for a run that commits nothing), and the time."""

    what: str
    instructions: int
    stores: int
    states: int
    rebooted: int
    booted: dict[int, int]
    literal_cuts: int
    commit_instruction: int
    seconds: float

    def to_json(self) -> dict:
        """Every figure, JSON-ready."""
        return {"what": self.what, "instructions": self.instructions, "stores": self.stores, "states": self.states,
                "rebooted": self.rebooted, "booted": {str(k): v for k, v in self.booted.items()},
                "literal_cuts": self.literal_cuts, "commit_instruction": self.commit_instruction,
                "seconds": round(self.seconds, 2)}


def _sample(states: list[tuple[int, int]], commit: int, near: int, spread: int) -> list[int]:
    """Indices into ``states``: the first and last, ``near`` either side of the commit's (or of the state of the
    last change before it), ``spread`` evenly."""
    at = max(i for i, (store, _n) in enumerate(states) if store <= commit)
    chosen = {0, len(states) - 1, *range(max(0, at - near), min(len(states), at + near + 1))}
    chosen |= {int(round(v)) for v in np.linspace(0, len(states) - 1, spread)} if spread else set()
    return sorted(chosen)


def power_cut_sweep(firmware: LinkFirmware, flash: bytes, stream: bytes, before: Model, after: Model | None,
                    others: tuple[Model, ...] = (), what: str = "", every: bool = True, near: int = 40,
                    spread: int = 60, literal: int = 12, seed: int = 0) -> PowerCutReport:
    """Run ``stream`` once on ``flash`` recording the flash stores; reboot every distinct state a cut can leave
    (``every``) or those near the commit plus an even sample; check each boots ``before``, ``after`` or one of
    ``others`` (a model in the other slot that may still be there), byte for byte, and that the final state
    boots ``after`` (``after`` None: a run that must commit nothing, such as a refused image, whose every state
    boots ``before``); then stop fresh runs after N instructions and check the flash each leaves is the state the
    stores predict, for N at the first store and at the commit (and one before each), ``literal`` random N, and
    (``every``) the first instruction of every state and the one before it.

    Raises:
        TargetError: a state booted none or a mix, the final state did not run ``after``, a literal cut left
            another flash than predicted, or a NOR rule was broken.
    """
    started = time.perf_counter()
    recording = run_device(firmware, flash, stream, record=True)
    stores = recording.stores or []
    states = states_after(flash, stores)
    commits = [i for i, s in enumerate(stores) if s.value == SLOT_MAGIC and s.offset % SECTOR_BYTES == 24
               and s.offset < 2 * SECTOR_BYTES]
    if after is not None and not commits:
        raise TargetError(f"{what}: the run wrote no slot header's magic (no commit)")
    if after is None and commits:
        raise TargetError(f"{what}: the run committed a slot header (store {commits[-1]}) it should not have")
    if not stores:
        raise TargetError(f"{what}: the run stored nothing into the flash")
    commit = commits[-1] if commits else len(stores) - 1
    chosen = range(len(states)) if every else _sample(states, commit, near, spread)
    booted: dict[int, int] = {}
    models = (before, *([after] if after is not None else []), *others)
    running = bytearray(flash)
    applied = -1
    for index in chosen:
        store_index = states[index][0]
        for store in stores[applied + 1:store_index + 1]:
            running[store.offset:store.offset + 4] = store.value.to_bytes(4, "little")
        applied = max(applied, store_index)
        try:
            run = check_boot(firmware, bytes(running), models)
        except TargetError as exc:
            raise TargetError(f"{what}: a cut after instruction {states[index][1]} (flash store {store_index}): "
                              f"{exc}") from None
        booted[run.version] = booted.get(run.version, 0) + 1
    final = check_boot(firmware, recording.flash, models)
    expected = (after or before).version
    if final.version != expected:
        raise TargetError(f"{what}: after the whole run the device boots version {final.version}, not {expected}")
    rng = np.random.default_rng(seed)
    commit_n = stores[commit].instruction
    cuts = {commit_n, commit_n - 1, stores[0].instruction, stores[0].instruction - 1}
    cuts |= {int(n) for n in rng.integers(1, recording.instructions + 1, literal)}
    if every:  # each state's first instruction and the one before it: the edges of every interval of N
        cuts |= {n for _store, first in states[1:] for n in (first, first - 1)}
    for n in sorted(cuts):
        cut = run_device(firmware, flash, stream, count=n)
        upto = max((i for i, s in enumerate(stores) if s.instruction <= n), default=-1)
        if cut.flash != bytes(flash_at(flash, stores, upto)):
            raise TargetError(f"{what}: stopped after instruction {n}, the flash is not the state after store "
                              f"{upto} (instruction {stores[upto].instruction if upto >= 0 else 0})")
    return PowerCutReport(what=what, instructions=recording.instructions or 0, stores=len(stores),
                          states=len(states), rebooted=len(chosen), booted=booted, literal_cuts=len(cuts),
                          commit_instruction=commit_n, seconds=time.perf_counter() - started)


__all__ = ["DeviceRun", "FLASH_BASE", "FlashStore", "LinkFirmware", "Model", "PowerCutReport", "build_link_firmware",
           "check_boot", "flash_at", "header_offset", "power_cut_sweep", "run_device", "states_after"]
