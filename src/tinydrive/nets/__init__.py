"""The nets box: the VNN family and LeNet5, and their static costs."""

from tinydrive.nets.costs import LayerCost, ModelCost, model_cost
from tinydrive.nets.models import (
    ARCHITECTURES,
    MODEL_NAMES,
    PAPER_TABLE_I,
    LineNet,
    architecture,
    build,
    lines_to_input,
)

__all__ = [
    "ARCHITECTURES",
    "MODEL_NAMES",
    "PAPER_TABLE_I",
    "LayerCost",
    "LineNet",
    "ModelCost",
    "architecture",
    "build",
    "lines_to_input",
    "model_cost",
]
