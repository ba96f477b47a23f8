"""Generated C: a self-contained C99 module that runs an int8 model on a microcontroller.

``tinydrive export Q --format c --out DIR`` writes ``DIR/tinydrive_<model>.h``
and ``DIR/tinydrive_<model>.c``: const int8 weights, int32 biases and
requantization tables, the kernels, and one static activation arena sized by
tensor liveness (each layer's input and output live at the two ends of the
arena). No malloc, no floating point, no library beyond ``<stdint.h>``.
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
from tinydrive.errors import ModelError
from tinydrive.quant.model import QuantModel
from tinydrive.states import LINE_WIDTH, NUM_STATES, STATES

_KERNELS = r"""
/* ---- arithmetic (reference: tinydrive/quant/arith.py) ---------------------- */

/* floor(x / 2^s) for s >= 0, without relying on signed right shifts */
static int64_t td_floor_shift(int64_t x, int s)
{
    const int64_t d = (int64_t)1 << s;
    return x >= 0 ? x / d : -((-x + d - 1) / d);
}

#if TD_TFLITE
/* gemmlowp SaturatingRoundingDoublingHighMul */
static int32_t td_srdhm(int32_t a, int32_t b)
{
    int64_t ab, nudge;
    if (a == INT32_MIN && b == INT32_MIN) return INT32_MAX;
    ab = (int64_t)a * (int64_t)b;
    nudge = ab >= 0 ? ((int64_t)1 << 30) : (1 - ((int64_t)1 << 30));
    return (int32_t)((ab + nudge) / ((int64_t)1 << 31)); /* C division truncates toward zero */
}

/* gemmlowp RoundingDivideByPOT: x / 2^e rounded half away from zero */
static int32_t td_rdbpot(int32_t x, int e)
{
    const int64_t mask = ((int64_t)1 << e) - 1;
    const int64_t remainder = (int64_t)x & mask;
    const int64_t threshold = (mask >> 1) + (x < 0 ? 1 : 0);
    return (int32_t)(td_floor_shift(x, e) + (remainder > threshold ? 1 : 0));
}

/* TFLM MultiplyByQuantizedMultiplier (double rounding, the CMSIS-NN default) */
static int32_t td_requant(int32_t acc, int32_t multiplier, int32_t shift)
{
    const int left = shift > 0 ? (int)shift : 0;
    const int right = shift > 0 ? 0 : (int)-shift;
    return td_rdbpot(td_srdhm((int32_t)((int64_t)acc * ((int64_t)1 << left)), multiplier), right);
}
#else
static int32_t td_sat32(int64_t x)
{
    return x > INT32_MAX ? INT32_MAX : (x < INT32_MIN ? INT32_MIN : (int32_t)x);
}

/* power-of-two requantization: (acc + 2^(s-1)) >> s, or a saturated left shift */
static int32_t td_requant(int32_t acc, int32_t multiplier, int32_t shift)
{
    (void)multiplier;
    if (shift > 0) return td_sat32(td_floor_shift((int64_t)acc + ((int64_t)1 << (shift - 1)), (int)shift));
    return td_sat32((int64_t)acc * ((int64_t)1 << (-shift)));
}
#endif

static int8_t td_clamp(int32_t v, int32_t lo, int32_t hi)
{
    return (int8_t)(v < lo ? lo : (v > hi ? hi : v));
}

/* ---- kernels (reference: tinydrive/quant/engine.py) ------------------------ */

/* out[o][t] = clamp(Z_out + requant(bias[o] + sum_{i,k} (in[i][t*stride+k] - Z_in) * w[o][i][k])) */
static void td_conv1d(const int8_t *in, int in_ch, int in_len, const int8_t *w, const int32_t *bias,
                      const int32_t *mult, const int32_t *shift, int out_ch, int kernel, int stride,
                      int32_t in_zero, int32_t out_zero, int32_t act_min, int32_t act_max, int8_t *out)
{
    const int out_len = (in_len - kernel) / stride + 1;
    int o, t, i, k;
    for (o = 0; o < out_ch; ++o) {
        for (t = 0; t < out_len; ++t) {
            int32_t acc = bias[o];
            for (i = 0; i < in_ch; ++i) {
                const int8_t *x = in + i * in_len + t * stride;
                const int8_t *wk = w + (o * in_ch + i) * kernel;
                for (k = 0; k < kernel; ++k) acc += ((int32_t)x[k] - in_zero) * (int32_t)wk[k];
            }
            out[o * out_len + t] = td_clamp(out_zero + td_requant(acc, mult ? mult[o] : 0, shift[o]), act_min,
                                            act_max);
        }
    }
}

static void td_max_pool1d(const int8_t *in, int ch, int in_len, int kernel, int stride, int8_t *out)
{
    const int out_len = (in_len - kernel) / stride + 1;
    int c, t, k;
    for (c = 0; c < ch; ++c) {
        for (t = 0; t < out_len; ++t) {
            int8_t m = in[c * in_len + t * stride];
            for (k = 1; k < kernel; ++k) {
                const int8_t v = in[c * in_len + t * stride + k];
                if (v > m) m = v;
            }
            out[c * out_len + t] = m;
        }
    }
}

/* out[o] = clamp(Z_out + requant(bias[o] + sum_i (in[i] - Z_in) * w[o][i])); in is flattened channel-major */
static void td_fully_connected(const int8_t *in, int n_in, const int8_t *w, const int32_t *bias,
                               const int32_t *mult, const int32_t *shift, int n_out, int32_t in_zero,
                               int32_t out_zero, int32_t act_min, int32_t act_max, int8_t *out)
{
    int o, i;
    for (o = 0; o < n_out; ++o) {
        int32_t acc = bias[o];
        const int8_t *wo = w + o * n_in;
        for (i = 0; i < n_in; ++i) acc += ((int32_t)in[i] - in_zero) * (int32_t)wo[i];
        out[o] = td_clamp(out_zero + td_requant(acc, mult ? mult[o] : 0, shift[o]), act_min, act_max);
    }
}
"""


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
    tables: list[str] = []
    calls: list[str] = []
    flash = model.weight_bytes()  # the const tables written below, nothing else
    for i, layer in enumerate(model.layers):
        src, dst = f"arena + {offsets[i]}", f"arena + {offsets[i + 1]}"
        calls.append(f'    TD_MARK("L{i}");')
        if layer.kind in ("conv", "dense"):
            tables.append(c_array("int8_t", f"L{i}_W", layer.weight))
            tables.append(c_array("int32_t", f"L{i}_B", layer.bias))
            tables.append(c_array("int32_t", f"L{i}_S", layer.shift))
            if model.scheme == "tflite":
                tables.append(c_array("int32_t", f"L{i}_M", layer.multiplier))
        mult = f"L{i}_M" if model.scheme == "tflite" else "0"
        if layer.kind == "conv":
            out_ch, in_ch, k = layer.weight.shape
            calls.append(f"    td_conv1d({src}, {in_ch}, {layer.in_shape[1]}, L{i}_W, L{i}_B, {mult}, L{i}_S, "
                         f"{out_ch}, {k}, {layer.stride}, {layer.in_zero}, {layer.out_zero}, {layer.act_min}, "
                         f"{layer.act_max}, {dst});")
        elif layer.kind == "pool":
            calls.append(f"    td_max_pool1d({src}, {layer.in_shape[0]}, {layer.in_shape[1]}, {layer.kernel}, "
                         f"{layer.stride}, {dst});")
        elif layer.kind == "dense":
            n_out, n_in = layer.weight.shape
            calls.append(f"    td_fully_connected({src}, {n_in}, L{i}_W, L{i}_B, {mult}, L{i}_S, {n_out}, "
                         f"{layer.in_zero}, {layer.out_zero}, {layer.act_min}, {layer.act_max}, {dst});")
        else:
            raise ModelError(f"{name}: layer {i} kind {layer.kind!r} has no C kernel")
    last = offsets[-1]
    guard = f"TINYDRIVE_{name.upper()}_H"
    header = f"""/* {prefix}.h: {name} int8 ({model.scheme} scheme), generated by tinydrive. C99, no malloc, no float. */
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
    source = f"""/* {prefix}.c: {name} int8 ({model.scheme} scheme), generated by tinydrive from the reference engine.
   Flash (weights, biases, requantization tables): {flash} bytes. RAM (activation arena): {arena} bytes. */
#include "{prefix}.h"

#define TD_TFLITE {1 if model.scheme == "tflite" else 0}
#ifndef TD_MARK
#define TD_MARK(name) /* a layer marker for the firmware's cycle counter; nothing here */
#endif
{_KERNELS}
/* ---- parameters ------------------------------------------------------------ */

{"".join(tables)}
static int8_t arena[{arena}];

int {prefix}_run(const uint8_t line[{LINE_WIDTH}], int8_t logits[{NUM_STATES}])
{{
    int i, best = 0;
    TD_MARK("in");
    for (i = 0; i < {LINE_WIDTH}; ++i) arena[{offsets[0]} + i] = (int8_t)((int32_t)line[i] - 128); /* q = x - 128 */
{chr(10).join(calls)}
    TD_MARK("out");
    for (i = 0; i < {NUM_STATES}; ++i) {{
        logits[i] = arena[{last} + i];
        if (logits[i] > logits[best]) best = i;
    }}
    return best;
}}
"""
    h_path = write_artifact(out_dir, f"{prefix}.h", header)
    c_path = write_artifact(out_dir, f"{prefix}.c", source)
    return CModule(header=h_path, source=c_path, flash_bytes=flash, ram_bytes=arena, function=f"{prefix}_run")
