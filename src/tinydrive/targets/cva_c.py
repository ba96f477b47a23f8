"""The CVA's per-line processing as C99, in the same firmware and cycle count as the networks.

``export_cva_c(cva, out_dir)`` writes the C port of :class:`tinydrive.expert.cva.CVA`
(one stream; ``targets/c/tinydrive_cva.c`` in the package) and its generated
header: the flat field measured on the host (:meth:`CVA.calibrate`) is a
const table, every threshold of its :class:`CVAConfig` a literal (float32 ones
as exact hexadecimal floats). The arithmetic follows the Python's types:
float32 where numpy computes in float32 (flat field, smoothing, edges,
levels, the running sum of levels), double where it computes in float64
(the mean levels, the centre). The entry point has the networks' API::

    int tinydrive_cva_run(const uint8_t line[143], int8_t out[7]);

``out[0]`` is the state index, ``out[1..2]`` twice the track centre in
output pixels as little-endian int16 (-32768 when unknown). The firmware is
built with the Cortex-M4F's single-precision FPU (``-mfpu=fpv4-sp-d16``,
soft-float calling convention); doubles go through libgcc, as they would on
the car.

:func:`cva_cycles` measures the CVA's processing time per line in unicorn on
published Dset-1.0 test frames (each stream from its start, as the expert runs) (the paper: about 2 ms on the K64F, with a
2.0 ms acquisition), and the estimate rows give the frames per second of the whole pipeline,
``1 / (acquisition + processing)``, per target (:mod:`tinydrive.targets.estimate`).
"""

from __future__ import annotations

import tempfile
from pathlib import Path

import numpy as np

from tinydrive.deploy.csource import copy_c_sources
from tinydrive.errors import ConfigError, DatasetError, TargetError
from tinydrive.expert.cva import (
    CROSSING,
    CVA,
    END,
    FINISH,
    LEFT,
    LOST,
    RIGHT,
    START,
    STRAIGHT,
    UNCLEAR,
    UNIFORM,
)
from tinydrive.states import LINE_WIDTH, NUM_STATES

#: Acquisition (exposure) times of the paper's system: the CVA's camera 2.0 ms, the VNNs' 1.0 ms (Sec. III).
CVA_EXPOSURE_MS = 2.0
VNN_EXPOSURE_MS = 1.0
#: FPU flags of the CVA firmware (the STM32L476 and the K64F are Cortex-M4F).
FPU_FLAGS = ["-mfpu=fpv4-sp-d16", "-mfloat-abi=softfp"]


def _f32(x: float) -> str:
    """An exact C float literal of ``float32(x)``."""
    return float(np.float32(x)).hex() + "f"


def _f64(x: float) -> str:
    return float(x).hex()


#: The C port (in the package's ``targets/c``) and the header :func:`cva_header` generates for it.
C_DIR = Path(__file__).resolve().with_name("c")
CVA_SOURCE, CVA_HEADER = "tinydrive_cva.c", "tinydrive_cva_config.h"


def cva_header(cva: CVA, flat_field: bool = True) -> str:
    """The generated ``tinydrive_cva_config.h`` of the (calibrated) one-stream expert ``cva``: its flat field,
    every threshold of its :class:`CVAConfig` as a literal (float32 ones as exact hexadecimal floats), the state
    indices and the sizes, each with where it comes from. ``flat_field=False`` leaves the flat field out: a
    firmware that measures its own (the car's controller) gives it as ``TD_CVA_GAIN``."""
    from tinydrive.data.lut import LUT_OFFSET, LUT_SPLIT

    c = cva.config
    width = c.last_px - c.first_px + 1
    gain = np.asarray(cva.gain[0], dtype=np.float32)
    gain_rows = ",\n    ".join(", ".join(_f32(g) for g in gain[i:i + 8]) for i in range(0, width, 8))
    defines = [
        ("W", width, "pixels the expert reads (CVAConfig.first_px..last_px)"),
        ("FIRST", c.first_px, "the first of them (CVAConfig.first_px)"),
        ("PUBLISHED", 1 if c.input == "published" else 0,
         "1: lines through the published lookup table, inverted first (CVAConfig.input)"),
        ("VOTE", c.vote_frames, "length of the majority vote (CVAConfig.vote_frames)"),
        ("TD_LINE", LINE_WIDTH, "pixels per line (tinydrive.states.LINE_WIDTH)"),
        ("TD_STATES", NUM_STATES, "outputs per line (tinydrive.states.NUM_STATES)"),
        ("TD_K95", round(0.95 * (width - 1)), "the white level is the P95 of the line: np.partition's k"),
        ("TD_LUT_SPLIT", _f32(LUT_SPLIT), "published values from here on were shifted (tinydrive.data.lut)"),
        ("TD_LUT_OFFSET", _f32(LUT_OFFSET), "by this much (tinydrive.data.lut)"),
        ("TD_EDGE_THRESHOLD_DN", _f32(c.edge_threshold_dn), "CVAConfig.edge_threshold_dn"),
        ("TD_DARK_LEVEL", _f32(c.dark_level), "CVAConfig.dark_level"),
        ("TD_WHITE_LEVEL", _f32(c.white_level), "CVAConfig.white_level"),
        ("TD_BOUNDARY_WHITE_LEVEL", _f32(c.boundary_white_level), "CVAConfig.boundary_white_level"),
        ("TD_BOUNDARY_WINDOW_PX", c.boundary_window_px, "CVAConfig.boundary_window_px"),
        ("TD_THIN_LINE_PX", c.thin_line_px, "CVAConfig.thin_line_px"),
        ("TD_THIN_LINE_CONTRAST", _f64(c.thin_line_contrast), "CVAConfig.thin_line_contrast (double)"),
        ("TD_WHITE_MARGIN_PX", c.white_margin_px, "CVAConfig.white_margin_px"),
        ("TD_NARROW_MIN_PX", c.narrow_px[0], "CVAConfig.narrow_px[0]"),
        ("TD_NARROW_MAX_PX", c.narrow_px[1], "CVAConfig.narrow_px[1]"),
        ("TD_WIDE_MIN_PX", c.wide_px[0], "CVAConfig.wide_px[0]"),
        ("TD_WIDE_MAX_PX", c.wide_px[1], "CVAConfig.wide_px[1]"),
        ("TD_TURN_OFFSET_PX", _f64(c.turn_offset_px), "CVAConfig.turn_offset_px (double)"),
        ("TD_CROSSING_MEMORY_FRAMES", c.crossing_memory_frames, "CVAConfig.crossing_memory_frames"),
        ("TD_CROSSING_MAX_FRAMES", c.crossing_max_frames, "CVAConfig.crossing_max_frames"),
        ("TD_LATCH_RELEASE_FRAMES", c.latch_release_frames, "CVAConfig.latch_release_frames"),
        ("TD_END_OFFSET_PX", _f64(c.end_offset_px), "CVAConfig.end_offset_px (double)"),
        ("TD_END_CLEAN_WHITE", _f64(c.end_clean_white), "CVAConfig.end_clean_white (double)"),
        ("TD_MIN_WHITE_DN", _f32(c.min_white_dn), "CVAConfig.min_white_dn"),
        ("TD_EDGE_CONTRAST", _f32(c.edge_contrast), "CVAConfig.edge_contrast"),
        ("TD_BRIGHT_FLOOR_LINES", int(c.bright_floor_lines), "CVAConfig.bright_floor_lines"),
        ("TD_BOUNDARY_WHITE_LEVEL_D", _f64(c.boundary_white_level),
         "CVAConfig.boundary_white_level (double, against a mean level)"),
        ("TD_MIN_TRACK_PX", c.min_track_px, "CVAConfig.min_track_px"),
        ("TD_STRIPES_INSIDE", int(c.stripes_inside), "CVAConfig.stripes_inside"),
        ("TD_STRIPE_DARK_OWN", int(c.stripe_dark_level is not None), "CVAConfig.stripe_dark_level is set"),
        ("TD_STRIPE_DARK_LEVEL", _f32(c.dark_level if c.stripe_dark_level is None else c.stripe_dark_level),
         "CVAConfig.stripe_dark_level (dark_level when None)"),
        ("TD_CROSSING_AFTER_TURNS", int(c.crossing_after_turns), "CVAConfig.crossing_after_turns"),
        ("TD_HISTORY_INIT", "{" + ", ".join(["S_LOST"] * c.vote_frames) + "}", "the empty history (CVA.reset)"),
    ]
    states = ", ".join(f"S_{name} = {index}" for name, index in [
        ("CROSSING", CROSSING), ("END", END), ("FINISH", FINISH), ("LEFT", LEFT), ("RIGHT", RIGHT),
        ("START", START), ("STRAIGHT", STRAIGHT), ("LOST", LOST), ("UNIFORM", UNIFORM), ("UNCLEAR", UNCLEAR)])
    lines = "\n".join(f"#define {name} {value} /* {why} */" for name, value, why in defines)
    text = (f"/* {CVA_HEADER}: the expert's constants for {CVA_SOURCE}, generated by tinydrive "
            "(tinydrive/targets/cva_c.py). */\n"
            f"{lines}\n\n/* the expert's states (tinydrive.expert.cva) */\nenum {{ {states} }};\n")
    if not flat_field:
        return "#ifndef TD_CVA_CONFIG_H\n#define TD_CVA_CONFIG_H\n" + text + "#endif\n"
    return (text + f"\n/* the flat field measured on the host (CVA.calibrate); included once, by {CVA_SOURCE} */\n"
            f"static const float td_gain[{width}] = {{\n    {gain_rows}\n}};\n")


def export_cva_c(cva: CVA, out_dir: str | Path) -> tuple[Path, str]:
    """Write the C port of the (calibrated) one-stream expert ``cva`` into ``out_dir`` (the port, copied from the
    package, and its generated header :func:`cva_header`); return source and entry.

    Raises:
        ConfigError: an expert of more than one stream (the firmware runs one car's).
    """
    if cva.streams != 1:
        raise ConfigError(f"a CVA of {cva.streams} streams: the firmware runs one stream")
    out_dir = Path(out_dir)
    (source,) = copy_c_sources(C_DIR, [CVA_SOURCE], out_dir)
    (out_dir / CVA_HEADER).write_text(cva_header(cva))
    return source, "tinydrive_cva_run"


def build_cva_firmware(cva: CVA, out: str | Path, opt: str = "-O2"):
    """Cross-compile the CVA port into ``out/fw.elf`` (the networks' startup and harness, FPU enabled)."""
    from tinydrive.targets.firmware import link_firmware

    out = Path(out)
    source, function = export_cva_c(cva, out / "src")
    return link_firmware(out, function, [str(source)], opt=opt, model="cva", scheme="float32", fpu=True)


def decode_cva_output(raw: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The states and the centres (output pixels, NaN when unknown) from the firmware's ``(N, 7)`` int8 output."""
    raw = np.asarray(raw, dtype=np.int8)
    states = raw[:, 0].astype(np.int64)
    twice = raw[:, 1].view(np.uint8).astype(np.int32) | (raw[:, 2].astype(np.int32) << 8)
    twice = np.where(twice >= 32768, twice - 65536, twice)
    centres = np.where(twice == -32768, np.nan, twice / 2.0)
    return states, centres


def _dset10_streams(data: str | Path | None = None):
    """The published Dset-1.0 test split as the expert sees it: the calibrated CVA and one stream per state."""
    from tinydrive.data import load_dataset
    from tinydrive.expert.cva import CVAConfig
    from tinydrive.data.published import published_path
    from tinydrive.states import STATE_INDEX

    dataset = load_dataset(Path(data) if data is not None else published_path("Dset-1.0"))
    calib = dataset.split("training")
    cva = CVA(1, CVAConfig(input="published"))
    cva.calibrate(calib.lines[calib.states == STATE_INDEX["Crossing"]])
    test = dataset.split("test")
    order = test.stream_order()
    streams = [test.lines[order[test.states[order] == state]] for state in range(NUM_STATES)]
    return cva, [s for s in streams if len(s)]


_CVA_COUNT: dict = {}


def cva_cycles(data: str | Path | None = None, frames: int = 8):
    """The CVA port's cycle count per line (:class:`tinydrive.targets.cycles.CycleCount`), run in unicorn on the
    first ``frames`` frames of each published Dset-1.0 test stream after checking, on those frames, that its
    states equal the Python expert's. None when the published data is missing. Measured once per process and
    data path.

    Raises:
        TargetError: no toolchain, or the port's states differ from the Python expert's (a bug, never used).
    """
    from tinydrive.targets.cycles import count_cycles

    key = str(data)
    if key in _CVA_COUNT:
        return _CVA_COUNT[key]
    try:
        cva, streams = _dset10_streams(data)
    except DatasetError:  # no published data here: no CVA figure (the rows say None)
        _CVA_COUNT[key] = None
        return None
    expected = []
    for stream in streams:
        ref = CVA(1, cva.config)
        ref.gain = cva.gain.copy()
        expected += [ref.update(line[None, :])[0][0] for line in stream[:frames]]
    with tempfile.TemporaryDirectory(prefix="tinydrive-cva-") as tmp:
        firmware = build_cva_firmware(cva, tmp)
        counts = [count_cycles(firmware, stream[:frames]) for stream in streams]
    got = np.concatenate([decode_cva_output(c.logits)[0] for c in counts])
    if not np.array_equal(got, np.asarray(expected)):
        raise TargetError("the CVA's C port gives states that differ from the Python expert's")
    count = counts[0]
    merged = {k: float(np.mean([c.stages.get(k, 0.0) for c in counts])) for k in count.stages}
    count.stages = merged
    count.fetch_misses = {k: float(np.mean([c.fetch_misses.get(k, 0.0) for c in counts])) for k in count.fetch_misses}
    count.data_misses = {k: float(np.mean([c.data_misses.get(k, 0.0) for c in counts])) for k in count.data_misses}
    _CVA_COUNT[key] = count
    return count


def cva_latency_ms(mcu: str, data: str | Path | None = None) -> float | None:
    """The CVA's processing time per line on a Cortex-M4 board (ms), wait states included; None without the
    published data (:func:`cva_cycles`)."""
    from tinydrive.targets.constants import value

    count = cva_cycles(data)
    if count is None:
        return None
    return 1e3 * (count.cycles + count.wait_cycles(int(value(f"{mcu}.flash_wait_states")))) / value(f"{mcu}.clock_hz")


def cva_k64f_ms(data: str | Path | None = None) -> float | None:
    """The CVA's processing time per line on the K64F (ms; the paper: about 2 ms there)."""
    return cva_latency_ms("k64f", data)


__all__ = ["CVA_EXPOSURE_MS", "FPU_FLAGS", "VNN_EXPOSURE_MS", "build_cva_firmware", "cva_cycles", "cva_k64f_ms",
           "cva_latency_ms",
           "decode_cva_output", "export_cva_c"]
