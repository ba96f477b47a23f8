"""Deployment: the int8 model as generated C, .tflite and .onnx."""

from __future__ import annotations

from pathlib import Path


def write_artifact(out_dir: str | Path, name: str, data: bytes) -> Path:
    """Write ``data`` as ``out_dir/name`` (creating ``out_dir``); return the path."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    path = out_dir / name
    path.write_bytes(data)
    return path
