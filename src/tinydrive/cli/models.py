"""``tinydrive models``: the five networks' costs beside the paper's Table I."""

from __future__ import annotations

import typer

from tinydrive.cli.options import json_option, print_json


def models(as_json: bool = json_option()) -> None:
    """The five networks: parameters, MACs, activation memory, and the paper's Table I."""
    from tinydrive.nets import MODEL_NAMES, model_cost

    costs = [model_cost(name) for name in MODEL_NAMES]
    if as_json:
        print_json([c.to_json() for c in costs])
        return
    typer.echo(f"{'model':<8}{'params':>9}{'paper':>9}{'MACs':>10}{'paper KMAC':>12}{'act int8 B':>12}"
               f"{'act f32 B':>11}")
    for c in costs:
        typer.echo(f"{c.name:<8}{c.params:>9,}{c.paper_kparams:>8.2f}K{c.macs:>10,}{c.paper_kmacs:>12.2f}"
                   f"{c.activation_peak_bytes_int8:>12,}{c.activation_peak_bytes_float32:>11,}")
    typer.echo("MACs: conv+FC multiply-accumulates (bias, ReLU, pooling not counted); the paper's Table I counts "
               "more.\nactivation: largest input+output pair of one layer (ping-pong buffers, in-place ReLU).")


COMMANDS = {"models": models}
