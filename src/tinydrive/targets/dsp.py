"""The ``tinydrive`` firmware backend: generated C with Cortex-M4 DSP kernels (SMLAD, SSAT through ACLE).

The arithmetic is the reference engine's, bit for bit (the firmware test runs
every network of both schemes against it), rearranged for the Cortex-M4:

- **Zero points folded into the bias.** ``sum (q - Z_in) w = sum q w - Z_in sum w``,
  so each output channel's bias becomes ``bias - Z_in * sum(w)`` at export
  and the inner loop multiplies the int8 values themselves.
- **Dual 16-bit MACs.** Activations are kept as int16, weights stored as int16
  pairs, and ``__smlad`` does two multiply-accumulates per instruction. A
  convolution computes 4 output channels x 2 positions per pass (8
  accumulators, each loaded word used twice or four times).
- **Channels-last activations.** Between layers the activations are
  ``[position][channel]``, so the receptive field of one output position is
  a contiguous run of ``K * C`` int16 values: no im2col copy. The first
  convolution (one input channel) reads pairs from two copies of the line,
  one shifted by a pixel, so every pair load is word-aligned.
- **Pooling fused into the convolution.** Requantization and the clamp are
  non-decreasing in the accumulator (the multiplier is positive), so
  ``max(requant(a_k)) = requant(max(a_k))``: a convolution followed by a max
  pool takes the maximum of the raw accumulators and requantizes once per
  pooled output, and computes only the positions some pooling window reads.
- **Cheaper requantization, same values.** For a positive multiplier,
  gemmlowp's SaturatingRoundingDoublingHighMul equals
  ``(a * m + 2^30) >> 31`` (floor), and RoundingDivideByPOT(x, e) equals
  ``(x + 2^(e-1) - (x < 0)) >> e`` for ``e >= 1``; both identities are exact
  (see the proof in docs/targets.md), provided the accumulator stays inside
  the bound :func:`export_dsp_c` checks.

Every stage of the generated ``run`` function is preceded by a marker
(``TD_MARK("L<i>")``, the index of its first layer) that the cycle counter
(:mod:`tinydrive.targets.cycles`) uses to attribute cycles to layers; outside
the firmware build the markers compile to nothing.

The C is in the package's ``targets/c``: ``td_dsp.h`` (helpers, requantization,
buffers), the stage templates ``td_dsp_dot.h``, ``td_dsp_conv.h`` and
``td_dsp_dense.h`` (included once per stage after the generated ``#define``
lines of its parameters) and the entry point ``td_dsp_run.h``; they are copied
beside the generated ``tinydrive_<model>_dsp.c``, which holds the tables, each
stage's parameters and its dot kernel's unrolled instructions.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from tinydrive.deploy.c_export import c_array, c_defines, c_macro
from tinydrive.deploy.csource import copy_c_sources
from tinydrive.errors import ModelError
from tinydrive.quant.model import QLayer, QuantModel
from tinydrive.states import LINE_WIDTH, NUM_STATES

#: Output channels computed per pass of a convolution or dense kernel.
BLOCK = 4
#: int16 elements of each copy of the line (143 + padding, even: the shifted copy starts word-aligned).
_LINE_COPY = LINE_WIDTH + 9
#: Accumulators must stay below this (so that the cheaper rounding identities cannot overflow).
ACC_BOUND = 1 << 30

#: The backend's fixed C (in the package's ``targets/c``): helpers and buffers, the two stage templates, the entry
#: point; copied beside each generated module.
C_DIR = Path(__file__).resolve().with_name("c")
DSP_SOURCES = ["td_dsp.h", "td_dsp_dot.h", "td_dsp_conv.h", "td_dsp_dense.h", "td_dsp_run.h"]


def _pad(n: int, to: int) -> int:
    return -(-n // to) * to


def _aligned(table: str) -> str:
    """A table definition word-aligned (its pairs are read as 32-bit words)."""
    return table.replace("] = {", "] __attribute__((aligned(4))) = {", 1)


def _folded_bias(layer: QLayer, weight: np.ndarray) -> np.ndarray:
    """bias - Z_in * sum(w) per output channel, checked against :data:`ACC_BOUND`."""
    w = weight.astype(np.int64).reshape(weight.shape[0], -1)
    bias = layer.bias.astype(np.int64) - int(layer.in_zero) * w.sum(axis=1)
    left = np.maximum(layer.shift.astype(np.int64), 0) if layer.multiplier is not None and \
        np.any(layer.multiplier) else np.zeros(len(bias), np.int64)
    bound = (np.abs(bias) + 128 * np.abs(w).sum(axis=1)) * (2 ** left)
    if np.any(bound >= ACC_BOUND):
        raise ModelError(f"accumulators of up to {int(bound.max())} exceed the DSP kernels' bound 2^30: "
                         "use --backend reference")
    return bias


def _requant_expr(model: QuantModel, layer: QLayer, name: str, acc: str, channel: str, general: bool = False) -> str:
    """The requantization of ``acc`` reading channel ``channel``'s constants from the tables (``general``: the
    form for any shift, as tables filled at run time need)."""
    short = not general and _right_shifts_only(model, layer)
    if model.scheme == "tflite":
        if short:
            return f"td_rq_right({acc}, {name}_M[{channel}], {name}_RS[{channel}])"
        return f"td_rq({acc}, {name}_M[{channel}], {name}_LS[{channel}], {name}_RS[{channel}])"
    return f"td_rq{'_right' if short else ''}({acc}, {name}_S[{channel}])"


def _right_shifts_only(model: QuantModel, layer: QLayer) -> bool:
    """Whether every channel of ``layer`` shifts right (no left shift): the requantization's short form."""
    shift = layer.shift.astype(np.int64)
    return bool(np.all(shift < 0)) if model.scheme == "tflite" else bool(np.all(shift > 0))


def _channel_constants(model: QuantModel, name: str, layer: QLayer) -> str:
    """C declarations of one output channel's bias and requantization constants (hoisted out of the loop)."""
    common = f"const int32_t bias = {name}_B[c]"
    if model.scheme == "tflite":
        return f"{common}, m = {name}_M[c], ls = {name}_LS[c], rs = {name}_RS[c];"
    return f"{common}, sh = {name}_S[c];"


def _requant_local(model: QuantModel, layer: QLayer, acc: str, general: bool = False) -> str:
    """The requantization of ``acc`` with the hoisted constants (the short form where the layer allows, unless
    ``general``)."""
    short = not general and _right_shifts_only(model, layer)
    if model.scheme == "tflite":
        return f"td_rq_right({acc}, m, rs)" if short else f"td_rq({acc}, m, ls, rs)"
    return f"td_rq_right({acc}, sh)" if short else f"td_rq({acc}, sh)"


def _requant_tables(model: QuantModel, name: str, layer: QLayer, padded: int) -> list[str]:
    extra = padded - len(layer.shift)
    shift = np.concatenate([layer.shift.astype(np.int64), np.zeros(extra, np.int64)])
    if model.scheme == "tflite":
        mult = np.concatenate([layer.multiplier.astype(np.int64), np.full(extra, 1 << 30, np.int64)])
        if np.any(mult <= 0):
            raise ModelError(f"{model.model}: a non-positive requantization multiplier: use --backend reference")
        return [c_array("int32_t", f"{name}_M", mult), c_array("int32_t", f"{name}_LS", np.maximum(shift, 0)),
                c_array("int32_t", f"{name}_RS", np.maximum(-shift, 0))]
    return [c_array("int32_t", f"{name}_S", shift)]


def _runtime_tables(model: QuantModel, name: str, weights: int, padded: int) -> list[str]:
    """RAM tables of a stage whose weights, bias, requantization and clamp a prepare function fills."""
    names = ("M", "LS", "RS") if model.scheme == "tflite" else ("S",)
    return [f"static int16_t {name}_W[{weights}] __attribute__((aligned(4)));\n",
            f"static int32_t {name}_B[{padded}];\n", *[f"static int32_t {name}_{t}[{padded}];\n" for t in names],
            f"static int32_t {name}_z, {name}_lo, {name}_hi;\n"]


def _clamp_defines(name: str, layer: QLayer, runtime: bool) -> list[tuple[str, object]]:
    """The output zero point and clamp of a stage: literals, or (``runtime``) the prepared variables."""
    if runtime:
        return [("TD_OUT_ZERO", f"{name}_z"), ("TD_ACT_MIN", f"{name}_lo"), ("TD_ACT_MAX", f"{name}_hi")]
    return [("TD_OUT_ZERO", layer.out_zero), ("TD_ACT_MIN", layer.act_min), ("TD_ACT_MAX", layer.act_max)]


def _dot_kernel(name: str, n: int, step: int, pass_elems: int) -> str:
    """The generated instructions (``TD_DOT_ASM``) of a naked Thumb-2 function (``c/td_dsp_dot.h``): for each pass, 4 output channels x 2 positions, the ``n``-long dot products.

    ``td_dot_<name>(x, w, acc, x_end)``: positions at ``x`` and ``x + step`` (int16 elements), the block's
    weights at ``w`` as [pair][channel][2], eight int32 sums per pass stored to ``acc`` (position-major),
    then ``x += pass_elems`` until ``x_end``. Registers: r0 x, r1 w, r2-r9 the sums, r10/r11 the two
    positions' pair, r12/lr two channels' weight pair; the loop state lives on the stack.
    """
    pairs = n // 2
    x1, last_w = 2 * step + 4 * (pairs - 1), 16 * pairs - 4
    if x1 > 4095 or last_w > 4095 or 2 * pass_elems > 4095:
        raise ModelError(f"layer {name}: a receptive field of {n} values is too long for the DSP kernel's "
                         "immediate offsets: use --backend reference")
    asm = ["push {r4-r11, lr}", "push {r2, r3}", "1:"]
    for p in range(pairs):
        op = "smuad" if p == 0 else "smlad"
        x, w = 4 * p, 16 * p

        def mac(acc: int, c: str, wr: str) -> str:
            return f"{op} r{acc}, {c}, {wr}" if p == 0 else f"{op} r{acc}, {c}, {wr}, r{acc}"

        asm += [f"ldr r10, [r0, #{x}]", f"ldr r11, [r0, #{2 * step + x}]", f"ldr r12, [r1, #{w}]",
                f"ldr lr, [r1, #{w + 4}]", mac(2, "r10", "r12"), mac(6, "r11", "r12"), mac(3, "r10", "lr"),
                mac(7, "r11", "lr"), f"ldr r12, [r1, #{w + 8}]", f"ldr lr, [r1, #{w + 12}]", mac(4, "r10", "r12"),
                mac(8, "r11", "r12"), mac(5, "r10", "lr"), mac(9, "r11", "lr")]
    asm += ["ldr r10, [sp]", "stm r10!, {r2-r9}", "str r10, [sp]", f"add r0, r0, #{2 * pass_elems}",
            "ldr r10, [sp, #4]", "cmp r0, r10", "bne 1b", "add sp, sp, #8", "pop {r4-r11, pc}"]
    return c_macro("TD_DOT_ASM", [f'"{line}\\n"' for line in asm]) + '#include "td_dsp_dot.h"\n'


def _conv_stage(model: QuantModel, i: int, conv: QLayer, pool: QLayer | None, src: str, dst: str,
                dst_last: bool, runtime: bool = False) -> tuple[list[str], str, int, int]:
    """Tables and the stage function of conv layer ``i`` (and the pool after it); the accumulator words it
    needs and how many elements of its source buffer it reads. ``runtime``: the tables are RAM that
    :func:`export_dsp_runtime_c`'s prepare function fills from a model image, the zero point and clamp
    variables, and the requantization the general form (any shift)."""
    out_ch, in_ch, k = conv.weight.shape
    in_len, out_len, stride = conv.in_shape[1], conv.out_shape[1], conv.stride
    pk, ps = (pool.kernel, pool.stride) if pool is not None else (1, 1)
    pooled = (out_len - pk) // ps + 1
    needed = (pooled - 1) * ps + pk  # conv positions some pooling window reads
    ocp = _pad(out_ch, BLOCK)
    weight = np.zeros((ocp, k, in_ch), np.int64)
    weight[:out_ch] = np.transpose(conv.weight, (0, 2, 1))  # [out][k][in]: channels-last receptive field
    if in_ch == 1:
        n = _pad(k, 2)
        flat = np.zeros((ocp, n), np.int64)
        flat[:, :k] = weight[:, :, 0]
    elif in_ch % 2 == 0:
        n = k * in_ch
        flat = weight.reshape(ocp, n)
    else:
        raise ModelError(f"{model.model}: layer {i} has {in_ch} input channels; the DSP kernels take 1 or an even "
                         "number: use --backend reference")
    bias = np.zeros(ocp, np.int64)
    if not runtime:  # a runtime stage's bias is folded (and bounded) on the device, from the image's weights
        bias[:out_ch] = _folded_bias(conv, conv.weight)
    name = f"L{i}"
    # [block][pair][channel in block][2]: one pointer walks the 4 channels' pairs together
    packed = flat.reshape(ocp // BLOCK, BLOCK, n // 2, 2).transpose(0, 2, 1, 3)
    tables = _runtime_tables(model, name, packed.size, ocp) if runtime else [
        _aligned(c_array("int16_t", f"{name}_W", packed)), c_array("int32_t", f"{name}_B", bias),
        *_requant_tables(model, name, conv, ocp)]
    # the second position's field at a constant distance from the first's (one pointer; the shifted copy of the
    # line sits right after td_x_a); a pass past the last needed position reads the buffers' zero padding
    if in_ch == 1:
        step = _LINE_COPY - 1 + stride if stride % 2 else stride
    else:
        step = stride * in_ch
    store = "int8_t" if dst_last else "int16_t"
    rq = _requant_local(model, conv, "best + bias", general=runtime)
    passes = _pad(needed, 2) // 2
    x_start = f"{src}_a" if in_ch == 1 else src
    pass_elems = 2 * stride * in_ch
    pool_note = f"; fused max pool {pk}/{ps} -> {pooled}" if pool is not None else ""
    body = (f"\n/* layer {i}: conv {in_ch}->{out_ch}, k {k}, stride {stride}, {in_len}->{out_len}{pool_note} "
            f"({needed} positions computed) */\n#define TD_DOT td_dot_{name}\n"
            f"{_dot_kernel(name, n, step, pass_elems)}\n" + c_defines([
                ("TD_STAGE", f"td_stage{i}"), ("TD_W", f"{name}_W"), ("TD_FIELD", n),
                ("TD_STORE", store), ("TD_BLOCKS", ocp // BLOCK), ("TD_OUT_CH", out_ch), ("TD_X", x_start),
                ("TD_X_END", passes * pass_elems), ("TD_POOLED", pooled), ("TD_POOL_KERNEL", pk),
                ("TD_POOL_STRIDE", ps), ("TD_CONSTANTS", _channel_constants(model, name, conv)),
                ("TD_REQUANT", rq), *_clamp_defines(name, conv, runtime)]) + '#include "td_dsp_conv.h"\n')
    # elements of the source buffer the last pass reads (its second position may be past the needed ones)
    reads = (_pad(needed, 2) - 1) * stride * in_ch + n if in_ch > 1 else 0
    return tables, body, _pad(needed, 2) * BLOCK, reads


def _dense_stage(model: QuantModel, i: int, layer: QLayer, src: str, last: bool,
                 runtime: bool = False) -> tuple[list[str], str]:
    n_out, n_in = layer.weight.shape
    weight = layer.weight.astype(np.int64)
    if len(layer.in_shape) == 2:  # after a conv/pool: channel-major columns -> our channels-last activations
        ch, length = layer.in_shape
        weight = weight.reshape(n_out, ch, length).transpose(0, 2, 1).reshape(n_out, n_in)
    ocp, n = _pad(n_out, BLOCK), _pad(n_in, 2)
    flat = np.zeros((ocp, n), np.int64)
    flat[:n_out, :n_in] = weight
    bias = np.zeros(ocp, np.int64)
    if not runtime:
        bias[:n_out] = _folded_bias(layer, layer.weight)
    name = f"L{i}"
    packed = flat.reshape(ocp // BLOCK, BLOCK, n // 2, 2).transpose(0, 2, 1, 3)
    tables = _runtime_tables(model, name, packed.size, ocp) if runtime else [
        _aligned(c_array("int16_t", f"{name}_W", packed)), c_array("int32_t", f"{name}_B", bias),
        *_requant_tables(model, name, layer, ocp)]
    store = "int8_t" if last else "int16_t"
    rq = _requant_expr(model, layer, name, f"a[q] + {name}_B[c]", "c", general=runtime)
    body = f"\n/* layer {i}: dense {n_in}->{n_out} */\n" + c_defines([
        ("TD_STAGE", f"td_stage{i}"), ("TD_W", f"{name}_W"), ("TD_FIELD", n), ("TD_X", src), ("TD_STORE", store),
        ("TD_BLOCKS", ocp // BLOCK), ("TD_OUT_CH", n_out), ("TD_REQUANT", rq),
        *_clamp_defines(name, layer, runtime)]) + '#include "td_dsp_dense.h"\n'
    return tables, body


def export_dsp_c(model: QuantModel, out_dir: str | Path) -> tuple[Path, str]:
    """Write the DSP-kernel module of ``model`` (either scheme) into ``out_dir``; return its source and entry point.

    The entry point has the reference module's API:
    ``int tinydrive_<model>_run(const uint8_t line[143], int8_t logits[7])``.

    Raises:
        ModelError: a layer arrangement the DSP kernels do not cover (a pool not after a convolution,
            an odd input channel count above 1), or accumulators that could exceed the bound the
            kernels' rounding identities need; the message says to use the reference backend.
    """
    return _export(model, out_dir, f"tinydrive_{model.model}", runtime=False)


def export_dsp_runtime_c(model: QuantModel, out_dir: str | Path) -> tuple[Path, str, str]:
    """Write a DSP-kernel module for ``model``'s network and scheme whose tables are filled at run time from a
    model image (tinydrive.link.image's format, checked by the device first), for a firmware whose model
    arrives over the link (the car's accelerator). ``model`` gives the shapes only. Returns the source, the
    entry point (``int <prefix>_run(line, logits)``, as :func:`export_dsp_c`'s) and the prepare function
    (``int <prefix>_prepare(const uint8_t *image)``: 0 when the image's model is loaded; 1 a non-positive
    multiplier, 2 accumulators beyond the kernels' bound: then the reference kernels must run it). The
    generated code includes ``td_device_model.h`` (the image's field offsets).

    Raises:
        ModelError: a network the DSP kernels do not cover.
    """
    prefix = f"tinydrive_{model.model}_{model.scheme}_rt"
    source, entry = _export(model, out_dir, prefix, runtime=True)
    return source, entry, f"{prefix}_prepare"


def _export(model: QuantModel, out_dir: str | Path, prefix: str, runtime: bool) -> tuple[Path, str]:
    layers = model.layers
    if layers[0].kind != "conv" or layers[-1].kind != "dense" or int(np.prod(layers[-1].out_shape)) != NUM_STATES:
        raise ModelError(f"{model.model}: the DSP kernels need a convolution first and a {NUM_STATES}-logit dense "
                         "layer last: use --backend reference")
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    tables: list[str] = []
    stages: list[str] = []
    calls: list[str] = []
    prepare: list[str] = []
    largest, acc_words = LINE_WIDTH + 8, 8
    i, buf = 0, 0
    src = "td_x"
    while i < len(layers):
        layer = layers[i]
        nxt = layers[i + 1] if i + 1 < len(layers) else None
        last = nxt is None
        dst = f"td_buf{buf}"
        if layer.kind == "conv":
            pool = nxt if nxt is not None and nxt.kind == "pool" else None
            t, body, words, reads = _conv_stage(model, i, layer, pool, src, dst, last, runtime)
            largest = max(largest, reads + 8)
            acc_words = max(acc_words, words)
            size = int(np.prod((pool or layer).out_shape))
            step = 2 if pool is not None else 1
        elif layer.kind == "dense":
            t, body = _dense_stage(model, i, layer, src, last, runtime)
            size, step = int(np.prod(layer.out_shape)), 1
        else:
            raise ModelError(f"{model.model}: layer {i} ({layer.kind}) is not after a convolution; the DSP kernels "
                             "fuse pooling into the convolution before it: use --backend reference")
        if runtime:
            prepare.append(_prepare_stage(model, i, layer))
        tables += t
        stages.append(body)
        largest = max(largest, _pad(size, 2) + 8)
        target = "logits" if last else dst
        calls += [f'TD_MARK("L{i}");', f"td_stage{i}({target});"]
        if not last:
            src, buf = dst, 1 - buf
        i += step
    first = layers[0]
    shifted = first.weight.shape[1] == 1 and first.stride % 2 == 1
    source = out_dir / f"{prefix}_dsp.c"
    copy_c_sources(C_DIR, DSP_SOURCES, out_dir)
    kind = " (its tables filled at run time from a model image)" if runtime else ""
    text = (f"""/* {prefix}_dsp.c: {model.model} int8 ({model.scheme} scheme) with Cortex-M4 DSP kernels{kind}, generated by
   tinydrive (tinydrive/targets/dsp.py). The arithmetic is the reference engine's, bit for bit. */
""" + c_defines([("TD_TFLITE", 1 if model.scheme == "tflite" else 0), ("TD_BLOCK", BLOCK),
                ("TD_LINE_COPY", _LINE_COPY), ("TD_BUF_ELEMS", largest), ("TD_ACC_WORDS", acc_words)])
            + '#include "td_dsp.h"\n\n' + "".join(tables) + "".join(stages) + "\n"
            + c_defines([("TD_RUN", f"{prefix}_run"), ("TD_LINE", LINE_WIDTH), ("TD_STATES", NUM_STATES),
                         ("TD_SHIFTED", 1 if shifted else 0)])
            + c_macro("TD_STAGES", calls) + '#include "td_dsp_run.h"\n')
    if runtime:
        text += _prepare_function(model, prefix, prepare)
    source.write_text(text)
    return source, f"{prefix}_run"


def _prepare_stage(model: QuantModel, i: int, layer: QLayer) -> str:
    """C filling stage ``i``'s tables from the image's layer ``i`` (as :func:`_conv_stage` and
    :func:`_dense_stage` arrange them at export, and :func:`_folded_bias` checks them)."""
    name = f"L{i}"
    if layer.kind == "conv":
        out_ch, in_ch, k = layer.weight.shape
        n = _pad(k, 2) if in_ch == 1 else k * in_ch
        # receptive-field element j = kk * in_ch + c of the engine's [out][in][k] weights
        source = (f"const int kk = j / {in_ch}, c = j % {in_ch};\n"
                  f"                if (kk < {k}) v = w[(o * {in_ch} + c) * {k} + kk];")
    else:
        out_ch, n_in = layer.weight.shape
        n = _pad(n_in, 2)
        if len(layer.in_shape) == 2:  # channel-major columns -> channels-last activations
            ch, length = layer.in_shape
            source = (f"const int l = j / {ch}, c = j % {ch};\n"
                      f"                if (j < {n_in}) v = w[o * {n_in} + c * {length} + l];")
        else:
            source = f"if (j < {n_in}) v = w[o * {n_in} + j];"
    ocp = _pad(out_ch, BLOCK)
    if model.scheme == "tflite":
        requant = (f"const int32_t m = o < {out_ch} ? mult[o] : (1 << 30), sh = o < {out_ch} ? shift[o] : 0;\n"
                   f"            if (m <= 0) return 1;\n"
                   f"            {name}_M[o] = m; {name}_LS[o] = sh > 0 ? sh : 0; {name}_RS[o] = sh < 0 ? -sh : 0;\n"
                   f"            left = any_mult && sh > 0 ? sh : 0;")
        mult = "const int32_t *mult = td_rt_array(image, e, TD_IMG_L_MULTIPLIER_OFFSET);\n        int any_mult = 0;\n" \
               f"        if (!mult) return 1;\n        for (o = 0; o < {out_ch}; ++o) any_mult |= mult[o] != 0;\n"
    else:
        requant = f"{name}_S[o] = o < {out_ch} ? shift[o] : 0;\n            left = 0;"
        mult = ""
    return f"""    {{ /* layer {i}: {layer.kind} */
        const uint8_t *e = image + TD_IMG_HEADER_BYTES + {i}u * TD_IMG_LAYER_BYTES;
        const int8_t *w = (const int8_t *)(image + td_rt_u32(e + TD_IMG_L_WEIGHT_OFFSET));
        const int32_t *bias = td_rt_array(image, e, TD_IMG_L_BIAS_OFFSET);
        const int32_t *shift = td_rt_array(image, e, TD_IMG_L_SHIFT_OFFSET);
        const int64_t in_zero = (int8_t)e[TD_IMG_L_IN_ZERO];
        int o, j, left;
        {mult}        if (!shift) return 1;
        {name}_z = (int8_t)e[TD_IMG_L_OUT_ZERO];
        {name}_lo = (int8_t)e[TD_IMG_L_ACT_MIN];
        {name}_hi = (int8_t)e[TD_IMG_L_ACT_MAX];
        for (o = 0; o < {ocp}; ++o) {{
            int64_t sum = 0, sum_abs = 0, b;
            for (j = 0; j < {n}; ++j) {{
                int v = 0;
                if (o < {out_ch}) {{
                {source}
                }}
                {name}_W[(((o / {BLOCK}) * {n // 2} + j / 2) * {BLOCK} + o % {BLOCK}) * 2 + j % 2] = (int16_t)v;
                sum += v;
                sum_abs += v < 0 ? -v : v;
            }}
            b = o < {out_ch} ? (int64_t)(bias ? bias[o] : 0) - in_zero * sum : 0;
            {requant}
            if (((b < 0 ? -b : b) + 128 * sum_abs) * ((int64_t)1 << left) >= ((int64_t)1 << 30)) return 2;
            {name}_B[o] = (int32_t)b;
        }}
    }}
"""


def _prepare_function(model: QuantModel, prefix: str, stages: list[str]) -> str:
    return ("""
/* the image's fields (tinydrive/link/image.py; td_device_model.h): little-endian, arrays 4-aligned */
#include "td_device_model.h"

static uint32_t td_rt_u32(const uint8_t *p)
{
    return (uint32_t)p[0] | (uint32_t)p[1] << 8 | (uint32_t)p[2] << 16 | (uint32_t)p[3] << 24;
}

static const int32_t *td_rt_array(const uint8_t *image, const uint8_t *entry, unsigned field)
{
    const uint32_t offset = td_rt_u32(entry + field), length = td_rt_u32(entry + field + 4);
    return length ? (const int32_t *)(const void *)(image + offset) : (const int32_t *)0;
}

/* fill the tables from a checked image of this network and scheme: 0; 1 a missing array or a non-positive
   multiplier, 2 accumulators beyond 2^30 (the DSP kernels' rounding identities need less) */
int """ + prefix + """_prepare(const uint8_t *image)
{
""" + "".join(stages) + "    return 0;\n}\n")


__all__ = ["ACC_BOUND", "BLOCK", "export_dsp_c", "export_dsp_runtime_c"]
