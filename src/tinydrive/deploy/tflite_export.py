"""A fully int8 ``.tflite`` flatbuffer of a tflite-scheme model, written without TensorFlow.

Built with the ``tflite`` package's generated schema builders and
``flatbuffers`` (reference/ecosystem.md). The 1-D network becomes the usual
TFLite graph on NHWC tensors with height 1:

    input int8 [1, 1, 143, 1]  (scale 1/255, zero point -128: feed x - 128)
    CONV_2D (VALID, fused RELU, per-channel int8 filter [C_out, 1, K, C_in], int32 bias)
    MAX_POOL_2D (VALID)
    ...
    RESHAPE -> [1, L * C]      (NHWC flattening: the dense weights' columns are permuted to match)
    FULLY_CONNECTED (per-channel int8 weights, int32 bias, fused RELU where the network has one)
    output int8 [1, 7] logits

TFLite derives each requantization multiplier from the float32 scales
stored here exactly as our quantizer did, so TFLite Micro's reference kernels
(double rounding) give the integer engine's logits bit for bit. The pow2
scheme has no such TFLite form (TFLite rounds twice where pow2 shifts once)
and is refused.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from tinydrive.deploy import write_artifact
from tinydrive.errors import ModelError
from tinydrive.quant.model import QuantModel
from tinydrive.states import LINE_WIDTH, NUM_STATES

#: The operator codes of every graph, in this order (an operator's ``opcode`` indexes it).
OPCODES = ("CONV_2D", "MAX_POOL_2D", "RESHAPE", "FULLY_CONNECTED")


def _vector(builder, start_fn, values, prepend):
    start_fn(builder, len(values))
    for v in reversed(values):
        prepend(v)
    return builder.EndVector()


@dataclass
class _Tensor:
    name: str
    shape: list[int]
    type: int  # a tflite TensorType
    scale: list[float] | None
    zero: list[int] | None
    dim: int  # the quantized dimension
    buffer: int  # index into the graph's buffers (0: no data)


@dataclass
class _Op:
    opcode: int  # index into OPCODES
    inputs: list[int]
    outputs: list[int]
    kind: str  # conv, pool, reshape or dense: which options table
    args: tuple


@dataclass
class _Graph:
    """The TFLite graph of a model before serialization: tensors (with their data buffers) and operators."""

    name: str
    buffers: list[bytes] = field(default_factory=lambda: [b""])  # buffer 0: the empty sentinel
    tensors: list[_Tensor] = field(default_factory=list)
    ops: list[_Op] = field(default_factory=list)
    output: int = 0

    def tensor(self, name, shape, ttype, scale=None, zero=None, dim=0, data: bytes | None = None) -> int:
        """Add a tensor (and its constant data, if any); return its index."""
        buf = 0
        if data is not None:
            self.buffers.append(data)
            buf = len(self.buffers) - 1
        self.tensors.append(_Tensor(name, [int(s) for s in shape], ttype, scale, zero, dim, buf))
        return len(self.tensors) - 1


def _conv(graph: _Graph, T, i: int, layer, current: int) -> int:
    relu = T.ActivationFunctionType.RELU if layer.relu else T.ActivationFunctionType.NONE
    w = layer.weight  # (C_out, C_in, K) -> [C_out, 1, K, C_in]
    out_ch, in_ch, k = w.shape
    filt = graph.tensor(f"l{i}.filter", (out_ch, 1, k, in_ch), T.TensorType.INT8, layer.weight_scale,
                        [0] * out_ch, 0, np.ascontiguousarray(w.transpose(0, 2, 1)).astype(np.int8).tobytes())
    bias = graph.tensor(f"l{i}.bias", (out_ch,), T.TensorType.INT32,
                        [float(np.float32(layer.in_scale)) * s for s in layer.weight_scale], [0] * out_ch, 0,
                        layer.bias.astype("<i4").tobytes())
    out = graph.tensor(f"l{i}.out", (1, 1, layer.out_shape[1], out_ch), T.TensorType.INT8, [layer.out_scale],
                       [layer.out_zero])
    graph.ops.append(_Op(0, [current, filt, bias], [out], "conv", (layer.stride, relu)))
    return out


def _pool(graph: _Graph, T, i: int, layer, current: int) -> int:
    ch, _ = layer.in_shape
    out = graph.tensor(f"l{i}.out", (1, 1, layer.out_shape[1], ch), T.TensorType.INT8, [layer.out_scale],
                       [layer.out_zero])
    graph.ops.append(_Op(1, [current], [out], "pool", (layer.kernel, layer.stride)))
    return out


def _dense(graph: _Graph, T, model: QuantModel, i: int, layer, current: int, shape, flat: bool) -> int:
    """A FULLY_CONNECTED, after a RESHAPE to [1, L * C] when its input is not flat yet.

    Raises:
        ModelError: its input count is not what the layer before gives.
    """
    relu = T.ActivationFunctionType.RELU if layer.relu else T.ActivationFunctionType.NONE
    n_out, n_in = layer.weight.shape
    w = layer.weight
    if not flat:
        ch, length = shape
        if ch * length != n_in:
            raise ModelError(f"{model.model}: layer {i} expects {n_in} inputs, the previous gives "
                             f"{ch}x{length}")
        new_shape = graph.tensor(f"l{i}.shape", (2,), T.TensorType.INT32, data=np.array([1, n_in], "<i4").tobytes())
        reshaped = graph.tensor(f"l{i}.flat", (1, n_in), T.TensorType.INT8, [layer.in_scale], [layer.in_zero])
        graph.ops.append(_Op(2, [current, new_shape], [reshaped], "reshape", (n_in,)))
        current = reshaped
        # engine flattens (C, L) channel-major; NHWC flattens (L, C): permute the columns
        w = w.reshape(n_out, ch, length).transpose(0, 2, 1).reshape(n_out, n_in)
    weights = graph.tensor(f"l{i}.weights", (n_out, n_in), T.TensorType.INT8, layer.weight_scale, [0] * n_out, 0,
                           np.ascontiguousarray(w).astype(np.int8).tobytes())
    bias = graph.tensor(f"l{i}.bias", (n_out,), T.TensorType.INT32,
                        [float(np.float32(layer.in_scale)) * s for s in layer.weight_scale], [0] * n_out, 0,
                        layer.bias.astype("<i4").tobytes())
    out = graph.tensor(f"l{i}.out", (1, n_out), T.TensorType.INT8, [layer.out_scale], [layer.out_zero])
    graph.ops.append(_Op(3, [current, weights, bias], [out], "dense", (relu,)))
    return out


def tflite_graph(model: QuantModel, T) -> _Graph:
    """The TFLite graph of ``model`` (``T``: the ``tflite`` schema module): NHWC tensors of height 1, one
    operator per layer and a RESHAPE before the first dense layer (see the module docstring).

    Raises:
        ModelError: a layer kind without a TFLite operator, or inconsistent layer sizes.
    """
    graph = _Graph(name=model.model)
    current = graph.tensor("input", (1, 1, LINE_WIDTH, 1), T.TensorType.INT8, [model.input_scale],
                           [model.input_zero])
    shape = (1, LINE_WIDTH)  # (channels, length) in engine terms
    flat = False
    for i, layer in enumerate(model.layers):
        if layer.kind == "conv":
            current = _conv(graph, T, i, layer, current)
        elif layer.kind == "pool":
            current = _pool(graph, T, i, layer, current)
        elif layer.kind == "dense":
            current = _dense(graph, T, model, i, layer, current, shape, flat)
            flat = True
        else:
            raise ModelError(f"{model.model}: layer {i} kind {layer.kind!r} has no TFLite operator here")
        shape = layer.out_shape if len(layer.out_shape) == 2 else shape
    graph.output = current
    return graph


# ---- the serializer: flatbuffer tables, children before parents ----------------------------------------------

def _write_buffers(b, T, buffers: list[bytes]) -> list[int]:
    offsets = []
    for data in buffers:
        if data:
            # 16-byte aligned data (TFLM reads int32 biases in place)
            b.StartVector(1, len(data), 16)
            b.head = b.head - len(data)
            b.Bytes[b.head:b.head + len(data)] = data
            vec = b.EndVector()  # StartVector recorded the length
            T.BufferStart(b)
            T.BufferAddData(b, vec)
        else:
            T.BufferStart(b)
        offsets.append(T.BufferEnd(b))
    return offsets


def _write_tensor(b, T, t: _Tensor) -> int:
    name = b.CreateString(t.name)
    shp = _vector(b, T.TensorStartShapeVector, t.shape, b.PrependInt32)
    quant = None
    if t.scale is not None:
        sc = _vector(b, T.QuantizationParametersStartScaleVector, [float(np.float32(s)) for s in t.scale],
                     b.PrependFloat32)
        zp = _vector(b, T.QuantizationParametersStartZeroPointVector, [int(z) for z in t.zero], b.PrependInt64)
        T.QuantizationParametersStart(b)
        T.QuantizationParametersAddScale(b, sc)
        T.QuantizationParametersAddZeroPoint(b, zp)
        T.QuantizationParametersAddQuantizedDimension(b, t.dim)
        quant = T.QuantizationParametersEnd(b)
    T.TensorStart(b)
    T.TensorAddShape(b, shp)
    T.TensorAddType(b, t.type)
    T.TensorAddBuffer(b, t.buffer)
    T.TensorAddName(b, name)
    if quant is not None:
        T.TensorAddQuantization(b, quant)
    return T.TensorEnd(b)


def _write_options(b, T, kind: str, args: tuple) -> tuple[int, int]:
    """An operator's options table; returns its offset and its BuiltinOptions type."""
    if kind == "conv":
        stride, relu = args
        T.Conv2DOptionsStart(b)
        T.Conv2DOptionsAddPadding(b, T.Padding.VALID)
        T.Conv2DOptionsAddStrideW(b, stride)
        T.Conv2DOptionsAddStrideH(b, 1)
        T.Conv2DOptionsAddDilationWFactor(b, 1)
        T.Conv2DOptionsAddDilationHFactor(b, 1)
        T.Conv2DOptionsAddFusedActivationFunction(b, relu)
        return T.Conv2DOptionsEnd(b), T.BuiltinOptions.Conv2DOptions
    if kind == "pool":
        kernel, stride = args
        T.Pool2DOptionsStart(b)
        T.Pool2DOptionsAddPadding(b, T.Padding.VALID)
        T.Pool2DOptionsAddStrideW(b, stride)
        T.Pool2DOptionsAddStrideH(b, 1)
        T.Pool2DOptionsAddFilterWidth(b, kernel)
        T.Pool2DOptionsAddFilterHeight(b, 1)
        T.Pool2DOptionsAddFusedActivationFunction(b, T.ActivationFunctionType.NONE)
        return T.Pool2DOptionsEnd(b), T.BuiltinOptions.Pool2DOptions
    if kind == "reshape":
        new_shape = _vector(b, T.ReshapeOptionsStartNewShapeVector, [1, args[0]], b.PrependInt32)
        T.ReshapeOptionsStart(b)
        T.ReshapeOptionsAddNewShape(b, new_shape)
        return T.ReshapeOptionsEnd(b), T.BuiltinOptions.ReshapeOptions
    T.FullyConnectedOptionsStart(b)
    T.FullyConnectedOptionsAddFusedActivationFunction(b, args[0])
    T.FullyConnectedOptionsAddWeightsFormat(b, T.FullyConnectedOptionsWeightsFormat.DEFAULT)
    T.FullyConnectedOptionsAddKeepNumDims(b, False)
    return T.FullyConnectedOptionsEnd(b), T.BuiltinOptions.FullyConnectedOptions


def _write_operator(b, T, op: _Op) -> int:
    options, otype = _write_options(b, T, op.kind, op.args)
    ins = _vector(b, T.OperatorStartInputsVector, op.inputs, b.PrependInt32)
    outs = _vector(b, T.OperatorStartOutputsVector, op.outputs, b.PrependInt32)
    T.OperatorStart(b)
    T.OperatorAddOpcodeIndex(b, op.opcode)
    T.OperatorAddInputs(b, ins)
    T.OperatorAddOutputs(b, outs)
    T.OperatorAddBuiltinOptionsType(b, otype)
    T.OperatorAddBuiltinOptions(b, options)
    return T.OperatorEnd(b)


def _write_subgraph(b, T, graph: _Graph, tensor_offsets: list[int], op_offsets: list[int]) -> int:
    tensors_vec = _vector(b, T.SubGraphStartTensorsVector, tensor_offsets, b.PrependUOffsetTRelative)
    inputs_vec = _vector(b, T.SubGraphStartInputsVector, [0], b.PrependInt32)
    outputs_vec = _vector(b, T.SubGraphStartOutputsVector, [graph.output], b.PrependInt32)
    ops_vec = _vector(b, T.SubGraphStartOperatorsVector, op_offsets, b.PrependUOffsetTRelative)
    sg_name = b.CreateString(graph.name)
    T.SubGraphStart(b)
    T.SubGraphAddTensors(b, tensors_vec)
    T.SubGraphAddInputs(b, inputs_vec)
    T.SubGraphAddOutputs(b, outputs_vec)
    T.SubGraphAddOperators(b, ops_vec)
    T.SubGraphAddName(b, sg_name)
    return T.SubGraphEnd(b)


def serialize_tflite(graph: _Graph, description: str, T) -> bytes:
    """The ``.tflite`` flatbuffer (schema version 3, identifier ``TFL3``) of ``graph``.

    Every table is written before the tables that point at it, in a fixed order (buffers, tensors, operators,
    the subgraph, the operator codes, the model), so the same graph gives the same bytes.
    """
    import flatbuffers

    b = flatbuffers.Builder(4096)
    buffer_offsets = _write_buffers(b, T, graph.buffers)
    tensor_offsets = [_write_tensor(b, T, t) for t in graph.tensors]
    op_offsets = [_write_operator(b, T, op) for op in graph.ops]
    subgraph = _write_subgraph(b, T, graph, tensor_offsets, op_offsets)
    code_offsets = []
    for code in [getattr(T.BuiltinOperator, name) for name in OPCODES]:
        T.OperatorCodeStart(b)
        T.OperatorCodeAddDeprecatedBuiltinCode(b, code)
        T.OperatorCodeAddBuiltinCode(b, code)
        T.OperatorCodeAddVersion(b, 1)
        code_offsets.append(T.OperatorCodeEnd(b))
    codes_vec = _vector(b, T.ModelStartOperatorCodesVector, code_offsets, b.PrependUOffsetTRelative)
    subgraphs_vec = _vector(b, T.ModelStartSubgraphsVector, [subgraph], b.PrependUOffsetTRelative)
    buffers_vec = _vector(b, T.ModelStartBuffersVector, buffer_offsets, b.PrependUOffsetTRelative)
    description_offset = b.CreateString(description)
    T.ModelStart(b)
    T.ModelAddVersion(b, 3)
    T.ModelAddOperatorCodes(b, codes_vec)
    T.ModelAddSubgraphs(b, subgraphs_vec)
    T.ModelAddDescription(b, description_offset)
    T.ModelAddBuffers(b, buffers_vec)
    b.Finish(T.ModelEnd(b), file_identifier=b"TFL3")
    return bytes(b.Output())


def tflite_bytes(model: QuantModel) -> bytes:
    """The ``.tflite`` flatbuffer of ``model`` (tflite scheme only): its graph (:func:`tflite_graph`), serialized
    (:func:`serialize_tflite`).

    Raises:
        ModelError: a pow2 model, or a layer kind without a TFLite operator.
    """
    import tflite as T

    if model.scheme != "tflite":
        raise ModelError(f"{model.model}: the {model.scheme} scheme has no exact .tflite form (TFLite requantizes "
                         f"with a Q31 multiplier and double rounding); quantize with --scheme tflite, or export "
                         f"this model as C")
    return serialize_tflite(tflite_graph(model, T), f"tinydrive {model.model} int8 ({model.scheme})", T)


def export_tflite(model: QuantModel, out_dir: str | Path) -> Path:
    """Write ``tinydrive_<model>.tflite`` into ``out_dir``; return its path."""
    return write_artifact(out_dir, f"tinydrive_{model.model}.tflite", tflite_bytes(model))


def run_tflm(model_bytes: bytes, lines: np.ndarray) -> np.ndarray:
    """Logits (B, 7) int8 from the TFLite Micro Python interpreter, one line at a time."""
    from tflite_micro.python.tflite_micro import runtime

    interp = runtime.Interpreter.from_bytes(model_bytes)
    out = np.empty((len(lines), NUM_STATES), dtype=np.int8)
    for i, line in enumerate(np.asarray(lines)):
        interp.set_input((line.astype(np.int16) - 128).astype(np.int8).reshape(1, 1, LINE_WIDTH, 1), 0)
        interp.invoke()
        out[i] = interp.get_output(0).reshape(-1)
    return out


def run_litert(model_bytes: bytes, lines: np.ndarray, reference_kernels: bool = True) -> np.ndarray:
    """Logits (B, 7) int8 from the LiteRT interpreter (ai-edge-litert).

    ``reference_kernels`` selects LiteRT's reference kernels (``BUILTIN_REF``);
    otherwise LiteRT's default (optimized kernels and the XNNPACK delegate, which
    round once where the reference rounds twice, so logits may differ by 1).
    """
    from ai_edge_litert.interpreter import Interpreter, OpResolverType

    resolver = OpResolverType.BUILTIN_REF if reference_kernels else OpResolverType.AUTO
    interp = Interpreter(model_content=model_bytes, experimental_op_resolver_type=resolver)
    interp.allocate_tensors()
    inp = interp.get_input_details()[0]["index"]
    outp = interp.get_output_details()[0]["index"]
    out = np.empty((len(lines), NUM_STATES), dtype=np.int8)
    for i, line in enumerate(np.asarray(lines)):
        interp.set_tensor(inp, (line.astype(np.int16) - 128).astype(np.int8).reshape(1, 1, LINE_WIDTH, 1))
        interp.invoke()
        out[i] = interp.get_tensor(outp).reshape(-1)
    return out
