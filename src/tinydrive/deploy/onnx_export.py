"""Float ONNX of a trained network (``tinydrive export Q --format onnx``), checked with onnxruntime.

The graph is PyTorch's own export of the float model the int8 model came
from: input ``line`` float32 ``(batch, 1, 143)`` holding pixel values / 255,
output ``logits`` ``(batch, 7)``; the batch axis is dynamic. A QDQ variant is
not written.
"""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np
import torch

from tinydrive.nets.models import LineNet, lines_to_input
from tinydrive.states import LINE_WIDTH

OPSET = 17


def onnx_bytes(net: LineNet) -> bytes:
    """The ONNX model of ``net`` (eval mode, opset 17)."""
    net = net.eval()
    example = torch.zeros(1, 1, LINE_WIDTH)
    buffer = io.BytesIO()
    torch.onnx.export(net, (example,), buffer, input_names=["line"], output_names=["logits"],
                      dynamic_axes={"line": {0: "batch"}, "logits": {0: "batch"}}, opset_version=OPSET,
                      dynamo=False)
    return buffer.getvalue()


def export_onnx(net: LineNet, out_dir: str | Path) -> Path:
    """Write ``tinydrive_<model>.onnx`` into ``out_dir``; return its path."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    path = out_dir / f"tinydrive_{net.name}.onnx"
    path.write_bytes(onnx_bytes(net))
    return path


def onnxruntime_logits(model: bytes | str | Path, lines: np.ndarray) -> np.ndarray:
    """Float logits of uint8 lines (B, 143) from onnxruntime (CPU)."""
    import onnxruntime as ort

    source = model if isinstance(model, bytes) else str(model)
    session = ort.InferenceSession(source, providers=["CPUExecutionProvider"])
    x = lines_to_input(torch.from_numpy(np.ascontiguousarray(lines))).numpy()
    return session.run(["logits"], {"line": x})[0]


@torch.no_grad()
def torch_logits(net: LineNet, lines: np.ndarray) -> np.ndarray:
    """Float logits of uint8 lines from PyTorch, for comparison."""
    return net.eval()(lines_to_input(torch.from_numpy(np.ascontiguousarray(lines)))).numpy()
