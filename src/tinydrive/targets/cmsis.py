"""The ``cmsis-nn`` firmware backend: an int8 model (``tflite`` scheme) through Arm's CMSIS-NN kernels.

CMSIS-NN is used from its source folder, never copied: ``--cmsis-nn DIR``, else
``$TINYDRIVE_CMSIS_NN``, else ``../shared/third_party/CMSIS-NN`` (see
:func:`tinydrive.paths.cmsis_nn_candidates`); the CMSIS-Core headers it needs from ``CMSIS-Core/Include`` beside
it (``$TINYDRIVE_CMSIS_CORE`` overrides). Its int8 sources (the float ones
left out) are compiled once per optimisation level into a static library in
``$TINYDRIVE_CACHE/cmsis-nn``, keyed by the hash of every source and header
and the flags.

The generated module has the reference module's API
(``int tinydrive_<model>_run(const uint8_t line[143], int8_t logits[7])``)
and calls, per layer, ``arm_convolve_wrapper_s8`` (the 1-D convolution as a
1 x K one on a 1 x L image), ``arm_max_pool_s8`` and
``arm_fully_connected_per_channel_s8`` (the tflite scheme's dense layers are
per-channel; ``arm_fully_connected_s8`` is the per-tensor variant).
CMSIS-NN's tensors are channels-last (NHWC), the engine's channel-major, so
the convolution weights are stored as [out][k][in] and the dense layer's
columns are permuted to the channels-last flattening. The glue is C in the
package (``targets/c/td_cmsis.h``: one macro per layer kind; ``td_cmsis_run.h``:
the entry point); the generated module holds the tables, the sizes and the
sequence of layer macros.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import tempfile
from pathlib import Path

import numpy as np

from tinydrive.deploy.c_export import c_array, c_defines, c_macro
from tinydrive.deploy.csource import copy_c_sources
from tinydrive.errors import TargetError
from tinydrive.paths import cache_dir, cmsis_nn_candidates
from tinydrive.quant.model import QuantModel
from tinydrive.states import LINE_WIDTH, NUM_STATES
from tinydrive.storage import private_directory

#: Scratch bytes the firmware gives CMSIS-NN's convolutions (checked against what they ask for at run time).
SCRATCH_BYTES = 16384
#: The glue's fixed C (in the package's ``targets/c``), copied beside each generated module.
C_DIR = Path(__file__).resolve().with_name("c")
CMSIS_SOURCES = ["td_cmsis.h", "td_cmsis_run.h"]


def cmsis_nn_dir(override: str | Path | None = None) -> Path:
    """Return the CMSIS-NN source folder (see the module docstring).

    Raises:
        TargetError: it is not there (says where it looked and how to point elsewhere).
    """
    candidates = [Path(override)] if override is not None else cmsis_nn_candidates()
    for folder in candidates:
        if (folder / "Include" / "arm_nnfunctions.h").is_file():
            return folder
    raise TargetError(f"{', '.join(map(str, candidates))}: no CMSIS-NN here (expected Include/arm_nnfunctions.h); "
                      "pass --cmsis-nn DIR or set TINYDRIVE_CMSIS_NN to a CMSIS-NN source folder")


def cmsis_core_include(cmsis_nn: Path) -> Path:
    """Return the CMSIS-Core include folder (``$TINYDRIVE_CMSIS_CORE``, else ``CMSIS-Core/Include`` beside CMSIS-NN).

    Raises:
        TargetError: the headers are not there.
    """
    base = Path(os.environ["TINYDRIVE_CMSIS_CORE"]) if os.environ.get("TINYDRIVE_CMSIS_CORE") else \
        cmsis_nn.parent / "CMSIS-Core"
    include = base / "Include" if (base / "Include").is_dir() else base
    if not (include / "cmsis_compiler.h").is_file():
        raise TargetError(f"{include}: no CMSIS-Core headers here (expected cmsis_compiler.h); set "
                          "TINYDRIVE_CMSIS_CORE to the CMSIS-Core folder")
    return include


def _int8_sources(cmsis_nn: Path) -> list[Path]:
    return sorted(p for p in (cmsis_nn / "Source").rglob("*.c") if not p.name.endswith(("_f16.c", "_f32.c")))


def cmsis_nn_library(cc: str, cpu_flags: list[str], opt: str, cmsis_nn: Path) -> Path:
    """Return the static library of CMSIS-NN's int8 kernels for these flags: cached, or built now.

    Raises:
        TargetError: a source failed to compile (the file and the compiler's first lines named).
    """
    core = cmsis_core_include(cmsis_nn)
    sources = _int8_sources(cmsis_nn)
    # not -ffreestanding: CMSIS-NN reads unaligned words with memcpy(&v, p, 4), which GCC inlines only as a builtin
    flags = [*cpu_flags, opt, "-std=c99", "-ffunction-sections", "-fdata-sections",
             "-I", str(cmsis_nn / "Include"), "-I", str(core)]
    digest = hashlib.sha256(" ".join([cc, *flags[:-4]]).encode())
    for path in [*sources, *sorted((cmsis_nn / "Include").rglob("*.h")), *sorted(core.rglob("*.h"))]:
        digest.update(path.name.encode() + path.read_bytes())
    key = digest.hexdigest()[:16]
    folder = private_directory(cache_dir() / "cmsis-nn") or Path(tempfile.mkdtemp(prefix="tinydrive-cmsis-nn-"))
    library = folder / f"libcmsisnn-{key}.a"
    if library.is_file():
        return library
    ar = shutil.which("arm-none-eabi-ar")
    if ar is None:
        raise TargetError("arm-none-eabi-ar not found: install Debian's binutils-arm-none-eabi")
    with tempfile.TemporaryDirectory(dir=folder) as tmp:
        objects = []
        for i, source in enumerate(sources):
            obj = Path(tmp) / f"{i:04d}-{source.stem}.o"
            result = subprocess.run([cc, *flags, "-c", str(source), "-o", str(obj)], capture_output=True, text=True)
            if result.returncode != 0:
                raise TargetError(f"{source}: CMSIS-NN failed to compile: {result.stderr.strip()[:500]}")
            objects.append(str(obj))
        staged = Path(tmp) / "lib.a"
        result = subprocess.run([ar, "rcs", str(staged), *objects], capture_output=True, text=True)
        if result.returncode != 0:
            raise TargetError(f"{ar} failed: {result.stderr.strip()[:300]}")
        os.replace(staged, library)
    return library


def _layer_code(model: QuantModel) -> tuple[list[str], list[str], int]:
    """The const tables of every layer, its call of a ``c/td_cmsis.h`` layer macro (after its marker), and the
    activation buffers' size.

    Raises:
        TargetError: a layer kind with no CMSIS-NN kernel here.
    """
    tables, calls = [], []
    largest = LINE_WIDTH
    for i, layer in enumerate(model.layers):
        largest = max(largest, int(np.prod(layer.out_shape)))
        src, dst = ("td_a", "td_b") if i % 2 == 0 else ("td_b", "td_a")
        calls.append(f'TD_MARK("L{i}");')
        params = f"L{i}_W, L{i}_B, L{i}_M, L{i}_S, {-layer.in_zero}, {layer.out_zero}"
        if layer.kind == "conv":
            out_ch, in_ch, k = layer.weight.shape
            tables.append(c_array("int8_t", f"L{i}_W", np.transpose(layer.weight, (0, 2, 1))))  # [out][k][in]
            tables += [c_array("int32_t", f"L{i}_B", layer.bias), c_array("int32_t", f"L{i}_M", layer.multiplier),
                       c_array("int32_t", f"L{i}_S", layer.shift)]
            calls.append(f"TD_CMSIS_CONV({src}, {dst}, {params}, {layer.stride}, {layer.act_min}, {layer.act_max}, "
                         f"{layer.in_shape[1]}, {in_ch}, {out_ch}, {k}, {layer.out_shape[1]});")
        elif layer.kind == "pool":
            ch, in_len = layer.in_shape
            calls.append(f"TD_CMSIS_POOL({src}, {dst}, {layer.stride}, {layer.kernel}, {in_len}, {ch}, "
                         f"{layer.out_shape[1]});")
        elif layer.kind == "dense":
            n_out, n_in = layer.weight.shape
            weight = layer.weight
            if len(layer.in_shape) == 2:  # after a conv/pool: (C, L) channel-major -> channels-last columns
                ch, length = layer.in_shape
                weight = weight.reshape(n_out, ch, length).transpose(0, 2, 1).reshape(n_out, n_in)
            tables += [c_array("int8_t", f"L{i}_W", weight), c_array("int32_t", f"L{i}_B", layer.bias),
                       c_array("int32_t", f"L{i}_M", layer.multiplier), c_array("int32_t", f"L{i}_S", layer.shift)]
            calls.append(f"TD_CMSIS_DENSE({src}, {dst}, {params}, {layer.act_min}, {layer.act_max}, {n_in}, "
                         f"{n_out});")
        else:
            raise TargetError(f"{model.model}: layer {i} kind {layer.kind!r} has no CMSIS-NN kernel here")
    return tables, calls, largest


def export_cmsis_c(model: QuantModel, out_dir: str | Path) -> tuple[Path, str]:
    """Write the CMSIS-NN module of ``model`` into ``out_dir`` (the generated ``tinydrive_<model>_cmsis.c`` and the
    glue it includes, ``c/td_cmsis.h`` and ``c/td_cmsis_run.h``); return its source path and entry point.

    Raises:
        TargetError: the model is not of the ``tflite`` scheme (CMSIS-NN's int8 kernels follow the
            TFLite int8 specification), or has a layer kind with no CMSIS-NN kernel here.
    """
    if model.scheme != "tflite":
        raise TargetError(f"{model.model}: the cmsis-nn backend needs a model of the tflite scheme (CMSIS-NN follows "
                          f"the TFLite int8 specification); this one is {model.scheme!r}: quantize with "
                          "--scheme tflite, or use --backend reference")
    out_dir = Path(out_dir)
    prefix = f"tinydrive_{model.model}"
    tables, calls, largest = _layer_code(model)
    copy_c_sources(C_DIR, CMSIS_SOURCES, out_dir)
    last = "td_b" if len(model.layers) % 2 == 1 else "td_a"
    source = out_dir / f"{prefix}_cmsis.c"
    source.write_text(
        f"/* {prefix}_cmsis.c: {model.model} int8 (tflite scheme) through CMSIS-NN, generated by tinydrive. */\n"
        + c_defines([("TD_SCRATCH", SCRATCH_BYTES), ("TD_ACT_ELEMS", largest)]) + '#include "td_cmsis.h"\n\n'
        + "".join(tables) + "\n"
        + c_defines([("TD_RUN", f"{prefix}_run"), ("TD_LINE", LINE_WIDTH), ("TD_STATES", NUM_STATES),
                    ("TD_LAST", last)])
        + c_macro("TD_LAYERS", calls) + '#include "td_cmsis_run.h"\n')
    return source, f"{prefix}_run"


__all__ = ["SCRATCH_BYTES", "cmsis_core_include", "cmsis_nn_dir", "cmsis_nn_library", "export_cmsis_c"]
