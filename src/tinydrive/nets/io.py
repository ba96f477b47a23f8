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

from safetensors import SafetensorError, safe_open

from tinydrive.errors import ModelError, printable
from tinydrive.nets.models import MODEL_NAMES, LineNet, build
from tinydrive.states import STATES
from tinydrive.storage import save_safetensors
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
    path = Path(path)
    if not path.is_file():
        raise ModelError(f"{printable(str(path))}: no such weights file")
    try:
        with safe_open(str(path), framework="pt") as fh:
            return dict(fh.metadata() or {})
    except (SafetensorError, OSError, ValueError) as exc:
        raise ModelError(f"{printable(str(path))}: not a safetensors weights file ({exc})") from None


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
    meta = read_metadata(path)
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
    with safe_open(str(path), framework="pt") as fh:
        keys = set(fh.keys())
        missing = sorted(set(expected) - keys)
        extra = sorted(keys - set(expected))
        if missing or extra:
            raise ModelError(f"{path}: tensors do not fit {name}: missing {missing or 'none'}, unexpected "
                             f"{extra or 'none'}")
        tensors = {}
        for key, ref in expected.items():
            tensor = fh.get_tensor(key)
            if tensor.shape != ref.shape:
                raise ModelError(f"{path}: tensor {key} has shape {tuple(tensor.shape)}, "
                                 f"{name} expects {tuple(ref.shape)}")
            if not tensor.is_floating_point():
                raise ModelError(f"{path}: tensor {key} has dtype {tensor.dtype}, expected floating point")
            tensors[key] = tensor.to(ref.dtype)
    module.load_state_dict(tensors)
    module.eval()
    return module
