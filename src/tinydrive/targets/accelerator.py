"""The car's accelerator as firmware on QEMU's ``mps2-an386`` board, answering the link on its UART.

``build_accelerator(network, out)`` cross-compiles ``targets/c/td_accelerator.c`` with the link's device code
(the A/B model slots, the update, the image interpreter) for the Cortex-M4. :class:`Board` boots it in QEMU
with UART0 wired to a UNIX socket; ``unix://PATH`` is then a serial URL like any other, so that
``tinydrive link status``, ``send-model`` and a car's controller talk to the emulated accelerator exactly as
to a real one::

    with Board(build_accelerator("vnn1", "fw/"), folder="run/") as board:
        endpoint = open_endpoint(board.url(0))

The data goes only over the UART; semihosting serves only the final exit.
"""

from __future__ import annotations

import functools
import os
import subprocess
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

from tinydrive.errors import TargetError
from tinydrive.native import die_with_parent
from tinydrive.targets.linkdevice import compile_device_firmware
from tinydrive.targets.qemu import BOARD, qemu_binary

#: The accelerator's C (beside the link's device code), and the headers it includes.
ACCELERATOR_SOURCES = ("td_accelerator.c", "td_flash_m4.h", "td_uart.h", "td_semihost_exit.h", "startup.c", "link.ld")
#: Where the model flash lives on the board: QEMU's PSRAM (16 MB at 0x21000000, hw/arm/mps2.c), apart from the
#: code (0x00000000) and the RAM (0x20000000) of the linker script.
FLASH_BASE = 0x21000000
#: How many UARTs the board has (UART0-UART4, hw/arm/mps2.c).
UARTS = 5


@dataclass(frozen=True)
class AcceleratorFirmware:
    """A built accelerator: its ELF and the network its firmware's layer table is for."""

    elf: Path
    network: str


def build_accelerator(network: str, out: str | Path, opt: str = "-O2", car: bool = False) -> AcceleratorFirmware:
    """Cross-compile the accelerator firmware for ``network`` into ``out/accelerator.elf``. ``car``: the
    two-processor car's accelerator (``td_accelerator.c`` with ``TD_CAR``): its camera on UART0, the cable to
    the controller on UART1.

    Raises:
        TargetError: no cross compiler, or the build failed (its first lines of error output quoted).
        ModelError: an unknown network.
    """
    defines, sources = (["-DTD_CAR"], ()) if car else ([], ())
    if car:
        more, sources = _dsp_modules(network, Path(out) / "src")
        defines += more
    elf = compile_device_firmware(network, out, "td_accelerator.c", "accelerator.elf", opt, defines, FLASH_BASE,
                                  sources)
    return AcceleratorFirmware(elf=elf, network=network)


def _dsp_modules(network: str, src: Path) -> tuple[list[str], tuple[Path, ...]]:
    """The car accelerator's DSP modules for ``network``, one per scheme, with tables filled from the slot's
    image at run time (:func:`tinydrive.targets.dsp.export_dsp_runtime_c`), and the header naming them; the
    defines and sources to build them in. A network the DSP kernels do not cover keeps the reference kernels."""
    import numpy as np

    from tinydrive.errors import ModelError
    from tinydrive.nets.models import build
    from tinydrive.quant import QuantConfig, quantize
    from tinydrive.targets.dsp import export_dsp_runtime_c

    lines = np.random.default_rng(0).integers(0, 256, size=(16, 143), dtype=np.uint8)
    names, sources = [], []
    try:
        for scheme in ("pow2", "tflite"):
            shapes = quantize(build(network, seed=0), lines, QuantConfig(scheme=scheme))  # the shapes only
            source, run, prepare = export_dsp_runtime_c(shapes, src / f"dsp-{scheme}")
            names.append((scheme.upper(), run, prepare))
            sources.append(source)
    except ModelError:
        return [], ()
    header = ["/* td_accel_dsp.h: the car accelerator's DSP modules, generated (tinydrive/targets/accelerator.py) */",
              "#include <stdint.h>"]
    for scheme, run, prepare in names:
        header += [f"int {run}(const uint8_t line[143], int8_t logits[7]);", f"int {prepare}(const uint8_t *image);",
                   f"#define TD_DSP_{scheme}_RUN {run}", f"#define TD_DSP_{scheme}_PREPARE {prepare}"]
    (src / "td_accel_dsp.h").write_text("\n".join(header) + "\n")
    return ["-DTD_ACCEL_DSP", "-DTD_DEVICE_RUN=td_accelerator_run"], tuple(sources)


def build_runtime_dsp_firmware(model, out: str | Path, opt: str = "-O2"):
    """A harness firmware (:func:`tinydrive.targets.cycles.count_cycles`) running ``model`` as the car's
    accelerator does: :func:`export_dsp_runtime_c`'s module, its tables prepared from ``model``'s image (as it
    arrives over the link) on the first line, in a stage of its own (``prepare``). If the prepare function
    refuses the image, every line's logits are -100 - its code, which no int8 model's are all at once."""
    import numpy as np

    from tinydrive.deploy.c_export import c_array as array
    from tinydrive.targets.dsp import export_dsp_runtime_c
    from tinydrive.link.device import MODEL_HEADER
    from tinydrive.link.image import format_header, model_image
    from tinydrive.targets.firmware import link_firmware

    out = Path(out)
    src = out / "src"
    source, run, prepare = export_dsp_runtime_c(model, src / "dsp")
    (src / "dsp" / MODEL_HEADER).write_text(format_header(model.model))
    image = np.frombuffer(model_image(model), dtype=np.uint8)
    entry = src / "td_runtime_entry.c"
    entry.write_text(f"""/* the car accelerator's DSP path for the cycle counter: the image prepared once, then run (generated) */
#include <stdint.h>
int {run}(const uint8_t line[143], int8_t logits[7]);
int {prepare}(const uint8_t *image);
""" + array("uint8_t", "td_image", image).replace("static const uint8_t td_image", "static const uint8_t td_image_bytes")
        .replace("] = {", "] __attribute__((aligned(4))) = {", 1) + f"""
int td_runtime_entry(const uint8_t *line, int8_t *logits)
{{
    static int ready = -1;
    int k;
    TD_MARK("prepare"); /* the stage the cycle counter leaves out: the tables filled once, after an update */
    if (ready < 0) ready = {prepare}(td_image_bytes);
    if (ready != 0) {{
        for (k = 0; k < 7; ++k) logits[k] = (int8_t)(-100 - ready);
        return -1;
    }}
    return {run}(line, logits);
}}
""")
    return link_firmware(out, "td_runtime_entry", [str(source), str(entry)], opt=opt, model=model.model,
                         scheme=model.scheme)


#: The kernel's table of UNIX sockets (Linux, proc(5)) and the flag of a socket that listens
#: (``__SO_ACCEPTCON``, include/uapi/linux/net.h: 1 << 16, printed in hexadecimal).
_PROC_NET_UNIX = Path("/proc/net/unix")
_ACCEPTCON = 0x10000


def _listening(paths: list[Path]) -> bool:
    """Whether every socket in ``paths`` accepts connections. QEMU binds a socket (its file appears) before it
    listens on it: a client in between is refused. Where the kernel's table cannot be read, the files suffice."""
    if not all(p.exists() for p in paths):
        return False
    try:
        rows = _PROC_NET_UNIX.read_text().splitlines()[1:]
    except OSError:
        return True
    listed, listening = set(), set()
    for fields in (row.split(None, 7) for row in rows):  # the path last, as bound (it may hold spaces)
        if len(fields) != 8:
            continue
        try:
            flags = int(fields[3], 16)
        except ValueError:
            continue
        listed.add(fields[7])
        if flags & _ACCEPTCON:
            listening.add(fields[7])
    # a socket the table does not list at all (a kernel or sandbox that leaves paths out): its file suffices
    return all(str(p) in listening or str(p) not in listed for p in paths)


class Board:
    """One ``mps2-an386`` running a firmware (anything with an ``elf`` path) in QEMU, its UARTs on UNIX
    sockets in ``folder``; a UART listed in ``connect`` is wired instead to another board's socket (QEMU as
    the client: a UART-to-UART cable between two boards).

    A context manager: entering boots the board and waits until its sockets accept connections; leaving
    stops QEMU. ``url(n)`` is UART n's serial URL.

    Raises (on entering):
        TargetError: no QEMU, or it stopped before its sockets were up (its error output quoted).
    """

    def __init__(self, firmware, folder: str | Path | None = None, uarts: int = 1,
                 start_timeout_s: float = 20.0, connect: dict[int, str | Path] | None = None,
                 name: str = "board") -> None:
        if not 1 <= uarts <= UARTS:
            raise TargetError(f"uarts = {uarts}: the board has {UARTS}")
        self.firmware, self.uarts, self.start_timeout_s = firmware, uarts, start_timeout_s
        self.connect = {int(k): Path(v) for k, v in (connect or {}).items()}
        self.name = name
        self._temporary = None if folder is not None else tempfile.TemporaryDirectory(prefix="tinydrive-board-")
        self.folder = Path(folder if folder is not None else self._temporary.name)
        self.process: subprocess.Popen | None = None

    def socket(self, uart: int) -> Path:
        """The UNIX socket of UART ``uart``."""
        return self.folder / f"uart{uart}.sock"

    def url(self, uart: int = 0) -> str:
        """The serial URL of UART ``uart``."""
        return f"unix://{self.socket(uart)}"

    def __enter__(self) -> "Board":
        qemu = qemu_binary()
        self.folder.mkdir(parents=True, exist_ok=True)
        command = [qemu, "-M", BOARD, "-nographic", "-monitor", "none",
                   "-semihosting-config", "enable=on,target=native", "-kernel", str(Path(self.firmware.elf).resolve())]
        for uart in range(self.uarts):
            if uart in self.connect:
                command += ["-chardev", f"socket,id=uart{uart},path={self.connect[uart]},server=off"]
            else:
                self.socket(uart).unlink(missing_ok=True)
                command += ["-chardev", f"socket,id=uart{uart},path={self.socket(uart)},server=on,wait=off"]
            command += ["-serial", f"chardev:uart{uart}"]
        # QEMU dies with this process (killed, it would leave the board running and its sockets bound)
        self.process = subprocess.Popen(command, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                                        stderr=subprocess.PIPE, text=True,
                                        preexec_fn=functools.partial(die_with_parent, os.getpid()))
        deadline = time.monotonic() + self.start_timeout_s
        served = [self.socket(u) for u in range(self.uarts) if u not in self.connect]
        while not _listening(served):
            if self.process.poll() is not None:
                error = self.process.stderr.read().strip()[:500]
                raise TargetError(f"{self.firmware.elf}: QEMU stopped at start (status {self.process.returncode}): "
                                  f"{error}")
            if time.monotonic() > deadline:
                self.__exit__()
                raise TargetError(f"{self.firmware.elf}: QEMU's UART sockets were not up within "
                                  f"{self.start_timeout_s:g} s")
            time.sleep(0.02)
        return self

    def alive(self) -> bool:
        """Whether QEMU is still running."""
        return self.process is not None and self.process.poll() is None

    def __exit__(self, *_exc) -> None:
        if self.process is not None and self.process.poll() is None:
            self.process.kill()
            self.process.wait(10)
        if self._temporary is not None:
            self._temporary.cleanup()


__all__ = ["ACCELERATOR_SOURCES", "AcceleratorFirmware", "Board", "FLASH_BASE", "UARTS", "build_accelerator",
           "build_runtime_dsp_firmware"]
