"""Every constant of the latency and energy models, with its source: ``tinydrive targets constants`` prints them.

Kinds: ``sourced`` (a published figure, the source named), ``derived``
(computed from sourced figures, the computation named), ``assumed`` (no
published figure was found; the value is an engineering estimate and says
so) and ``calibrated`` (fitted to one of the paper's figures, which then
cannot count as a check in ``targets check-paper``). Sources are those of
reference/mcu-targets.md unless named otherwise.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

from tinydrive.errors import ConfigError


@dataclass(frozen=True)
class Constant:
    """One model constant: its value, unit, kind and source."""

    name: str
    value: float
    unit: str
    kind: str  # sourced | derived | assumed | calibrated
    source: str

    def to_json(self) -> dict:
        """Name, value, unit, kind and source."""
        return asdict(self)


#: The microcontrollers and their inference backends (what ``targets estimate`` reports).
MCUS = ("stm32l476", "k64f", "gap8")
MCU_BACKENDS = {"stm32l476": ("tinydrive", "cmsis-nn", "x-cube-ai", "reference"),
                "k64f": ("tinydrive", "cmsis-nn", "reference"),
                "gap8": ("pulp-nn", "pulp-nn-1core")}
#: Backends whose cycles come from running the firmware in unicorn (the rest are models).
MEASURED_BACKENDS = ("tinydrive", "cmsis-nn", "reference")

_TABLE = [
    # ---- Cortex-M4 boards -------------------------------------------------------------------------------
    Constant("stm32l476.clock_hz", 80e6, "Hz", "sourced", "paper Sec. IV-C; ST DS10198 (80 MHz max)"),
    Constant("stm32l476.flash_wait_states", 4, "cycles/flash line", "sourced",
             "ST RM0351 via mcu-targets.md: 4 WS at 80 MHz, Range 1 (0 WS up to 16 MHz, +1 per 16 MHz)"),
    Constant("stm32l476.icache_lines", 32, "lines", "sourced",
             "ST RM0351 3.3.4 (ART accelerator: instruction cache 32 lines of 4 x 64 bits); not in "
             "mcu-targets.md, quoted from the manual without a copy here to re-check"),
    Constant("stm32l476.dcache_lines", 8, "lines", "sourced",
             "ST RM0351 3.3.4 (ART accelerator: data cache 8 lines of 4 x 64 bits); not in mcu-targets.md, "
             "quoted from the manual without a copy here to re-check"),
    Constant("flash.line_bytes", 32, "bytes", "sourced", "ST RM0351 3.3.4 (a cache line is 4 x 64 bits)"),
    Constant("stm32l476.run_current_per_mhz", 100e-6, "A/MHz", "sourced",
             "ST STM32L476 datasheet headline 'Run 100 uA/MHz' (secondary sources, mcu-targets.md)"),
    Constant("k64f.clock_hz", 120e6, "Hz", "sourced", "paper Sec. IV-C; NXP K64P144M120SF5 data sheet"),
    Constant("k64f.flash_wait_states", 4, "cycles/flash line", "derived",
             "flash at 24 MHz = core / 5 (mcu-targets.md): a flash access takes 5 core cycles, 4 of them waits"),
    Constant("k64f.cache_geometry", 0, "-", "assumed",
             "K64F flash cache geometry not found (4-way, with prefetch): the STM32L476 ART geometry is used"),
    # ---- X-CUBE-AI --------------------------------------------------------------------------------------
    Constant("x-cube-ai.slowdown_vs_cmsis_nn", 1.278, "x", "calibrated",
             "paper Sec. IV-C: 'X-Cube-AI backend is up to 27.8 % slower than CMSIS-NN on the STM32 L476'; "
             "X-CUBE-AI is closed, so its latency is CMSIS-NN's measured one times this factor"),
    # ---- GAP8 / PULP-NN ---------------------------------------------------------------------------------
    Constant("gap8.cluster_clock_hz", 50e6, "Hz", "sourced", "paper Sec. IV-C (GAP8 at 50 MHz)"),
    Constant("gap8.cores", 8, "cores", "sourced", "paper; Flamand et al., ASAP 2018"),
    Constant("pulp-nn.conv_macs_per_cycle_8", 10.1, "MAC/cycle", "sourced",
             "GreenWaves gap_sdk benchmarks/gap8/cnn: 5x5 conv, 8 cores SIMD"),
    Constant("pulp-nn.conv_macs_per_cycle_1", 1.30, "MAC/cycle", "sourced",
             "GreenWaves gap_sdk benchmarks/gap8/cnn: 5x5 conv, 1 core SIMD"),
    Constant("pulp-nn.linear_macs_per_cycle_8", 7.33, "MAC/cycle", "derived",
             "GreenWaves gap_sdk benchmarks/gap8/cnn: linear layer, 8 cores SIMD (from its cycle counts)"),
    Constant("pulp-nn.linear_macs_per_cycle_1", 1.12, "MAC/cycle", "derived",
             "GreenWaves gap_sdk benchmarks/gap8/cnn: linear layer, 1 core SIMD (from its cycle counts)"),
    Constant("pulp-nn.simd_width", 4, "int8 lanes", "sourced", "RI5CY Xpulp sdotp4 (4 x 8-bit dot product)"),
    Constant("pulp-nn.pool_ops_per_cycle_per_core", 1.0, "compares/cycle", "assumed",
             "no published max-pool rate found: one compare per cycle per core (RI5CY single-issue)"),
    Constant("pulp-nn.layer_overhead_cycles", 500, "cycles/layer", "assumed",
             "no published figure found: cluster fork and barrier plus a DMA transfer set-up per layer"),
    Constant("pulp-nn.inference_overhead_cycles", 2500, "cycles/inference", "assumed",
             "no published figure found: waking the cluster, offloading from the fabric controller, the input DMA"),
]

def constants() -> list[Constant]:
    """The model constants (calibrated powers excluded: :func:`tinydrive.targets.estimate.calibrate` adds them)."""
    return list(_TABLE)


def value(name: str) -> float:
    """The value of constant ``name``.

    Raises:
        ConfigError: an unknown constant (the known ones listed).
    """
    for constant in _TABLE:
        if constant.name == name:
            return constant.value
    raise ConfigError(f"constant {name!r}: expected one of {', '.join(c.name for c in _TABLE)}")


def check_mcu(mcu: str) -> str:
    """Return ``mcu`` if known.

    Raises:
        ConfigError: an unknown MCU (the known ones listed).
    """
    if mcu not in MCUS:
        raise ConfigError(f"mcu {mcu!r}: expected one of {', '.join(MCUS)}")
    return mcu


def check_backend(backend: str) -> str:
    """Return ``backend`` if some MCU runs it.

    Raises:
        ConfigError: an unknown backend (the known ones listed).
    """
    known = sorted({b for bs in MCU_BACKENDS.values() for b in bs})
    if backend not in known:
        raise ConfigError(f"backend {backend!r}: expected one of {', '.join(known)}")
    return backend


__all__ = ["Constant", "MCUS", "MCU_BACKENDS", "MEASURED_BACKENDS", "check_backend",
           "check_mcu", "constants", "value"]
