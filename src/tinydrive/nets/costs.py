"""Static costs of a network: parameters, MACs and activation memory.

Conventions (named in every report):

- ``macs``: multiply-accumulates of the conv and FC layers only,
  ``C_out * C_in * K * L_out`` per conv and ``in * out`` per FC; bias adds,
  ReLU and pooling are not counted. (reference/mcu-targets.md gives
  VNN1 6,424; VNN2 4,032; VNN3 26,064; VNN4 156,032; LeNet5 107,478.)
- ``activation_peak_elements``: the largest sum of one layer's input and
  output tensor sizes, i.e. the smallest arena for a layer-by-layer engine
  with two ping-pong buffers and ReLU done in place; at int8 it is bytes.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any

from tinydrive.nets.models import PAPER_TABLE_I, Conv, Pool, layer_shapes
from tinydrive.states import LINE_WIDTH


@dataclass
class LayerCost:
    """The shape and cost of one layer."""

    kind: str
    in_shape: tuple[int, ...]
    out_shape: tuple[int, ...]
    params: int
    macs: int


@dataclass
class ModelCost:
    """The costs of a whole network, and the paper's Table I beside them."""

    name: str
    params: int
    macs: int
    activation_peak_elements: int
    activation_total_elements: int
    paper_params: int
    paper_kparams: float
    paper_kmacs: float
    layers: list[LayerCost] = field(default_factory=list)

    @property
    def activation_peak_bytes_int8(self) -> int:
        """Peak activation memory of an int8 engine, in bytes."""
        return self.activation_peak_elements

    @property
    def activation_peak_bytes_float32(self) -> int:
        """Peak activation memory of a float32 engine, in bytes."""
        return 4 * self.activation_peak_elements

    def to_json(self) -> dict[str, Any]:
        """Return the JSON-ready form (the stable shape of ``models --json``)."""
        out = asdict(self)
        out["macs_convention"] = "conv+FC multiply-accumulates; bias, ReLU and pooling not counted"
        out["activation_peak_bytes_int8"] = self.activation_peak_bytes_int8
        out["activation_peak_bytes_float32"] = self.activation_peak_bytes_float32
        out["activation_convention"] = "largest input+output pair of one layer (ping-pong buffers, in-place ReLU)"
        out["layers"] = [asdict(layer) for layer in self.layers]
        return out


def model_cost(name: str) -> ModelCost:
    """Return the parameters, MACs and activation sizes of a network.

    Raises:
        ModelError: for an unknown name.
    """
    key = name.strip().lower()
    costs: list[LayerCost] = []
    for shape in layer_shapes(name):
        layer = shape.layer
        if isinstance(layer, Conv):
            costs.append(LayerCost("conv+relu", (shape.in_channels, shape.in_length),
                                   (shape.out_channels, shape.out_length), shape.params, shape.macs))
        elif isinstance(layer, Pool):
            costs.append(LayerCost("maxpool", (shape.in_channels, shape.in_length),
                                   (shape.out_channels, shape.out_length), 0, 0))
        else:
            costs.append(LayerCost("fc+relu" if layer.relu else "fc", (shape.in_size,), (shape.out_channels,),
                                   shape.params, shape.macs))

    def size(shape: tuple[int, ...]) -> int:
        n = 1
        for d in shape:
            n *= d
        return n

    paper = PAPER_TABLE_I[key]
    return ModelCost(
        name=key,
        params=sum(c.params for c in costs),
        macs=sum(c.macs for c in costs),
        activation_peak_elements=max(size(c.in_shape) + size(c.out_shape) for c in costs),
        activation_total_elements=LINE_WIDTH + sum(size(c.out_shape) for c in costs),
        paper_params=round(paper["kparams"] * 1000),
        paper_kparams=paper["kparams"],
        paper_kmacs=paper["kmacs"],
        layers=costs,
    )
