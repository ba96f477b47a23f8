"""The VNN family and LeNet5, exactly as the authors published them.

Every network reads one line scan as a ``(1, 143)`` float tensor holding the
pixel values divided by 255, and returns 7 logits in the class order of
:data:`tinydrive.states.STATES`. Every convolution is followed by a ReLU;
a dropout of 0.5 precedes every fully-connected layer (as in the authors'
code). Layer shapes (paper Table I; authors' published definitions):

=======  ==================================================================
VNN1     conv(1->4,k5) pool(5,3) conv(4->4,k5) pool(5,3) FC(52->7)
VNN2     conv(1->8,k5,s2) pool(5,3) FC(176->7)
VNN3     conv(1->16,k5) pool(5,5) conv(16->8,k5) pool(5,5) FC(32->7)
VNN4     conv(1->32,k5) pool(3,3) conv(32->16,k5) pool(3,3)
         conv(16->32,k5) pool(3,3) FC(96->7)
LeNet5   conv(1->6,k5) pool(2,2) conv(6->16,k5) pool(2,2)
         FC(512->120) ReLU FC(120->84) ReLU FC(84->7)
=======  ==================================================================
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Union

import numpy as np
import torch
from torch import nn

from tinydrive.errors import ModelError
from tinydrive.states import LINE_WIDTH, NUM_STATES

DROPOUT = 0.5


@dataclass(frozen=True)
class Conv:
    """A 1-D convolution (no padding) followed by a ReLU."""

    out_channels: int
    kernel: int = 5
    stride: int = 1


@dataclass(frozen=True)
class Pool:
    """A 1-D max-pooling (no padding, floor mode)."""

    kernel: int
    stride: int


@dataclass(frozen=True)
class Dense:
    """A fully-connected layer, preceded by dropout 0.5; ``relu`` after it if set."""

    out_features: int
    relu: bool = False


Layer = Union[Conv, Pool, Dense]

#: Layer lists of the five networks, in the authors' order.
ARCHITECTURES: dict[str, tuple[Layer, ...]] = {
    "vnn1": (Conv(4), Pool(5, 3), Conv(4), Pool(5, 3), Dense(NUM_STATES)),
    "vnn2": (Conv(8, stride=2), Pool(5, 3), Dense(NUM_STATES)),
    "vnn3": (Conv(16), Pool(5, 5), Conv(8), Pool(5, 5), Dense(NUM_STATES)),
    "vnn4": (Conv(32), Pool(3, 3), Conv(16), Pool(3, 3), Conv(32), Pool(3, 3), Dense(NUM_STATES)),
    "lenet5": (Conv(6), Pool(2, 2), Conv(16), Pool(2, 2), Dense(120, relu=True), Dense(84, relu=True),
               Dense(NUM_STATES)),
}
MODEL_NAMES: tuple[str, ...] = tuple(ARCHITECTURES)

#: The paper's Table I, as printed (reference/paper.tex): thousands of
#: parameters and KMAC. Its MAC figures count more than conv+FC products.
PAPER_TABLE_I: dict[str, dict[str, float]] = {
    "lenet5": {"kparams": 72.85, "kmacs": 181.25},
    "vnn4": {"kparams": 6.04, "kmacs": 163.41},
    "vnn3": {"kparams": 0.97, "kmacs": 28.69},
    "vnn2": {"kparams": 1.29, "kmacs": 5.82},
    "vnn1": {"kparams": 0.48, "kmacs": 7.5},
}


def architecture(name: str) -> tuple[Layer, ...]:
    """Return the layer list of a network by name (case-insensitive).

    Raises:
        ModelError: if ``name`` is not one of vnn1..vnn4, lenet5.
    """
    key = name.strip().lower()
    if key not in ARCHITECTURES:
        raise ModelError(f"unknown model {name!r}: expected one of {', '.join(MODEL_NAMES)}")
    return ARCHITECTURES[key]


def conv_out_length(length: int, kernel: int, stride: int) -> int:
    """Return the output length of an unpadded conv or pool (floor mode)."""
    return (length - kernel) // stride + 1


@dataclass(frozen=True)
class LayerShape:
    """One layer of a network with the shapes of the tensors around it.

    Convs and pools read ``(in_channels, in_length)`` and write
    ``(out_channels, out_length)``. A dense layer reads ``in_channels x
    in_length`` features (the flattened feature map for the first one,
    ``(width, 1)`` after it) and writes ``(out_features, 1)``.
    """

    layer: Layer
    in_channels: int
    in_length: int
    out_channels: int
    out_length: int

    @property
    def in_size(self) -> int:
        """Elements of the input tensor (one sample)."""
        return self.in_channels * self.in_length

    @property
    def out_size(self) -> int:
        """Elements of the output tensor (one sample)."""
        return self.out_channels * self.out_length

    @property
    def params(self) -> int:
        """Trainable parameters (weights and biases)."""
        if isinstance(self.layer, Conv):
            return self.out_channels * self.in_channels * self.layer.kernel + self.out_channels
        if isinstance(self.layer, Dense):
            return self.in_size * self.out_channels + self.out_channels
        return 0

    @property
    def macs(self) -> int:
        """Multiply-accumulates of the conv or FC products (bias, ReLU and pooling not counted)."""
        if isinstance(self.layer, Conv):
            return self.out_channels * self.in_channels * self.layer.kernel * self.out_length
        if isinstance(self.layer, Dense):
            return self.in_size * self.out_channels
        return 0


def layer_shapes(name: str) -> tuple[LayerShape, ...]:
    """Return every layer of a network with its input and output shapes (the one place they are derived).

    Raises:
        ModelError: for an unknown name.
    """
    shapes: list[LayerShape] = []
    channels, length = 1, LINE_WIDTH
    for layer in architecture(name):
        if isinstance(layer, Conv):
            out_len = conv_out_length(length, layer.kernel, layer.stride)
            shapes.append(LayerShape(layer, channels, length, layer.out_channels, out_len))
            channels, length = layer.out_channels, out_len
        elif isinstance(layer, Pool):
            out_len = conv_out_length(length, layer.kernel, layer.stride)
            shapes.append(LayerShape(layer, channels, length, channels, out_len))
            length = out_len
        else:
            shapes.append(LayerShape(layer, channels, length, layer.out_features, 1))
            channels, length = layer.out_features, 1
    return tuple(shapes)


class LineNet(nn.Module):
    """One of the paper's networks: ``features`` (convs and pools), then ``classifier``.

    ``forward`` takes ``(B, 1, 143)`` float pixel values in [0, 1] (x / 255)
    and returns ``(B, 7)`` logits. Use :func:`lines_to_input` for uint8 rows.
    """

    def __init__(self, name: str):
        super().__init__()
        self.name = name.strip().lower()
        features: list[nn.Module] = []
        classifier: list[nn.Module] = [nn.Flatten()]
        width = 0
        for shape in layer_shapes(self.name):
            layer = shape.layer
            if isinstance(layer, Conv):
                features += [nn.Conv1d(shape.in_channels, layer.out_channels, layer.kernel, layer.stride), nn.ReLU()]
            elif isinstance(layer, Pool):
                features.append(nn.MaxPool1d(layer.kernel, layer.stride))
            else:
                classifier += [nn.Dropout(DROPOUT), nn.Linear(shape.in_size, layer.out_features)]
                if layer.relu:
                    classifier.append(nn.ReLU())
            width = shape.out_size
        if width != NUM_STATES:
            raise ModelError(f"{self.name}: the last layer gives {width} outputs, expected {NUM_STATES}")
        self.features = nn.Sequential(*features)
        self.classifier = nn.Sequential(*classifier)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Return the logits of a ``(B, 1, 143)`` float batch."""
        return self.classifier(self.features(x))

    @torch.no_grad()
    def predict(self, lines: np.ndarray, batch_size: int = 4096) -> np.ndarray:
        """Return the predicted state index (argmax of the logits) of every ``(N, 143)`` uint8 line.

        Puts the network in eval mode (no dropout). The same call as
        :meth:`tinydrive.quant.QuantModel.predict`, so evaluation takes either.
        """
        self.eval()
        out = []
        for start in range(0, len(lines), batch_size):
            x = lines_to_input(torch.from_numpy(np.ascontiguousarray(lines[start:start + batch_size])))
            out.append(self(x).argmax(1).numpy())
        return np.concatenate(out) if out else np.zeros(0, dtype=np.int64)


def lines_to_input(lines: torch.Tensor) -> torch.Tensor:
    """Return the network input for ``(B, 143)`` uint8 lines: float ``(B, 1, 143)`` = x / 255."""
    return (lines.to(torch.float32) / 255.0).unsqueeze(1)


def build(name: str, seed: int | None = None) -> LineNet:
    """Return a freshly initialised network (PyTorch default init), seeded if asked.

    Raises:
        ModelError: for an unknown name.
    """
    if seed is None:
        return LineNet(name)
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        return LineNet(name)
