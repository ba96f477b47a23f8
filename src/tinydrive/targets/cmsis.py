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
columns are permuted to the channels-last flattening.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import tempfile
from pathlib import Path

import numpy as np

from tinydrive.deploy.c_export import c_array
from tinydrive.errors import TargetError
from tinydrive.paths import cache_dir, cmsis_nn_candidates
from tinydrive.quant.model import QuantModel
from tinydrive.states import LINE_WIDTH, NUM_STATES
from tinydrive.storage import private_directory

#: Scratch bytes the firmware gives CMSIS-NN's convolutions (checked against what they ask for at run time).
SCRATCH_BYTES = 16384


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


def export_cmsis_c(model: QuantModel, out_dir: str | Path) -> tuple[Path, str]:
    """Write the CMSIS-NN module of ``model`` into ``out_dir``; return its source path and entry point.

    Raises:
        TargetError: the model is not of the ``tflite`` scheme (CMSIS-NN's int8 kernels follow the
            TFLite int8 specification), or has a layer kind with no CMSIS-NN kernel here.
    """
    if model.scheme != "tflite":
        raise TargetError(f"{model.model}: the cmsis-nn backend needs a model of the tflite scheme (CMSIS-NN follows "
                          f"the TFLite int8 specification); this one is {model.scheme!r}: quantize with "
                          "--scheme tflite, or use --backend reference")
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    prefix = f"tinydrive_{model.model}"
    tables, calls = [], []
    largest = LINE_WIDTH
    for i, layer in enumerate(model.layers):
        largest = max(largest, int(np.prod(layer.out_shape)))
        src, dst = ("td_a", "td_b") if i % 2 == 0 else ("td_b", "td_a")
        calls.append(f'    TD_MARK("L{i}");')
        if layer.kind == "conv":
            out_ch, in_ch, k = layer.weight.shape
            in_len = layer.in_shape[1]
            out_len = layer.out_shape[1]
            tables.append(c_array("int8_t", f"L{i}_W", np.transpose(layer.weight, (0, 2, 1))))  # [out][k][in]
            tables += [c_array("int32_t", f"L{i}_B", layer.bias), c_array("int32_t", f"L{i}_M", layer.multiplier),
                       c_array("int32_t", f"L{i}_S", layer.shift)]
            calls.append(f"""    {{
        const cmsis_nn_conv_params cp = {{.input_offset = {-layer.in_zero}, .output_offset = {layer.out_zero},
            .stride = {{.w = {layer.stride}, .h = 1}}, .padding = {{.w = 0, .h = 0}}, .dilation = {{.w = 1, .h = 1}},
            .activation = {{.min = {layer.act_min}, .max = {layer.act_max}}}}};
        const cmsis_nn_per_channel_quant_params qp = {{(int32_t *)L{i}_M, (int32_t *)L{i}_S}};
        const cmsis_nn_dims in = {{1, 1, {in_len}, {in_ch}}}, f = {{{out_ch}, 1, {k}, {in_ch}}};
        const cmsis_nn_dims b = {{1, 1, 1, {out_ch}}}, o = {{1, 1, {out_len}, {out_ch}}};
        if (arm_convolve_wrapper_s8_get_buffer_size(&cp, &in, &f, &o) > TD_SCRATCH) return -1;
        if (arm_convolve_wrapper_s8(&ctx, &cp, &qp, &in, {src}, &f, L{i}_W, &b, L{i}_B, &o, {dst}) != ARM_CMSIS_NN_SUCCESS)
            return -1;
    }}""")
        elif layer.kind == "pool":
            ch, in_len = layer.in_shape
            out_len = layer.out_shape[1]
            calls.append(f"""    {{
        const cmsis_nn_pool_params pp = {{.stride = {{.w = {layer.stride}, .h = 1}}, .padding = {{.w = 0, .h = 0}},
            .activation = {{.min = -128, .max = 127}}}};
        const cmsis_nn_dims in = {{1, 1, {in_len}, {ch}}}, f = {{1, 1, {layer.kernel}, 1}}, o = {{1, 1, {out_len}, {ch}}};
        if (arm_max_pool_s8(&ctx, &pp, &in, {src}, &f, &o, {dst}) != ARM_CMSIS_NN_SUCCESS) return -1;
    }}""")
        elif layer.kind == "dense":
            n_out, n_in = layer.weight.shape
            weight = layer.weight
            if len(layer.in_shape) == 2:  # after a conv/pool: (C, L) channel-major -> channels-last columns
                ch, length = layer.in_shape
                weight = weight.reshape(n_out, ch, length).transpose(0, 2, 1).reshape(n_out, n_in)
            tables += [c_array("int8_t", f"L{i}_W", weight), c_array("int32_t", f"L{i}_B", layer.bias),
                       c_array("int32_t", f"L{i}_M", layer.multiplier), c_array("int32_t", f"L{i}_S", layer.shift)]
            calls.append(f"""    {{
        const cmsis_nn_fc_params fp = {{.input_offset = {-layer.in_zero}, .filter_offset = 0,
            .output_offset = {layer.out_zero}, .activation = {{.min = {layer.act_min}, .max = {layer.act_max}}}}};
        const cmsis_nn_per_channel_quant_params qp = {{(int32_t *)L{i}_M, (int32_t *)L{i}_S}};
        const cmsis_nn_dims in = {{1, 1, 1, {n_in}}}, f = {{{n_in}, 1, 1, {n_out}}};
        const cmsis_nn_dims b = {{1, 1, 1, {n_out}}}, o = {{1, 1, 1, {n_out}}};
        if (arm_fully_connected_per_channel_s8(&ctx, &fp, &qp, &in, {src}, &f, L{i}_W, &b, L{i}_B, &o, {dst})
            != ARM_CMSIS_NN_SUCCESS) return -1;
    }}""")
        else:
            raise TargetError(f"{model.model}: layer {i} kind {layer.kind!r} has no CMSIS-NN kernel here")
    last = "td_b" if len(model.layers) % 2 == 1 else "td_a"
    source = out_dir / f"{prefix}_cmsis.c"
    source.write_text(f"""/* {prefix}_cmsis.c: {model.model} int8 (tflite scheme) through CMSIS-NN, generated by tinydrive. */
#include <stdint.h>
#include "arm_nnfunctions.h"

#define TD_SCRATCH {SCRATCH_BYTES}
#ifndef TD_MARK
#define TD_MARK(name)
#endif

{"".join(tables)}
static int8_t td_a[{largest}], td_b[{largest}];
static int16_t td_scratch[TD_SCRATCH / 2];

int {prefix}_run(const uint8_t line[{LINE_WIDTH}], int8_t logits[{NUM_STATES}])
{{
    cmsis_nn_context ctx = {{td_scratch, TD_SCRATCH}};
    int i, best = 0;
    TD_MARK("in");
    for (i = 0; i < {LINE_WIDTH}; ++i) td_a[i] = (int8_t)((int32_t)line[i] - 128);
{chr(10).join(calls)}
    TD_MARK("out");
    for (i = 0; i < {NUM_STATES}; ++i) {{
        logits[i] = {last}[i];
        if (logits[i] > logits[best]) best = i;
    }}
    return best;
}}
""")
    return source, f"{prefix}_run"


__all__ = ["SCRATCH_BYTES", "cmsis_core_include", "cmsis_nn_dir", "cmsis_nn_library", "export_cmsis_c"]
