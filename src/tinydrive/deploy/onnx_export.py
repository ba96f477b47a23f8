"""Float ONNX of a trained network (``tinydrive export Q --format onnx``), checked with onnxruntime.

The graph is PyTorch's own export of the float model the int8 model came
from: input ``line`` float32 ``(batch, 1, 143)`` holding pixel values / 255,
output ``logits`` ``(batch, 7)``; the batch axis is dynamic. :func:`qdq_onnx_bytes`
writes the int8 model itself as a QDQ graph.
"""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np
import torch

from tinydrive.deploy import write_artifact
from tinydrive.nets.models import LineNet, lines_to_input
from tinydrive.states import LINE_WIDTH, NUM_STATES

OPSET = 17


def onnx_bytes(net: LineNet) -> bytes:
    """The ONNX model of ``net`` (eval mode, opset 17, dynamic batch).

    Uses PyTorch's TorchScript exporter (fast, quiet) while this PyTorch has
    it, else the torch.export-based one (needs ``onnxscript``).
    """
    import warnings

    net = net.eval()
    example = torch.zeros(2, 1, LINE_WIDTH)
    buffer = io.BytesIO()
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", DeprecationWarning)  # the legacy exporter announces its removal
            torch.onnx.export(net, (example,), buffer, input_names=["line"], output_names=["logits"],
                              dynamic_axes={"line": {0: "batch"}, "logits": {0: "batch"}}, opset_version=OPSET,
                              dynamo=False)
        return buffer.getvalue()
    except (TypeError, RuntimeError, NotImplementedError):
        batch = torch.export.Dim("batch", min=1)
        program = torch.onnx.export(net, (example,), input_names=["line"], output_names=["logits"],
                                    dynamic_shapes={"x": {0: batch}}, dynamo=True, opset_version=max(OPSET, 18))
        return program.model_proto.SerializeToString()


def export_onnx(net: LineNet, out_dir: str | Path) -> Path:
    """Write ``tinydrive_<model>.onnx`` into ``out_dir``; return its path."""
    return write_artifact(out_dir, f"tinydrive_{net.name}.onnx", onnx_bytes(net))


def export_qdq_onnx(model, out_dir: str | Path) -> Path:
    """Write ``tinydrive_<model>.int8-qdq.onnx`` (see :func:`qdq_onnx_bytes`) into ``out_dir``."""
    return write_artifact(out_dir, f"tinydrive_{model.model}.int8-qdq.onnx", qdq_onnx_bytes(model))


def onnxruntime_logits(model: bytes | str | Path, lines: np.ndarray, fused: bool = False) -> np.ndarray:
    """Float logits of uint8 lines (B, 143) from onnxruntime (CPU).

    ``fused=False`` runs the graph as written (onnxruntime's basic optimizations: a QDQ graph's
    DequantizeLinear -> float op -> QuantizeLinear, the ONNX semantics of the file); ``fused=True``
    lets onnxruntime fuse QDQ pairs into its own integer kernels (its default, ORT_ENABLE_ALL),
    whose requantization rounds otherwise: with onnxruntime 1.32 the int8 logits are 4-16 steps
    from the engine's and the states agree on 94.5-99.8 % of the Dset-1.0 test lines
    (docs/quantization.md), against 1 step and 100 % as written.
    """
    import onnxruntime as ort

    source = model if isinstance(model, bytes) else str(model)
    options = ort.SessionOptions()
    if not fused:
        options.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_BASIC
    session = ort.InferenceSession(source, options, providers=["CPUExecutionProvider"])
    x = lines_to_input(torch.from_numpy(np.ascontiguousarray(lines))).numpy()
    return session.run(["logits"], {"line": x})[0]


@torch.no_grad()
def torch_logits(net: LineNet, lines: np.ndarray) -> np.ndarray:
    """Float logits of uint8 lines from PyTorch, for comparison."""
    return net.eval()(lines_to_input(torch.from_numpy(np.ascontiguousarray(lines)))).numpy()


def qdq_onnx_bytes(model) -> bytes:
    """A QDQ ONNX graph of an int8 model (tflite scheme): the int8 tensors with QuantizeLinear/DequantizeLinear.

    Input ``line`` float32 ``(batch, 1, 143)`` = pixel / 255 (quantized at once
    to the model's int8 input), output ``logits`` float32 ``(batch, 7)`` =
    the dequantized int8 logits. Weights are stored int8 (per output channel,
    axis 0) and biases int32, as DORY / X-CUBE-AI / NNTool read them. Runtimes
    requantize with their own rounding, so this is within an LSB of the
    engine, not bit-exact (use the .tflite or the C for that).

    Raises:
        ModelError: a pow2 model (per-tensor power-of-two scales would do,
            but the first layer folds the input offset, which QDQ cannot express).
    """
    import onnx
    from onnx import TensorProto, helper, numpy_helper

    from tinydrive.errors import ModelError

    if model.scheme != "tflite":
        raise ModelError(f"{model.model}: QDQ ONNX is written for the tflite scheme; this model is {model.scheme}")
    nodes, inits = [], []

    def const(name, array):
        inits.append(numpy_helper.from_array(np.asarray(array), name))
        return name

    def qdq(x, scale, zero, tag):
        s = const(f"{tag}.scale", np.float32(scale))
        z = const(f"{tag}.zero", np.int8(zero))
        nodes.append(helper.make_node("QuantizeLinear", [x, s, z], [f"{tag}.q"]))
        nodes.append(helper.make_node("DequantizeLinear", [f"{tag}.q", s, z], [f"{tag}.dq"]))
        return f"{tag}.dq"

    x = qdq("line", model.input_scale, model.input_zero, "input")
    for i, layer in enumerate(model.layers):
        if layer.kind in ("conv", "dense"):
            w_scale = np.asarray(layer.weight_scale, np.float32)
            w = const(f"l{i}.w", layer.weight.astype(np.int8))
            nodes.append(helper.make_node("DequantizeLinear", [w, const(f"l{i}.w.scale", w_scale),
                                                               const(f"l{i}.w.zero", np.zeros(len(w_scale), np.int8))],
                                          [f"l{i}.w.dq"], axis=0))
            b_scale = (np.float32(layer.in_scale) * w_scale).astype(np.float32)
            b = const(f"l{i}.b", layer.bias.astype(np.int32))
            nodes.append(helper.make_node("DequantizeLinear", [b, const(f"l{i}.b.scale", b_scale),
                                                               const(f"l{i}.b.zero", np.zeros(len(b_scale), np.int32))],
                                          [f"l{i}.b.dq"], axis=0))
            if layer.kind == "conv":
                nodes.append(helper.make_node("Conv", [x, f"l{i}.w.dq", f"l{i}.b.dq"], [f"l{i}.acc"],
                                              kernel_shape=[layer.kernel], strides=[layer.stride]))
            else:
                if i == 0 or model.layers[i - 1].kind != "dense":
                    nodes.append(helper.make_node("Flatten", [x], [f"l{i}.flat"], axis=1))
                    x = f"l{i}.flat"
                nodes.append(helper.make_node("Gemm", [x, f"l{i}.w.dq", f"l{i}.b.dq"], [f"l{i}.acc"], transB=1))
            y = f"l{i}.acc"
            if layer.relu:
                nodes.append(helper.make_node("Relu", [y], [f"l{i}.relu"]))
                y = f"l{i}.relu"
            x = qdq(y, layer.out_scale, layer.out_zero, f"l{i}.out")
        elif layer.kind == "pool":
            nodes.append(helper.make_node("MaxPool", [x], [f"l{i}.pool"], kernel_shape=[layer.kernel],
                                          strides=[layer.stride]))
            x = f"l{i}.pool"
        else:
            raise ModelError(f"{model.model}: layer {i} kind {layer.kind!r} has no ONNX form here")
    nodes.append(helper.make_node("Identity", [x], ["logits"]))
    graph = helper.make_graph(nodes, f"tinydrive_{model.model}_int8_qdq",
                              [helper.make_tensor_value_info("line", TensorProto.FLOAT, ["batch", 1, LINE_WIDTH])],
                              [helper.make_tensor_value_info("logits", TensorProto.FLOAT, ["batch", NUM_STATES])],
                              inits)
    onnx_model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 13)], producer_name="tinydrive")
    onnx.checker.check_model(onnx_model)
    return onnx_model.SerializeToString()
