"""Generated C: a self-contained C99 module that runs an int8 model on a microcontroller.

``tinydrive export Q --format c --out DIR`` writes ``DIR/tinydrive_<model>.h``
and ``DIR/tinydrive_<model>.c``: const int8 weights, int32 biases and
requantization tables, the kernels, and one static activation arena sized by
tensor liveness (each layer's input and output live at the two ends of the
arena). No malloc, no floating point, no library beyond ``<stdint.h>``. The
kernels are C in the package (``deploy/c/td_reference.c``), pasted into the
generated source so that the module stays two files; what is generated is the
tables, the sizes and the sequence of kernel calls (``TD_LAYERS``).
The API::

    int tinydrive_<model>_run(const uint8_t line[143], int8_t logits[7]);

returns the state index (argmax of the logits, first maximum on ties). The
arithmetic is the reference engine's (:mod:`tinydrive.quant.engine`), bit for
bit; signed right shifts are written as floor divisions so that nothing
depends on implementation-defined behaviour.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from tinydrive.deploy import write_artifact
from tinydrive.deploy.csource import c_source
from tinydrive.errors import ModelError
from tinydrive.quant.model import QuantModel
from tinydrive.states import LINE_WIDTH, NUM_STATES, STATES

#: The reference kernels (arithmetic and one function per operator), pasted into every generated module.
C_DIR = Path(__file__).resolve().with_name("c")
KERNELS_FILE = "td_reference.c"


@dataclass
class CModule:
    """What :func:`export_c` wrote and what it needs on the target."""

    header: Path
    source: Path
    flash_bytes: int  # const weights, biases and requantization tables
    ram_bytes: int  # the static activation arena
    function: str

    def to_json(self) -> dict:
        """Paths, sizes in bytes and the entry point."""
        return {"header": str(self.header), "source": str(self.source), "flash_bytes": self.flash_bytes,
                "ram_bytes": self.ram_bytes, "function": self.function}


def c_array(ctype: str, name: str, values: np.ndarray, per_line: int = 24) -> str:
    """Return ``values`` as a C99 ``static const`` array definition named ``name``."""
    flat = [int(v) for v in np.asarray(values).ravel()]
    rows = [", ".join(str(v) for v in flat[i:i + per_line]) for i in range(0, len(flat), per_line)]
    body = ",\n    ".join(rows)
    return f"static const {ctype} {name}[{len(flat)}] = {{\n    {body}\n}};\n"


def _size(shape: tuple[int, ...]) -> int:
    return int(np.prod(shape))


def arena_plan(model: QuantModel) -> tuple[int, list[int]]:
    """Arena bytes and the offset of every tensor (input, then each layer's output).

    Tensor i and tensor i+1 are alive together (a layer's input and output);
    even tensors sit at the start of the arena, odd ones at its end, so the
    arena is the largest input + output pair.
    """
    sizes = [LINE_WIDTH] + [_size(layer.out_shape) for layer in model.layers]
    arena = max(sizes[i] + sizes[i + 1] for i in range(len(sizes) - 1))
    offsets = [0 if i % 2 == 0 else arena - size for i, size in enumerate(sizes)]
    return arena, offsets


def _layer_code(model: QuantModel, offsets: list[int]) -> tuple[list[str], list[str]]:
    """The const tables of every layer and its kernel call (after its marker), reading and writing the arena.

    Raises:
        ModelError: a layer kind without a C kernel.
    """
    tables: list[str] = []
    calls: list[str] = []
    for i, layer in enumerate(model.layers):
        src, dst = f"arena + {offsets[i]}", f"arena + {offsets[i + 1]}"
        calls.append(f'TD_MARK("L{i}");')
        if layer.kind in ("conv", "dense"):
            tables.append(c_array("int8_t", f"L{i}_W", layer.weight))
            tables.append(c_array("int32_t", f"L{i}_B", layer.bias))
            tables.append(c_array("int32_t", f"L{i}_S", layer.shift))
            if model.scheme == "tflite":
                tables.append(c_array("int32_t", f"L{i}_M", layer.multiplier))
        mult = f"L{i}_M" if model.scheme == "tflite" else "0"
        if layer.kind == "conv":
            out_ch, in_ch, k = layer.weight.shape
            calls.append(f"td_conv1d({src}, {in_ch}, {layer.in_shape[1]}, L{i}_W, L{i}_B, {mult}, L{i}_S, "
                         f"{out_ch}, {k}, {layer.stride}, {layer.in_zero}, {layer.out_zero}, {layer.act_min}, "
                         f"{layer.act_max}, {dst});")
        elif layer.kind == "pool":
            calls.append(f"td_max_pool1d({src}, {layer.in_shape[0]}, {layer.in_shape[1]}, {layer.kernel}, "
                         f"{layer.stride}, {dst});")
        elif layer.kind == "dense":
            n_out, n_in = layer.weight.shape
            calls.append(f"td_fully_connected({src}, {n_in}, L{i}_W, L{i}_B, {mult}, L{i}_S, {n_out}, "
                         f"{layer.in_zero}, {layer.out_zero}, {layer.act_min}, {layer.act_max}, {dst});")
        else:
            raise ModelError(f"{model.model}: layer {i} kind {layer.kind!r} has no C kernel")
    return tables, calls


def c_macro(name: str, statements: list[str]) -> str:
    """A ``#define`` of ``name`` as ``statements``, one per continued line (a generated sequence of C statements)."""
    body = " \\\n".join(f"    {s}" for s in statements)
    return f"#define {name} \\\n{body}\n"


def c_defines(pairs: list[tuple[str, object]]) -> str:
    """``#define NAME value`` lines, in order (the generated parameters of a C template)."""
    return "".join(f"#define {name} {value}\n" for name, value in pairs)


def _header(model: QuantModel, prefix: str, arena: int, flash: int) -> str:
    """The generated module's header: sizes, the state order and the entry point's declaration."""
    guard = f"TINYDRIVE_{model.model.upper()}_H"
    return f"""/* {prefix}.h: {model.model} int8 ({model.scheme} scheme), generated by tinydrive. C99, no malloc, no float. */
#ifndef {guard}
#define {guard}

#include <stdint.h>

#define {prefix.upper()}_INPUT {LINE_WIDTH}
#define {prefix.upper()}_OUTPUT {NUM_STATES}
#define {prefix.upper()}_ARENA_BYTES {arena}
#define {prefix.upper()}_FLASH_BYTES {flash}

/* States, in logit order: {", ".join(f"{i} {s}" for i, s in enumerate(STATES))} */

/* Runs the network on one line scan (143 uint8 pixels) and writes the 7 int8
   logits (real value = {model.output_scale!r} * (logit - ({model.output_zero}))).
   Returns the state index: the first largest logit. Not reentrant: one static arena. */
int {prefix}_run(const uint8_t line[{LINE_WIDTH}], int8_t logits[{NUM_STATES}]);

#endif
"""


def export_c(model: QuantModel, out_dir: str | Path) -> CModule:
    """Write the C module of ``model`` into ``out_dir``; return its paths and sizes.

    Raises:
        ModelError: a layer kind the generator does not know, or a model
            whose output is not 7 logits.
    """
    out_dir = Path(out_dir)
    name = model.model
    prefix = f"tinydrive_{name}"
    if _size(model.layers[-1].out_shape) != NUM_STATES:
        raise ModelError(f"{name}: the last layer gives {model.layers[-1].out_shape}, expected {NUM_STATES} logits")
    arena, offsets = arena_plan(model)
    tables, calls = _layer_code(model, offsets)
    flash = model.weight_bytes()  # the const tables written below, nothing else
    source = f"""/* {prefix}.c: {name} int8 ({model.scheme} scheme), generated by tinydrive from the reference engine.
   Flash (weights, biases, requantization tables): {flash} bytes. RAM (activation arena): {arena} bytes. */
#include "{prefix}.h"

/* ---- generated: the scheme, the sizes, the layers (tinydrive/deploy/c_export.py) ---- */

#define TD_TFLITE {1 if model.scheme == "tflite" else 0}
#define TD_RUN {prefix}_run
#define TD_INPUT {LINE_WIDTH}
#define TD_OUTPUT {NUM_STATES}
#define TD_IN_OFFSET {offsets[0]}
#define TD_OUT_OFFSET {offsets[-1]}
{c_macro("TD_LAYERS", calls)}
{"".join(tables)}
static int8_t arena[{arena}];

/* ---- the kernels and the entry point (tinydrive/deploy/c/{KERNELS_FILE}) ---- */

{c_source(C_DIR, KERNELS_FILE)}"""
    h_path = write_artifact(out_dir, f"{prefix}.h", _header(model, prefix, arena, flash))
    c_path = write_artifact(out_dir, f"{prefix}.c", source)
    return CModule(header=h_path, source=c_path, flash_bytes=flash, ram_bytes=arena, function=f"{prefix}_run")
