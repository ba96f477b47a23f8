"""Shared fixtures: the published data (via TINYDRIVE_DATA), a private cache, synthetic trees."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

from tinydrive.paths import data_dir

REPO = Path(__file__).resolve().parents[1]


def published_dir() -> Path:
    """Where the published recordings are: :func:`tinydrive.paths.data_dir`, a relative path taken from the repository."""
    root = data_dir()
    return root if root.is_absolute() else (REPO / root).resolve()


@pytest.fixture(scope="session")
def published() -> Path:
    """The folder of the published archives; skips outside CI when absent, fails in CI."""
    root = published_dir()
    if not (root / "Dset-1.0.tar.gz").is_file():
        message = f"published datasets not found at {root} (set TINYDRIVE_DATA)"
        if os.environ.get("CI", "").lower() == "true":
            pytest.fail(message)
        pytest.skip(message)
    return root


@pytest.fixture(scope="session", autouse=True)
def _private_cache(tmp_path_factory) -> None:
    """Keep the dataset cache and compiled kernels of the test session out of ~/.cache."""
    if "TINYDRIVE_CACHE" not in os.environ:
        os.environ["TINYDRIVE_CACHE"] = str(tmp_path_factory.mktemp("tinydrive-cache"))


def synthetic_line(state: int, rng: np.random.Generator) -> np.ndarray:
    """A 143-pixel line whose dark band position tells its state (learnable, not realistic)."""
    line = np.full(143, 200, dtype=np.float32)
    start = 8 + state * 18
    line[start:start + 10] = 40
    line += rng.normal(0, 4, 143)
    return np.clip(line, 0, 255).astype(np.uint8)


def make_tree(root: Path, per_state: dict[str, int], states=None, seed: int = 0) -> Path:
    """Write ``root/<split>/<State>/<n>Image.jpeg`` with synthetic lines; return root."""
    from tinydrive.data.writer import encode_line
    from tinydrive.states import STATES

    rng = np.random.default_rng(seed)
    for split, count in per_state.items():
        for i, state in enumerate(states or STATES):
            folder = root / split / state
            folder.mkdir(parents=True, exist_ok=True)
            for n in range(count):
                (folder / f"{n}Image.jpeg").write_bytes(encode_line(synthetic_line(STATES.index(state), rng)))
    return root


@pytest.fixture(scope="session")
def dset10(published):
    """The published Dset-1.0 (training and test splits)."""
    from tinydrive.data import load_dataset

    return load_dataset(published / "Dset-1.0.tar.gz")


@pytest.fixture(scope="session")
def trained(dset10, tmp_path_factory):
    """Each of the five networks briefly trained (5 epochs, seed 0) on Dset-1.0: real weights, real ranges."""
    from tinydrive.nets import MODEL_NAMES
    from tinydrive.train import TrainConfig, preset, train

    root = tmp_path_factory.mktemp("runs")
    return {name: train(TrainConfig(model=name, seeds=(0,), schedule=preset("fast", epochs=5)), dset10,
                        root / name, progress=False).load_models()[0] for name in MODEL_NAMES}
