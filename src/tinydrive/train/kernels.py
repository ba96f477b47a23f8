"""ctypes bindings of the fused C training kernels (``_kernels.c``).

The C source ships with the package and is compiled on first use with the
system C compiler (``$CC``, else ``cc``/``gcc``) into ``$TINYDRIVE_CACHE/kernels``
(a folder only this user may write), keyed by the hash of the source, the
flags and the CPU, like a JIT, and loaded only after its size and SHA-256
are checked against the record made when it was built: ``-O3 -march=native``,
else ``-O3`` alone; ``$TINYDRIVE_KERNEL_CFLAGS`` replaces them. Where no
compiler works, :func:`available` is False and the trainer falls back to plain
PyTorch (``TINYDRIVE_NO_KERNELS=1`` forces that).

:class:`FusedNet` holds one network's layer spec and converts parameters
between PyTorch's layouts and the kernel's flat channels-last layout.
"""

from __future__ import annotations

import ctypes
import logging
import os
import platform
import threading
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np
import torch

from tinydrive.data.lut import LUT_KNEE, LUT_OFFSET, LUT_SPLIT
from tinydrive.nets.models import Conv, LayerShape, LineNet, Pool, layer_shapes
from tinydrive.states import NUM_STATES
from tinydrive.train.augment import INNER
from tinydrive.native import compile_library, load_library

log = logging.getLogger("tinydrive")

#: int32 fields of one layer row of the kernels' spec, and the layer kinds (see ``_kernels.c``).
SPEC_WIDTH = 8
LAYER_CONV, LAYER_POOL, LAYER_DENSE = 0, 1, 2
#: The constants ``_kernels.c`` shares with Python, defined here and in the modules named, passed as -D flags.
SHARED_DEFINES = {
    "TD_SPEC_WIDTH": SPEC_WIDTH,
    "TD_LAYER_CONV": LAYER_CONV,
    "TD_LAYER_POOL": LAYER_POOL,
    "TD_LAYER_DENSE": LAYER_DENSE,
    "TD_LUT_KNEE": LUT_KNEE,
    "TD_LUT_OFFSET": LUT_OFFSET,
    "TD_LUT_SPLIT": LUT_SPLIT,
    "TD_INNER_FIRST": INNER.start,
}
_SOURCE = Path(__file__).with_name("_kernels.c")
_LINK = ["-shared", "-fPIC", "-std=c99"]
_FLAGS = ["-O3", "-march=native", "-ffp-contract=fast", *_LINK]
_FALLBACK_FLAGS = ["-O3", "-ffp-contract=fast", *_LINK]

_lib: ctypes.CDLL | None = None
_lib_error: str | None = None
_lock = threading.Lock()


def _cpu_identity() -> str:
    """Return what identifies this CPU's instruction set (a -march=native build must not be reused elsewhere)."""
    try:
        with open("/proc/cpuinfo") as fh:
            flags = next((line for line in fh if line.startswith(("flags", "Features"))), "")
    except OSError:
        flags = ""
    return f"{platform.machine()} {platform.processor()} {flags.strip()}"


def _compile(flags: list[str]) -> Path:
    """Return a verified compiled library for ``flags``: from the cache (``$TINYDRIVE_CACHE/kernels``), or
    freshly built (see :mod:`tinydrive.native`)."""
    flags = [*(f"-D{name}={value}" for name, value in SHARED_DEFINES.items()), *flags]
    return compile_library([_SOURCE], flags, "kernels", "training kernels", _cpu_identity())


def _load() -> ctypes.CDLL | None:
    global _lib, _lib_error
    with _lock:
        if _lib is not None or _lib_error is not None:
            return _lib
        if os.environ.get("TINYDRIVE_NO_KERNELS"):
            _lib_error = "disabled by TINYDRIVE_NO_KERNELS"
            return None
        errors = []
        override = os.environ.get("TINYDRIVE_KERNEL_CFLAGS")
        candidates = [[*override.split(), *_LINK]] if override else [_FLAGS, _FALLBACK_FLAGS]
        for flags in candidates:
            try:
                lib = load_library(_compile(flags))
                break
            except OSError as exc:
                errors.append(str(exc))
        else:
            _lib_error = "; ".join(errors)
            return None
        i32p = ctypes.POINTER(ctypes.c_int32)
        f32p = ctypes.POINTER(ctypes.c_float)
        u8p = ctypes.POINTER(ctypes.c_uint8)
        lib.td_train_lines.argtypes = [i32p, ctypes.c_int, f32p, f32p, f32p, u8p, f32p, ctypes.c_uint64, i32p,
                                       ctypes.c_int, ctypes.c_float, ctypes.c_uint64, ctypes.c_int64, ctypes.c_float,
                                       ctypes.POINTER(ctypes.c_double)]
        lib.td_transpose.argtypes = [i32p, ctypes.c_int, f32p, f32p]
        lib.td_transpose.restype = ctypes.c_int
        lib.td_train_lines.restype = ctypes.c_int
        lib.td_vector_width.argtypes = []
        lib.td_vector_width.restype = ctypes.c_int
        lib.td_sgd.argtypes = [f32p, f32p, f32p, ctypes.c_int, ctypes.c_int, ctypes.c_float, ctypes.c_float,
                               ctypes.c_float, ctypes.c_int]
        lib.td_sgd.restype = None
        lib.td_forward.argtypes = [i32p, ctypes.c_int, f32p, f32p, ctypes.c_int, f32p]
        lib.td_forward.restype = ctypes.c_int
        _lib = lib
        return lib


def vector_width() -> int:
    """Return the vector width (floats) the compiled kernels use, 0 when unavailable."""
    lib = _load()
    return lib.td_vector_width() if lib is not None else 0


def available() -> bool:
    """Return True when the fused kernels compiled and loaded."""
    return _load() is not None


def unavailable_reason() -> str | None:
    """Return why the kernels are unavailable, or None when they work."""
    _load()
    return _lib_error


def _ptr(array: np.ndarray, ctype):
    return array.ctypes.data_as(ctypes.POINTER(ctype))


_pools: dict[int, ThreadPoolExecutor] = {}


def _pool(threads: int) -> ThreadPoolExecutor:
    if threads not in _pools:
        _pools[threads] = ThreadPoolExecutor(max_workers=threads, thread_name_prefix="tinydrive-kernel")
    return _pools[threads]


class PendingStep:
    """A training step running in the worker threads; :meth:`result` waits for it."""

    def __init__(self, futures, grads, stats, owner, copies):
        self._futures, self.grads, self._stats, self._owner, self._copies = futures, grads, stats, owner, copies

    def result(self) -> tuple[list[float], list[int]]:
        """Wait; return per copy the summed loss and the number of correct predictions."""
        for future in self._futures:
            future.result()
        owner = np.asarray(self._owner)
        sums = [self._stats[owner == s].sum(axis=0) for s in range(self._copies)]
        return [float(t[0]) for t in sums], [int(t[1]) for t in sums]


@dataclass
class Batch:
    """One training batch for the kernels: uint8 ``lines``, their augmentation table ``aug``
    (``AugmentParams.packed()``) and its ``noise_seed``, and int32 ``labels``."""

    labels: np.ndarray
    lines: np.ndarray
    aug: np.ndarray
    noise_seed: int = 0

    def __post_init__(self) -> None:
        self.labels = np.ascontiguousarray(self.labels, dtype=np.int32)
        self.lines = np.ascontiguousarray(self.lines, dtype=np.uint8)
        self.aug = np.ascontiguousarray(self.aug, dtype=np.float32)


class FusedNet:
    """One network in the kernel's layout: layer spec, parameter conversion, calls."""

    def __init__(self, name: str):
        self.name = name
        self.shapes = layer_shapes(name)
        rows = [_spec_row(shape) for shape in self.shapes]
        self.spec = np.ascontiguousarray(np.array(rows, dtype=np.int32).reshape(-1))
        self._grad_buffers: dict[tuple[int, int], np.ndarray] = {}
        self.n_layers = len(rows)
        self.n_params = sum(shape.params for shape in self.shapes)

    # -- layout conversion -------------------------------------------------

    def from_module(self, module: LineNet) -> np.ndarray:
        """Return the module's parameters as one flat float32 vector in kernel layout."""
        params = iter(module.parameters())
        parts: list[np.ndarray] = []
        for shape in self.shapes:
            if isinstance(shape.layer, Pool):
                continue
            weight, bias = next(params).detach(), next(params).detach()
            if isinstance(shape.layer, Conv):  # (c_out, c_in, k) -> [k][c_in][c_out]
                weight = weight.permute(2, 1, 0)
            else:  # (n_out, n_in) -> [n_in][n_out], n_in counted (position, channel)
                weight = weight.reshape(-1, shape.in_channels, shape.in_length).permute(2, 1, 0)
            parts += [weight.reshape(-1).numpy(), bias.numpy()]
        return np.ascontiguousarray(np.concatenate(parts), dtype=np.float32)

    def to_module(self, flat: np.ndarray, module: LineNet) -> LineNet:
        """Copy a flat kernel-layout vector into the module's parameters; return it."""
        flat_t = torch.from_numpy(np.asarray(flat, dtype=np.float32))
        params = iter(module.parameters())
        offset = 0

        def take(n: int) -> torch.Tensor:
            nonlocal offset
            out = flat_t[offset:offset + n]
            offset += n
            return out

        with torch.no_grad():
            for shape in self.shapes:
                if isinstance(shape.layer, Pool):
                    continue
                weight, bias = next(params), next(params)
                if isinstance(shape.layer, Conv):
                    k = shape.layer.kernel
                    w = take(k * shape.in_channels * shape.out_channels).reshape(k, shape.in_channels,
                                                                                 shape.out_channels).permute(2, 1, 0)
                else:
                    w = take(shape.in_size * shape.out_channels).reshape(
                        shape.in_length, shape.in_channels, shape.out_channels).permute(2, 1, 0)
                weight.copy_(w.reshape(weight.shape))
                bias.copy_(take(shape.out_channels))
        return module

    # -- calls ---------------------------------------------------------------

    def _grad_buffer(self, copy: int, chunks: int) -> np.ndarray:
        """Return the reusable ``(chunks, n_params)`` slice-gradient buffer of a copy.

        Reused from step to step: fresh large arrays would cost page faults
        every step. The kernels overwrite it, so it is never cleared here.
        """
        key = (copy, chunks)
        if key not in self._grad_buffers:
            self._grad_buffers[key] = np.empty((chunks, self.n_params), dtype=np.float32)
        return self._grad_buffers[key]

    def transpose(self, params: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        """Return the transposed weights the backward pass reads (computed once per step)."""
        lib = _load()
        if lib is None:
            raise RuntimeError(f"fused kernels unavailable: {_lib_error}")
        out = np.empty(self.n_params, dtype=np.float32) if out is None else out
        lib.td_transpose(_ptr(self.spec, ctypes.c_int32), self.n_layers, _ptr(params, ctypes.c_float),
                         _ptr(out, ctypes.c_float))
        return out

    def _submit(self, params: list[np.ndarray], batches: list["Batch"], dropout: float, seeds: list[int],
                threads: int, transposed: list[np.ndarray] | None = None,
                on_copy_done: Callable[[int, np.ndarray], None] | None = None) -> "PendingStep":
        """Start forward and backward of every batch, split into slices over the threads.

        ``on_copy_done(s, slice_gradients)`` runs in the worker thread that
        finishes the last slice of copy ``s`` (e.g. its SGD update).
        """
        lib = _load()
        if lib is None:
            raise RuntimeError(f"fused kernels unavailable: {_lib_error}")
        spec = _ptr(self.spec, ctypes.c_int32)
        tasks, grads = [], []
        for s, batch in enumerate(batches):
            n = len(batch.labels)
            chunks = max(1, min(threads, n // 16))
            bounds = np.linspace(0, n, chunks + 1).astype(int)
            grads.append(self._grad_buffer(s, chunks))
            tasks += [(s, c, int(a), int(b)) for c, (a, b) in enumerate(zip(bounds[:-1], bounds[1:]))]
        stats = np.zeros((len(tasks), 2), dtype=np.float64)
        pending = [len(g) for g in grads]
        lock = threading.Lock()

        def run(t: int) -> None:
            s, c, a, b = tasks[t]
            batch = batches[s]
            g = grads[s][c]
            wt = _ptr(transposed[s], ctypes.c_float) if transposed is not None else None
            rc = lib.td_train_lines(spec, self.n_layers, _ptr(params[s], ctypes.c_float), wt, _ptr(g, ctypes.c_float),
                                    _ptr(batch.lines[a:b], ctypes.c_uint8), _ptr(batch.aug[a:b], ctypes.c_float),
                                    int(batch.noise_seed) & 0xFFFFFFFFFFFFFFFF, _ptr(batch.labels[a:b], ctypes.c_int32),
                                    b - a, float(dropout), int(seeds[s]) & 0xFFFFFFFFFFFFFFFF, a,
                                    1.0 / len(batch.labels), _ptr(stats[t], ctypes.c_double))
            if rc != 0:
                raise RuntimeError(f"fused training step failed for {self.name} (out of memory?)")
            with lock:
                pending[s] -= 1
                last = pending[s] == 0
            if last and on_copy_done is not None:
                on_copy_done(s, grads[s])

        futures = [_pool(threads).submit(run, t) for t in range(len(tasks))]
        owner = [t[0] for t in tasks]
        return PendingStep(futures, grads, stats, owner, len(batches))

    def sgd_step(self, params: list[np.ndarray], velocity: list[np.ndarray], transposed: list[np.ndarray],
                 batches: list["Batch"], dropout: float, seeds: list[int], lr: float, momentum: float,
                 weight_decay: float, nesterov: bool, threads: int = 2) -> "PendingStep":
        """Start one SGD-with-momentum step of every copy; ``.result()`` waits for it.

        Updates ``params``, ``velocity`` and ``transposed`` (the transposed
        weights, see :meth:`transpose`) in place, each copy as soon as its own
        gradient is complete. Batches of uint8 lines only. ``result()``
        returns per copy the summed loss and the number of correct predictions.
        """
        lib = _load()
        spec = _ptr(self.spec, ctypes.c_int32)

        def update(s: int, grads: np.ndarray) -> None:
            lib.td_sgd(_ptr(params[s], ctypes.c_float), _ptr(velocity[s], ctypes.c_float),
                       _ptr(grads, ctypes.c_float), len(grads), self.n_params, float(lr), float(momentum),
                       float(weight_decay), int(bool(nesterov)))
            lib.td_transpose(spec, self.n_layers, _ptr(params[s], ctypes.c_float), _ptr(transposed[s], ctypes.c_float))

        return self._submit(params, batches, dropout, seeds, threads, transposed, on_copy_done=update)

    def forward(self, params: np.ndarray, inputs: np.ndarray, threads: int = 2) -> np.ndarray:
        """Return the ``(N, NUM_STATES)`` logits of float32 inputs (no dropout)."""
        lib = _load()
        if lib is None:
            raise RuntimeError(f"fused kernels unavailable: {_lib_error}")
        inputs = np.ascontiguousarray(inputs, dtype=np.float32)
        n = len(inputs)
        out = np.zeros((n, NUM_STATES), dtype=np.float32)
        bounds = np.linspace(0, n, max(1, min(threads, n // 64)) + 1).astype(int)

        def run(ab):
            a, b = ab
            rc = lib.td_forward(_ptr(self.spec, ctypes.c_int32), self.n_layers, _ptr(params, ctypes.c_float),
                                _ptr(inputs[a:b], ctypes.c_float), int(b - a), _ptr(out[a:b], ctypes.c_float))
            if rc != 0:
                raise RuntimeError(f"td_forward failed for {self.name}")

        list(_pool(threads).map(run, zip(bounds[:-1], bounds[1:])))
        return out


def _spec_row(shape: LayerShape) -> list[int]:
    """Return the kernels' spec row of one layer (layout in ``_kernels.c``)."""
    layer = shape.layer
    if isinstance(layer, Conv):  # every conv is followed by a ReLU
        row = [LAYER_CONV, shape.in_channels, shape.out_channels, layer.kernel, layer.stride, shape.in_length,
               shape.out_length, 1]
    elif isinstance(layer, Pool):
        row = [LAYER_POOL, shape.in_channels, layer.kernel, layer.stride, shape.in_length, shape.out_length]
    else:  # every dense layer is preceded by dropout
        row = [LAYER_DENSE, shape.in_size, shape.out_channels, int(layer.relu), 1]
    return row + [0] * (SPEC_WIDTH - len(row))
