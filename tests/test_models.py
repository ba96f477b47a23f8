"""The networks as published: exact parameter counts, MACs, shapes, and weights without pickle."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest
import torch
from safetensors.torch import save_file

from tinydrive.errors import ModelError
from tinydrive.nets import MODEL_NAMES, build, model_cost
from tinydrive.nets.io import load_weights, read_metadata, save_weights

PARAMS = {"vnn1": 479, "vnn2": 1287, "vnn3": 975, "vnn4": 6039, "lenet5": 72851}
# reference/mcu-targets.md: conv + FC multiply-accumulates from the layer definitions.
MACS = {"vnn1": 6424, "vnn2": 4032, "vnn3": 26064, "vnn4": 156032, "lenet5": 107478}
PAPER = {"vnn1": (480, 7.5), "vnn2": (1290, 5.82), "vnn3": (970, 28.69), "vnn4": (6040, 163.41),
         "lenet5": (72850, 181.25)}


@pytest.mark.parametrize("name", MODEL_NAMES)
def test_parameter_counts_are_exactly_the_published_ones(name):
    net = build(name, seed=0)
    assert sum(p.numel() for p in net.parameters()) == PARAMS[name]
    assert model_cost(name).params == PARAMS[name]
    assert model_cost(name).macs == MACS[name]


@pytest.mark.parametrize("name", MODEL_NAMES)
def test_a_line_gives_seven_logits_and_dropout_precedes_every_fc(name):
    net = build(name, seed=0).eval()
    assert net(torch.rand(5, 1, 143)).shape == (5, 7)
    layers = list(net.classifier)
    for i, layer in enumerate(layers):
        if isinstance(layer, torch.nn.Linear):
            assert isinstance(layers[i - 1], torch.nn.Dropout) and layers[i - 1].p == 0.5


def test_the_same_seed_builds_the_same_weights():
    a, b, c = build("vnn4", seed=3), build("vnn4", seed=3), build("vnn4", seed=4)
    assert all(torch.equal(x, y) for x, y in zip(a.parameters(), b.parameters()))
    assert not torch.equal(a.features[0].weight, c.features[0].weight)


def test_unknown_model_is_a_clear_error():
    with pytest.raises(ModelError, match="unknown model 'vnn9': expected one of vnn1, vnn2, vnn3, vnn4, lenet5"):
        build("vnn9")


def test_models_json_gives_counts_and_the_papers_figures_beside_them():
    out = subprocess.run([sys.executable, "-m", "tinydrive.cli", "models", "--json"], capture_output=True,
                         text=True, check=True)
    rows = {r["name"]: r for r in json.loads(out.stdout)}
    assert list(rows) == ["vnn1", "vnn2", "vnn3", "vnn4", "lenet5"]
    for name, row in rows.items():
        assert row["params"] == PARAMS[name]
        assert row["macs"] == MACS[name]
        assert (row["paper_params"], row["paper_kmacs"]) == PAPER[name]
        assert row["activation_peak_bytes_int8"] > 0 and "conv+FC" in row["macs_convention"]


def test_weights_round_trip_through_safetensors_without_pickle(tmp_path):
    net = build("lenet5", seed=1)
    path = save_weights(net, tmp_path / "w.safetensors", {"seed": 1})
    assert path.read_bytes()[:8] != b"\x80\x04\x95"  # not a pickle stream
    meta = read_metadata(path)
    assert meta["model"] == "lenet5" and meta["seed"] == "1"
    again = load_weights(path)
    assert all(torch.equal(x, y) for x, y in zip(net.state_dict().values(), again.state_dict().values()))


def test_weights_that_do_not_fit_are_named(tmp_path):
    with pytest.raises(ModelError, match="no such weights file"):
        load_weights(tmp_path / "missing.safetensors")
    (tmp_path / "junk.safetensors").write_bytes(b"\x00" * 64)
    with pytest.raises(ModelError, match="not a safetensors weights file"):
        load_weights(tmp_path / "junk.safetensors")
    save_weights(build("vnn2"), tmp_path / "vnn2.safetensors")
    with pytest.raises(ModelError, match="holds 'vnn2' weights, expected 'vnn4'"):
        load_weights(tmp_path / "vnn2.safetensors", "vnn4")
    tensors = {k: v.clone() for k, v in build("vnn4").state_dict().items()}
    tensors["features.0.weight"] = torch.zeros(32, 1, 3)
    save_file(tensors, tmp_path / "bad.safetensors", metadata={"model": "vnn4"})
    with pytest.raises(ModelError, match=r"tensor features\.0\.weight has shape \(32, 1, 3\), vnn4 expects "
                                         r"\(32, 1, 5\)"):
        load_weights(tmp_path / "bad.safetensors")
