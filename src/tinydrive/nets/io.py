"""Weights on disk: safetensors plus JSON metadata, never pickle.

A weights file holds the network's ``state_dict`` tensors under PyTorch's
names (``features.0.weight``, ``classifier.1.bias``, ...) and, in the
safetensors header, string metadata: ``format``, ``model``, ``classes`` (the
state order, JSON) and whatever the writer adds (seed, version, ...).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import torch

from tinydrive.errors import ModelError, printable
from tinydrive.nets.models import MODEL_NAMES, LineNet, build
from tinydrive.states import STATES
from tinydrive.storage import read_safetensors, save_safetensors
from tinydrive.validate import Fields, parse_json

WEIGHTS_FORMAT = "tinydrive-weights/1"


def save_weights(module: LineNet, path: str | Path, metadata: dict[str, Any] | None = None) -> Path:
    """Write ``module``'s weights to ``path`` atomically; return the path.

    Metadata values that are not strings are stored as JSON.
    """
    path = Path(path)
    meta = {"format": WEIGHTS_FORMAT, "model": module.name, "classes": json.dumps(list(STATES))}
    for key, value in (metadata or {}).items():
        meta[key] = value if isinstance(value, str) else json.dumps(value)
    tensors = {k: v.detach().contiguous().clone() for k, v in module.state_dict().items()}
    return save_safetensors(path, tensors, meta)


def read_metadata(path: str | Path) -> dict[str, str]:
    """Return the string metadata of a weights file.

    Raises:
        ModelError: if the file is missing or not a safetensors file.
    """
    return _read(path)[1]


def _read(path: str | Path) -> tuple[dict, dict[str, str]]:
    path = Path(path)
    if not path.is_file():
        raise ModelError(f"{printable(str(path))}: no such weights file")
    return read_safetensors(path, ModelError, "weights file")


def load_weights(path: str | Path, model: str | None = None) -> LineNet:
    """Return the network stored in a weights file, in eval mode.

    Args:
        model: the expected network name; default the one in the metadata.

    Raises:
        ModelError: if the file is unreadable, names an unknown or different
            model, stores classes in another order, or its tensors do not
            fit the network (the message names the tensor).
    """
    path = Path(path)
    stored, meta = _read(path)
    where = printable(str(path))
    name = model or meta.get("model")
    if not name:
        raise ModelError(f"{where}: metadata has no 'model' field; pass the model name")
    if name not in MODEL_NAMES:
        raise ModelError(f"{where}: metadata field 'model' = {name!r}: expected one of {', '.join(MODEL_NAMES)}")
    if model and meta.get("model") and meta["model"] != model:
        raise ModelError(f"{where}: holds {meta['model']!r} weights, expected {model!r}")
    if "classes" in meta:
        classes = parse_json(meta["classes"], f"{where}: metadata field 'classes'", ModelError)
        Fields({"classes": classes}, where, ModelError, "metadata").classes("classes")
    module = build(name)
    expected = module.state_dict()
    missing = sorted(set(expected) - set(stored))
    extra = sorted(set(stored) - set(expected))
    if missing or extra:
        raise ModelError(f"{where}: tensors do not fit {name}: missing {missing or 'none'}, unexpected "
                         f"{extra or 'none'}")
    tensors = {}
    for key, ref in expected.items():
        array = stored[key]
        if tuple(array.shape) != tuple(ref.shape):
            raise ModelError(f"{where}: tensor {key} has shape {tuple(array.shape)}, "
                             f"{name} expects {tuple(ref.shape)}")
        if array.dtype.kind != "f":
            raise ModelError(f"{where}: tensor {key} has dtype {array.dtype}, expected floating point")
        tensors[key] = torch.from_numpy(array.copy()).to(ref.dtype)
    module.load_state_dict(tensors)
    module.eval()
    return module
