"""The car's application for the boards a team owns: the FRDM-K64F and the NUCLEO-L476RG, a one-board car.

``build_board(model, settings, board, out)`` builds ``td_controller.c`` for the board with the student
beside it (``TD_ONE_BOARD``: the int8 model compiled in with our DSP kernels, :mod:`tinydrive.targets.dsp`,
instead of an accelerator over a cable), the board's linker script and startup (its flash configuration
field and watchdog), and its UARTs: the world link (the camera's LINEs in, COMMANDs out: on the bench a
replayed stream, on a car the camera's ADC and the servo's PWM) and the PC link on the UART its debug
probe exposes as a serial port (SAMPLEs out). It writes ``controller.elf`` and ``controller.bin`` (to
flash, for example with ``pyocd flash -t k64f controller.bin`` or ``pyocd flash -t stm32l476rg
controller.bin``).

No board is here: :func:`run_board` boots an image in unicorn with the board's memory map and a
register-level model of its UARTs (the reference manuals' registers, cited in ``targets/c/td_hal_*.h``),
feeds the world link a recorded stream of LINEs, and returns what the firmware sent on each link. Unicorn
has no NVIC: the firmware's idle loop drains the UARTs (as its receive interrupt does on the board), and
the model takes SysTick's exception itself between basic blocks (the frame pushed and popped as the core
does), counting one cycle an instruction, about.
"""

from __future__ import annotations

import subprocess
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from tinydrive.car.firmware import ControllerSettings, car_header, compile_controller
from tinydrive.deploy.csource import copy_c_sources
from tinydrive.errors import ConfigError, TargetError
from tinydrive.expert.cva import CVA
from tinydrive.targets.cva_c import CVA_HEADER, CVA_SOURCE, cva_header
from tinydrive.targets.cycles import read_elf
from tinydrive.targets.firmware import C_DIR, cross_compiler


@dataclass(frozen=True)
class Uart:
    """A UART of the board model: its base, its register family (``"k64"``: the K64's 8-bit UART,
    ``"stm32"``: the STM32L4's USART) and the link it carries."""

    base: int
    family: str
    link: str


@dataclass(frozen=True)
class BoardSpec:
    """A board the car's application is built for.

    Attributes:
        name: the board (``frdm-k64f``, ``nucleo-l476rg``); mcu: its microcontroller's key in
            :mod:`tinydrive.targets.constants`; pyocd: pyocd's target name.
        hal, linker: the board layer and linker script in ``targets/c``.
        memory: (base, size) of its flash and RAMs; peripherals: the register pages the firmware touches
            that are plain memory in the model (clock gates, pins, watchdog, SysTick); uarts: the UARTs.
        flash: where the image and its vector table start.
    """

    name: str
    mcu: str
    pyocd: str
    hal: str
    linker: str
    flash: int
    memory: tuple[tuple[int, int], ...]
    peripherals: tuple[int, ...]
    uarts: tuple[Uart, ...] = field(default_factory=tuple)


#: The boards (registers: NXP K64P144M120SF5RM rev. 2; ST RM0351 rev. 9; see the td_hal_*.h files).
BOARDS = {
    "frdm-k64f": BoardSpec(
        name="frdm-k64f", mcu="k64f", pyocd="k64f", hal="td_hal_frdm_k64f.h", linker="frdm_k64f.ld", flash=0x0,
        memory=((0x00000000, 0x100000), (0x1FFF0000, 0x10000), (0x20000000, 0x30000)),
        peripherals=(0x40048000, 0x4004A000, 0x4004B000, 0x40052000, 0xE000E000),
        uarts=(Uart(0x4006B000, "k64", "world"), Uart(0x4006A000, "k64", "pc"))),
    "nucleo-l476rg": BoardSpec(
        name="nucleo-l476rg", mcu="stm32l476", pyocd="stm32l476rg", hal="td_hal_nucleo_l476rg.h",
        linker="nucleo_l476rg.ld", flash=0x08000000,
        memory=((0x08000000, 0x100000), (0x20000000, 0x18000), (0x10000000, 0x8000)),
        peripherals=(0x40021000, 0x48000000, 0xE000E000),
        uarts=(Uart(0x40013800, "stm32", "world"), Uart(0x40004400, "stm32", "pc"))),
}


#: The board layers and linker scripts in ``targets/c`` (beside the controller's sources).
BOARD_SOURCES = tuple(name for spec in BOARDS.values() for name in (spec.hal, spec.linker))


@dataclass(frozen=True)
class BoardFirmware:
    """A built board image: the ELF, the raw image to flash, the board and the network built in."""

    elf: Path
    bin: Path
    board: str
    network: str
    settings: ControllerSettings


def board_spec(board: str) -> BoardSpec:
    """The board called ``board``.

    Raises:
        ConfigError: an unknown board (the known ones named).
    """
    if board not in BOARDS:
        raise ConfigError(f"board {board!r}: expected one of {', '.join(BOARDS)}")
    return BOARDS[board]


def build_board(model, settings: ControllerSettings, board: str, out: str | Path, opt: str = "-O2") -> BoardFirmware:
    """Build the one-board car for ``board`` with ``model`` (a :class:`~tinydrive.quant.model.QuantModel`)
    built in: ``out/controller.elf`` and ``out/controller.bin``.

    Raises:
        ConfigError: an unknown board.
        ModelError: a model the DSP kernels do not cover.
        TargetError: no cross compiler, or the build failed (its first lines of error output quoted).
    """
    from tinydrive.targets.dsp import export_dsp_c

    spec = board_spec(board)
    cc = cross_compiler()
    out = Path(out)
    src = out / "src"
    src.mkdir(parents=True, exist_ok=True)
    copy_c_sources(C_DIR, ["td_controller.c", "startup.c", CVA_SOURCE, spec.hal, spec.linker], src)
    (src / CVA_HEADER).write_text(cva_header(CVA(1, settings.drive.cva), flat_field=False))
    (src / "td_car_config.h").write_text(car_header(settings))
    student, entry = export_dsp_c(model, src / "student")
    elf = compile_controller(cc, src, spec.linker,
                             ["-DTD_BOARD_EARLY", f'-DTD_HAL="{spec.hal}"', f"-DTD_STUDENT_RUN={entry}",
                              "-DTD_MARK(name)=", f"-I{src / 'student'}"], [student], out / "controller.elf",
                             opt, board + ": the controller")
    image = out / "controller.bin"
    objcopy = str(Path(cc).with_name(Path(cc).name.replace("gcc", "objcopy")))
    result = subprocess.run([objcopy, "-O", "binary", str(elf), str(image)], capture_output=True, text=True)
    if result.returncode != 0:
        raise TargetError(f"{board}: objcopy failed: {result.stderr.strip()[:400]}")
    return BoardFirmware(elf=elf, bin=image, board=board, network=model.model, settings=settings)


def _built_expert(settings: ControllerSettings) -> dict[str, Any]:
    """The expert the controller is built with, as car.json records it: every threshold and rule, the flat
    field null (the firmware measures it on the white target at start-up; a calibration's gains are not built
    in)."""
    return replace(settings.drive.cva, flat_field=None).to_json()


def build_car(model, settings: ControllerSettings, board: str, out: str | Path) -> dict:
    """``tinydrive car build``: the emulated car's two images (``board="mps2-an386"``: ``out/controller``,
    ``out/accelerator``, the model's image ``out/model.img``) or the one-board car for a real board; writes
    and returns ``out/car.json`` (the files, the settings, how to flash).

    Raises:
        ConfigError: an unknown board. StorageError: ``out`` cannot be claimed. TargetError: a build failed.
    """
    from tinydrive.link.image import model_image
    from tinydrive.storage import claim_folder, write_json
    from tinydrive.targets.accelerator import build_accelerator

    if board != "mps2-an386":
        spec = board_spec(board)
    out = Path(out)
    result = {"network": model.model, "driver": settings.driver, "rule": settings.rule, "stride": settings.stride,
              "board": board, "expert": _built_expert(settings)}
    with claim_folder(out):
        if board == "mps2-an386":
            from tinydrive.car.firmware import build_controller

            controller = build_controller(settings, out / "controller")
            accelerator = build_accelerator(model.model, out / "accelerator", car=True)
            (out / "model.img").write_bytes(model_image(model))
            result.update(controller=str(controller.elf), accelerator=str(accelerator.elf),
                          model_image=str(out / "model.img"))
        else:
            firmware = build_board(model, settings, board, out)
            result.update(controller=str(firmware.elf), bin=str(firmware.bin),
                          flash=f"pyocd flash -t {spec.pyocd} {firmware.bin}")
        write_json(out / "car.json", result)
    return result


@dataclass
class _UartModel:
    uart: Uart
    rx: bytearray
    tx: bytearray = field(default_factory=bytearray)
    registers: dict[int, int] = field(default_factory=dict)
    position: int = 0

    def pending(self) -> bool:
        return self.position < len(self.rx)

    def read(self, offset: int) -> int:
        if self.uart.family == "k64":  # S1 0x4: TDRE | TC, RDRF when a byte waits; D 0x7: the byte
            if offset == 0x4:
                return 0xC0 | (0x20 if self.pending() else 0)
            if offset == 0x7:
                return self._pop()
        else:  # ISR 0x1C: TXE | TC, RXNE when a byte waits; RDR 0x24: the byte
            if offset == 0x1C:
                return 0xC0 | (0x20 if self.pending() else 0)
            if offset == 0x24:
                return self._pop()
        return self.registers.get(offset, 0)

    def write(self, offset: int, value: int) -> None:
        if (self.uart.family == "k64" and offset == 0x7) or (self.uart.family == "stm32" and offset == 0x28):
            self.tx.append(value & 0xFF)
        else:
            self.registers[offset] = value

    def _pop(self) -> int:
        if not self.pending():
            return 0
        self.position += 1
        return self.rx[self.position - 1]


class _SysTick:
    """SysTick at register level (ARMv7-M Architecture Reference Manual, B3.3: SYST_CSR 0xE000E010 with ENABLE
    bit 0, TICKINT bit 1, COUNTFLAG bit 16; SYST_RVR 0xE000E014; SYST_CVR 0xE000E018), counting down one a
    cycle (an instruction in the model), its exception (15) taken between basic blocks while PRIMASK is clear:
    the basic frame pushed as the core pushes it, EXC_RETURN 0xFFFFFFF9 in LR, and the frame popped again
    when the handler returns there. The rest of the System Control Space is plain memory."""

    CSR, RVR, CVR = 0x010, 0x014, 0x018
    RETURN = 0xFFFFFFF9

    def __init__(self) -> None:
        self.registers: dict[int, int] = {}
        self.csr = self.rvr = 0
        self.count = 0  # cycles since the counter was last reloaded
        self.flag = False  # COUNTFLAG: the counter wrapped since CSR was last read
        self.taken = 0

    def read(self, offset: int, size: int) -> int:
        if offset == self.CSR:
            value = self.csr | (0x10000 if self.flag else 0)
            self.flag = False
            return value
        if offset == self.RVR:
            return self.rvr
        if offset == self.CVR:
            return (self.rvr - self.count % (self.rvr + 1)) if self.rvr else 0
        return int.from_bytes(bytes(self.registers.get(offset + i, 0) for i in range(size)), "little")

    def write(self, offset: int, size: int, value: int) -> None:
        if offset == self.CSR:
            self.csr = value & 0x7
        elif offset == self.RVR:
            self.rvr = value & 0xFFFFFF
        elif offset == self.CVR:
            self.count = 0
        else:
            for i in range(size):
                self.registers[offset + i] = (value >> (8 * i)) & 0xFF

    def advance(self, cycles: int) -> bool:
        """Count ``cycles`` down; whether the counter wrapped with its interrupt enabled."""
        if not self.csr & 1 or not self.rvr:
            return False
        before = self.count // (self.rvr + 1)
        self.count += cycles
        wrapped = self.count // (self.rvr + 1) > before
        if wrapped:
            self.flag = True
        return wrapped and bool(self.csr & 2)


@dataclass
class BoardRun:
    """What a board image sent on each link (``sent["world"]``, ``sent["pc"]``), and how many SysTick
    interrupts it took."""

    sent: dict[str, bytes]
    systick_interrupts: int


def run_board(firmware: BoardFirmware, world: bytes, pc: bytes = b"",
              max_instructions: int = 2_000_000_000) -> BoardRun:
    """Boot ``firmware`` in unicorn with its board's memory map and UART models, feed the world link
    ``world`` (and the PC link ``pc``), run until it has taken every byte and sleeps; return what it sent on
    each link and the SysTick interrupts it took (:class:`BoardRun`).

    Raises:
        TargetError: unicorn missing, the firmware faulted, or it did not finish within the budget.
    """
    from tinydrive.targets.cycles import _emulation_modules

    _capstone, unicorn, A = _emulation_modules()
    spec = board_spec(firmware.board)
    elf = read_elf(firmware.elf)
    idle = elf.symbols.get("td_hal_idle")
    if idle is None:
        raise TargetError(f"{firmware.elf}: no td_hal_idle: not a board image of the car")
    uc = unicorn.Uc(unicorn.UC_ARCH_ARM, unicorn.UC_MODE_THUMB | unicorn.UC_MODE_MCLASS)
    uc.ctl_set_cpu_model(A.UC_CPU_ARM_CORTEX_M4)
    for base, size in spec.memory:
        uc.mem_map(base, size)
    for page in spec.peripherals:
        if page != 0xE000E000:
            uc.mem_map(page, 0x1000)
    systick = _SysTick()
    uc.mmio_map(0xE000E000, 0x1000, lambda _uc, offset, size, _d: systick.read(offset, size), None,
                lambda _uc, offset, size, value, _d: systick.write(offset, size, value), None)
    inputs = {"world": world, "pc": pc}
    models = {u.link: _UartModel(u, bytearray(inputs[u.link])) for u in spec.uarts}
    for model in models.values():
        page = model.uart.base & ~0xFFF
        low = model.uart.base - page

        def read(_uc, offset, _size, _data, model=model, low=low):
            return model.read(offset - low)

        def write(_uc, offset, _size, value, _data, model=model, low=low):
            model.write(offset - low, value)

        uc.mmio_map(page, 0x1000, read, None, write, None)
    for address, data in elf.segments:
        uc.mem_write(address, data)
    vectors = bytes(uc.mem_read(spec.flash, 8))
    uc.reg_write(A.UC_ARM_REG_SP, int.from_bytes(vectors[:4], "little"))
    done = {"idle": False}

    def on_idle(_uc, _address, _size, _data):
        if not any(m.pending() for m in models.values()):
            done["idle"] = True
            uc.emu_stop()

    uc.hook_add(unicorn.UC_HOOK_CODE, on_idle, begin=idle & ~1, end=idle & ~1)
    handler = int.from_bytes(bytes(uc.mem_read(spec.flash + 4 * 15, 4)), "little")
    frames: list[int] = []
    regs = [A.UC_ARM_REG_R0, A.UC_ARM_REG_R1, A.UC_ARM_REG_R2, A.UC_ARM_REG_R3, A.UC_ARM_REG_R12, A.UC_ARM_REG_LR]

    def on_block(_uc, address, size, _data):
        # one cycle an instruction, about: a Thumb-2 block of n bytes holds n/3 instructions on average
        if not systick.advance(max(1, size // 3)) or frames or uc.reg_read(A.UC_ARM_REG_PRIMASK) & 1:
            return
        sp = uc.reg_read(A.UC_ARM_REG_SP)
        align = sp & 4  # the frame is 8-aligned; bit 9 of the stacked xPSR says it was realigned
        sp = (sp - 32 - align) & 0xFFFFFFFF
        xpsr = uc.reg_read(A.UC_ARM_REG_XPSR) | (0x200 if align else 0) | 0x01000000
        words = [uc.reg_read(r) for r in regs] + [address | 0, xpsr]
        uc.mem_write(sp, b"".join(w.to_bytes(4, "little") for w in words))
        uc.reg_write(A.UC_ARM_REG_SP, sp)
        uc.reg_write(A.UC_ARM_REG_LR, _SysTick.RETURN)
        frames.append(sp)
        systick.taken += 1
        uc.reg_write(A.UC_ARM_REG_PC, handler | 1)

    def on_return(_uc, intno, _data):
        if intno != 8 or not frames:  # QEMU's EXCP_EXCEPTION_EXIT: a branch to EXC_RETURN
            uc.emu_stop()
            return
        sp = frames.pop()
        words = [int.from_bytes(bytes(uc.mem_read(sp + 4 * i, 4)), "little") for i in range(8)]
        for r, w in zip(regs, words):
            uc.reg_write(r, w)
        uc.reg_write(A.UC_ARM_REG_SP, sp + 32 + (4 if words[7] & 0x200 else 0))
        uc.reg_write(A.UC_ARM_REG_XPSR, words[7] & ~0x200)  # the flags (NZCV, Q, GE) as they were
        uc.reg_write(A.UC_ARM_REG_PC, words[6] | 1)

    uc.hook_add(unicorn.UC_HOOK_BLOCK, on_block)
    uc.hook_add(unicorn.UC_HOOK_INTR, on_return)
    try:
        uc.emu_start(int.from_bytes(vectors[4:], "little") | 1, 0, count=max_instructions)
    except unicorn.UcError as exc:
        pc_now = uc.reg_read(A.UC_ARM_REG_PC)
        raise TargetError(f"{firmware.elf}: the board image faulted at 0x{pc_now:08x} ({exc})") from None
    if not done["idle"]:
        raise TargetError(f"{firmware.elf}: did not take its whole input within {max_instructions:,} instructions")
    return BoardRun(sent={link: bytes(m.tx) for link, m in models.items()}, systick_interrupts=systick.taken)


__all__ = ["BOARDS", "BOARD_SOURCES", "BoardFirmware", "BoardRun", "BoardSpec", "Uart", "board_spec", "build_board", "build_car",
           "run_board"]
