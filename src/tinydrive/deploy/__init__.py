"""Deployment: the int8 model as generated C, .tflite and .onnx."""

from __future__ import annotations

from pathlib import Path

from tinydrive.storage import check_output_path, write_atomic


def write_artifact(out_dir: str | Path, name: str, data: bytes | str) -> Path:
    """Write ``data`` as ``out_dir/name`` atomically (creating ``out_dir``); return the path.

    Raises:
        StorageError: ``out_dir`` is a file or under one, or the disk refuses the file.
    """
    return write_atomic(check_output_path(out_dir) / name, data)
