"""Cortex-M4 firmware of an int8 model: startup, linker script, the model, a harness; one bootable ELF.

``build_firmware(model, out)`` cross-compiles with Debian's
``gcc-arm-none-eabi`` (``-mcpu=cortex-m4 -mthumb``) into ``out/fw.elf`` for
the memory map of QEMU's ``mps2-an386`` board (4 MB of code memory at
0x00000000, 4 MB of SRAM at 0x20000000; the sizes a real board would need are
checked from the ELF, not from this map). Freestanding: no C library, the
startup code copies ``.data``, clears ``.bss`` and calls ``main``.

The harness keeps the I/O at the edges: it opens ``lines.bin`` (uint8 lines
of 143 bytes, after the published contrast table) and ``logits.bin`` in the
emulator's working directory through ARM semihosting (``BKPT 0xAB``), runs the
model on each line in chunks of :data:`CHUNK_LINES` and writes 7 int8 logits
per line, then exits through semihosting with status 0. Nothing else in the
image knows about I/O, so another host (unicorn, a board's debugger) can serve
the same semihosting calls.

Backends: ``reference`` is the plain generated C of :mod:`tinydrive.deploy.c_export`
(the arithmetic that equals the integer engine); ``tinydrive`` our Cortex-M4 DSP kernels
(:mod:`tinydrive.targets.dsp`, both schemes); ``cmsis-nn`` runs the layers
through Arm's CMSIS-NN (:mod:`tinydrive.targets.cmsis`, ``tflite`` scheme only).
"""

from __future__ import annotations

import shutil
import subprocess
from dataclasses import dataclass
from pathlib import Path

from tinydrive.deploy.c_export import export_c
from tinydrive.errors import ConfigError, TargetError
from tinydrive.quant.model import QuantModel
from tinydrive.states import LINE_WIDTH, NUM_STATES

#: The firmware backends (what runs the model's layers).
KERNEL_BACKENDS = ("reference", "tinydrive", "cmsis-nn")
#: Optimisation levels a firmware may be built with.
OPT_LEVELS = ("-O2", "-Os")
#: Lines read, run and written per semihosting round trip.
CHUNK_LINES = 64
#: The cross compiler (Debian package gcc-arm-none-eabi).
CROSS_CC = "arm-none-eabi-gcc"
CPU_FLAGS = ["-mcpu=cortex-m4", "-mthumb", "-mfloat-abi=soft"]

_LINKER_SCRIPT = """/* tinydrive firmware: QEMU mps2-an386 memory map (code SSRAM at 0, SRAM at 0x20000000) */
MEMORY
{
  CODE (rx) : ORIGIN = 0x00000000, LENGTH = 4M
  RAM (rwx) : ORIGIN = 0x20000000, LENGTH = 4M
}
ENTRY(td_reset)
SECTIONS
{
  .vectors : { KEEP(*(.vectors)) } > CODE
  .text : { *(.text*) } > CODE
  .rodata : { *(.rodata*) } > CODE
  .ARM.exidx : { *(.ARM.exidx*) } > CODE
  _td_data_load = LOADADDR(.data);
  .data : { _td_data_start = .; *(.data*) _td_data_end = .; } > RAM AT > CODE
  .bss (NOLOAD) : { _td_bss_start = .; *(.bss*) *(COMMON) _td_bss_end = .; } > RAM
  _td_stack_top = ORIGIN(RAM) + LENGTH(RAM);
}
"""

_STARTUP = """/* tinydrive firmware startup: vector table and reset handler (freestanding). */
#include <stdint.h>

extern uint32_t _td_data_load, _td_data_start, _td_data_end, _td_bss_start, _td_bss_end, _td_stack_top;
int main(void);
void td_exit(int status);

/* the top TD_STACK_PAINT bytes of the stack are painted at reset; td_stack_used() finds the high-water mark */
#define TD_STACK_PAINT 65536u
#define TD_PAINT 0xA5A5A5A5u

uint32_t td_stack_used(void)
{
    const uint32_t *p = (const uint32_t *)((uint8_t *)&_td_stack_top - TD_STACK_PAINT);
    while (p < &_td_stack_top && *p == TD_PAINT) ++p;
    return (uint32_t)((const uint8_t *)&_td_stack_top - (const uint8_t *)p);
}

void td_reset(void)
{
    uint32_t *src = &_td_data_load, *dst = &_td_data_start, *sp;
#ifdef TD_FPU
    /* grant full access to the FPU (CPACR CP10, CP11) before any floating-point instruction */
    *(volatile uint32_t *)0xE000ED88u |= 0xFu << 20;
    __asm__ volatile("dsb" ::: "memory");
    __asm__ volatile("isb" ::: "memory");
#endif
    __asm__ volatile("mov %0, sp" : "=r"(sp));
    for (dst = (uint32_t *)((uint8_t *)&_td_stack_top - TD_STACK_PAINT); dst < sp - 16; ) *dst++ = TD_PAINT;
    dst = &_td_data_start;
    while (dst < &_td_data_end) *dst++ = *src++;
    for (dst = &_td_bss_start; dst < &_td_bss_end; ) *dst++ = 0;
    td_exit(main());
}

/* the C library calls the compiler and CMSIS-NN may emit (no C library is linked) */
typedef __SIZE_TYPE__ td_size_t;
void *memcpy(void *dst, const void *src, td_size_t n)
{
    uint8_t *d = dst;
    const uint8_t *s = src;
    if ((((uint32_t)d | (uint32_t)s) & 3u) == 0) {
        for (; n >= 4; n -= 4, d += 4, s += 4) *(uint32_t *)d = *(const uint32_t *)s;
    }
    while (n--) *d++ = *s++;
    return dst;
}
void *memmove(void *dst, const void *src, td_size_t n)
{
    uint8_t *d = dst;
    const uint8_t *s = src;
    if (d <= s || d >= s + n) return memcpy(dst, src, n);
    while (n--) d[n] = s[n];
    return dst;
}
void *memset(void *dst, int value, td_size_t n)
{
    uint8_t *d = dst;
    while (n--) *d++ = (uint8_t)value;
    return dst;
}

/* any fault ends the run with a status the host reports */
void td_fault(void) { td_exit(3); }

__attribute__((section(".vectors"), used))
static const void *const td_vectors[16] = {
    &_td_stack_top, (const void *)td_reset, (const void *)td_fault, (const void *)td_fault,
    (const void *)td_fault, (const void *)td_fault, (const void *)td_fault, 0, 0, 0, 0,
    (const void *)td_fault, (const void *)td_fault, 0, (const void *)td_fault, (const void *)td_fault,
};
"""

#: Layer markers: a global label per call site, for the cycle counter (tinydrive.targets.cycles); no instruction.
#: ``%=`` makes each copy unique when the compiler duplicates a marker's block.
_MARKERS = """/* tinydrive firmware: markers, a global label td_mark_<name>_<n> where the code reaches them (no instruction) */
#define TD_MARK(name) __asm__ volatile(".global td_mark_" name "_%=\\ntd_mark_" name "_%=:" ::: "memory")
"""

_HARNESS = """/* tinydrive firmware harness: lines.bin -> the model -> logits.bin, through ARM semihosting. */
#include <stdint.h>

int {run}(const uint8_t *line, int8_t *logits);
uint32_t td_stack_used(void);

#define TD_SYS_OPEN 0x01
#define TD_SYS_CLOSE 0x02
#define TD_SYS_WRITE 0x05
#define TD_SYS_READ 0x06
#define TD_SYS_EXIT 0x18
#define TD_SYS_EXIT_EXTENDED 0x20
#define TD_ADP_STOPPED_APPLICATION_EXIT 0x20026
#define TD_LINE {width}
#define TD_STATES {states}
#define TD_CHUNK {chunk}

static int td_semihost(int op, void *arg)
{{
    register int r0 __asm__("r0") = op;
    register void *r1 __asm__("r1") = arg;
    __asm__ volatile("bkpt 0xab" : "+r"(r0) : "r"(r1) : "memory");
    return r0;
}}

void td_exit(int status)
{{
    uint32_t block[2] = {{TD_ADP_STOPPED_APPLICATION_EXIT, (uint32_t)status}};
    td_semihost(TD_SYS_EXIT_EXTENDED, block);
    for (;;) {{}}
}}

static int td_open(const char *name, int len, int mode)
{{
    uint32_t block[3] = {{(uint32_t)name, (uint32_t)mode, (uint32_t)len}};
    return td_semihost(TD_SYS_OPEN, block);
}}

static uint8_t td_lines[TD_CHUNK * TD_LINE];
static int8_t td_logits[TD_CHUNK * TD_STATES];

int main(void)
{{
    int in = td_open("lines.bin", 9, 1), out = td_open("logits.bin", 10, 5);  /* modes "rb", "wb" */
    if (in < 0 || out < 0) return 2;
    for (;;) {{
        uint32_t block[3] = {{(uint32_t)in, (uint32_t)td_lines, sizeof td_lines}};
        int missing = td_semihost(TD_SYS_READ, block), n, i;
        n = (int)(sizeof td_lines - (uint32_t)missing) / TD_LINE;
        for (i = 0; i < n; ++i) {{
            {run}(td_lines + i * TD_LINE, td_logits + i * TD_STATES);
            TD_MARK("harness");
        }}
        if (n > 0) {{
            uint32_t wblock[3] = {{(uint32_t)out, (uint32_t)td_logits, (uint32_t)(n * TD_STATES)}};
            if (td_semihost(TD_SYS_WRITE, wblock) != 0) return 4;
        }}
        if (n < TD_CHUNK) break;
    }}
    {{
        uint32_t c1 = (uint32_t)in, c2 = (uint32_t)out, used = td_stack_used(), c3;
        int stack = td_open("stack.bin", 9, 5);
        uint32_t sblock[3] = {{(uint32_t)stack, (uint32_t)&used, 4}};
        td_semihost(TD_SYS_CLOSE, &c1);
        td_semihost(TD_SYS_CLOSE, &c2);
        if (stack >= 0) {{
            td_semihost(TD_SYS_WRITE, sblock);
            c3 = (uint32_t)stack;
            td_semihost(TD_SYS_CLOSE, &c3);
        }}
    }}
    return 0;
}}
"""


@dataclass(frozen=True)
class FirmwareConfig:
    """How the firmware is built.

    Attributes:
        backend: what runs the layers (:data:`KERNEL_BACKENDS`).
        opt: the compiler's optimisation level (:data:`OPT_LEVELS`).
        cmsis_nn: the CMSIS-NN source folder (None: :func:`tinydrive.targets.cmsis.cmsis_nn_dir`'s default).
    """

    backend: str = "tinydrive"
    opt: str = "-O2"
    cmsis_nn: str | None = None

    def __post_init__(self) -> None:
        if self.backend not in KERNEL_BACKENDS:
            raise ConfigError(f"backend {self.backend!r}: expected one of {', '.join(KERNEL_BACKENDS)}")
        if self.opt not in OPT_LEVELS:
            raise ConfigError(f"opt {self.opt!r}: expected one of {', '.join(OPT_LEVELS)}")


@dataclass(frozen=True)
class Firmware:
    """A built firmware: the ELF and what it holds."""

    elf: Path
    model: str
    scheme: str
    config: FirmwareConfig


def cross_compiler() -> str:
    """Return the path of the Cortex-M cross compiler.

    Raises:
        TargetError: it is not installed (says which package to install).
    """
    found = shutil.which(CROSS_CC)
    if found is None:
        raise TargetError(f"{CROSS_CC} not found: install Debian's gcc-arm-none-eabi "
                          "(apt-get install gcc-arm-none-eabi)")
    return found


def build_firmware(model: QuantModel, out: str | Path, config: FirmwareConfig | None = None) -> Firmware:
    """Cross-compile ``model`` into ``out/fw.elf`` (see the module docstring); return the firmware.

    Raises:
        TargetError: no cross compiler, or the build failed (its first lines of error output quoted).
    """
    config = config or FirmwareConfig()
    cc = cross_compiler()
    out = Path(out)
    src = out / "src"
    extra: list[str] = []
    if config.backend == "cmsis-nn":
        from tinydrive.targets.cmsis import cmsis_core_include, cmsis_nn_dir, cmsis_nn_library, export_cmsis_c

        cmsis = cmsis_nn_dir(config.cmsis_nn)
        source, function = export_cmsis_c(model, src)
        library = cmsis_nn_library(cc, CPU_FLAGS, config.opt, cmsis)
        extra = ["-I", str(cmsis / "Include"), "-I", str(cmsis_core_include(cmsis))]
        model_files = [str(source), str(library)]
    elif config.backend == "tinydrive":
        from tinydrive.targets.dsp import export_dsp_c

        source, function = export_dsp_c(model, src)
        model_files = [str(source)]
    else:
        module = export_c(model, src)
        function, model_files = module.function, [str(module.source)]
    return link_firmware(out, function, model_files, opt=config.opt, model=model.model, scheme=model.scheme,
                         extra=extra, config=config)


def link_firmware(out: str | Path, function: str, model_files: list[str], opt: str = "-O2", model: str = "",
                  scheme: str = "", extra: list[str] | None = None, fpu: bool = False,
                  config: FirmwareConfig | None = None) -> Firmware:
    """Write the startup, linker script and harness beside ``model_files`` (in ``out/src``) and link
    ``out/fw.elf``, the harness calling ``function`` per line. ``fpu``: build for the Cortex-M4F's FPU
    (single precision, soft-float calling convention) and enable it at reset.

    Raises:
        TargetError: no cross compiler, or the build failed (its first lines of error output quoted).
    """
    cc = cross_compiler()
    out = Path(out)
    src = out / "src"
    src.mkdir(parents=True, exist_ok=True)
    (src / "link.ld").write_text(_LINKER_SCRIPT)
    (src / "td_mark.h").write_text(_MARKERS)
    (src / "startup.c").write_text(_STARTUP)
    (src / "harness.c").write_text(_HARNESS.format(width=LINE_WIDTH, states=NUM_STATES, chunk=CHUNK_LINES,
                                                   run=function))
    elf = out / "fw.elf"
    cpu = [*CPU_FLAGS[:-1], "-mfpu=fpv4-sp-d16", "-mfloat-abi=softfp", "-DTD_FPU"] if fpu else CPU_FLAGS
    command = [cc, *cpu, opt, "-std=c99", "-ffreestanding", "-nostdlib", "-Wall", "-Wextra",
               "-ffunction-sections", "-fdata-sections", "-Wl,--gc-sections", "-T", str(src / "link.ld"),
               "-include", str(src / "td_mark.h"), *(extra or []),
               str(src / "startup.c"), str(src / "harness.c"), *model_files, "-lgcc", "-o", str(elf)]
    result = subprocess.run(command, capture_output=True, text=True)
    if result.returncode != 0:
        raise TargetError(f"{model or function}: the firmware build failed: {result.stderr.strip()[:800]}")
    return Firmware(elf=elf, model=model, scheme=scheme, config=config or FirmwareConfig(opt=opt))


__all__ = ["KERNEL_BACKENDS", "CHUNK_LINES", "Firmware", "FirmwareConfig", "OPT_LEVELS", "build_firmware",
           "cross_compiler", "link_firmware"]
