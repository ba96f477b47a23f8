"""An int8 model's generated C compiled for this machine: the reference engine's logits, bit for bit, faster.

The closed loop runs the deployed student on every frame of a fleet (the
student or DAgger at the wheel, the test drive); the numpy reference engine
(:mod:`tinydrive.quant.engine`) spends most of a small batch in per-call
overhead. :func:`int8_predictor` compiles the module :func:`export_c` writes
(the same C a microcontroller runs, tested equal to the engine) with a batch
wrapper into a shared library, cached and verified like the training kernels
(:mod:`tinydrive.native`), and falls back to the engine where no C compiler
works (and says so)::

    predict = int8_predictor(model)
    logits = predict(lines)        # (N, 143) uint8 -> (N, 7) int8, == engine.run(model, lines)
"""

from __future__ import annotations

import ctypes
import logging
import tempfile
from pathlib import Path
from typing import Callable

import numpy as np

from tinydrive.deploy.c_export import export_c
from tinydrive.native import compile_library, load_library
from tinydrive.quant.engine import run as run_engine
from tinydrive.quant.model import QuantModel
from tinydrive.states import LINE_WIDTH, NUM_STATES

log = logging.getLogger("tinydrive")

_FLAGS = ["-O3", "-std=c99", "-shared", "-fPIC"]

#: The batch wrapper (C in the package); the Python passes it the module's entry point and sizes as -D flags.
WRAPPER = Path(__file__).resolve().with_name("c") / "td_batch.c"


class HostModel:
    """One int8 model as a compiled library (see the module docstring).

    Raises:
        OSError: no C compiler, or the build failed.
    """

    def __init__(self, model: QuantModel):
        self.model = model
        with tempfile.TemporaryDirectory(prefix="tinydrive-host-") as tmp:
            module = export_c(model, tmp)
            sizes = [f"-DTD_RUN={module.function}", f"-DTD_LINE={LINE_WIDTH}", f"-DTD_STATES={NUM_STATES}"]
            path = compile_library([module.source, WRAPPER], [*_FLAGS, *sizes], "int8-models", "int8 models")
        self._lib = load_library(path)
        self._run = self._lib.td_run_batch
        self._run.argtypes = [ctypes.POINTER(ctypes.c_uint8), ctypes.c_int, ctypes.POINTER(ctypes.c_int8)]
        self._run.restype = ctypes.c_int

    def __call__(self, lines: np.ndarray) -> np.ndarray:
        """Return the int8 logits ``(N, 7)`` of uint8 lines ``(N, 143)``."""
        lines = np.ascontiguousarray(lines, dtype=np.uint8)
        if lines.ndim != 2 or lines.shape[1] != LINE_WIDTH:
            raise ValueError(f"lines of shape {lines.shape}: expected (N, {LINE_WIDTH})")
        out = np.empty((len(lines), NUM_STATES), dtype=np.int8)
        if len(lines):
            self._run(lines.ctypes.data_as(ctypes.POINTER(ctypes.c_uint8)), len(lines),
                      out.ctypes.data_as(ctypes.POINTER(ctypes.c_int8)))
        return out


def int8_predictor(model: QuantModel) -> Callable[[np.ndarray], np.ndarray]:
    """Return the fastest path to ``model``'s int8 logits that equals the reference engine (see the module docstring)."""
    try:
        return HostModel(model)
    except OSError as exc:
        log.warning("%s: running the int8 model with the numpy reference engine (the C build failed: %s)",
                    model.model, exc)
        return lambda lines: run_engine(model, lines)


__all__ = ["HostModel", "int8_predictor"]
