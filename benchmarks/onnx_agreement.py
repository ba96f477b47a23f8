"""How closely the float .onnx in onnxruntime follows PyTorch, next to how closely PyTorch follows itself.

Usage: python benchmarks/onnx_agreement.py [--runs runs/table] [--seeds 0 1 2]

For each network and seed of the runs under --runs (trained as in
benchmarks/accuracy_table.py; a 5-epoch seed 0 is trained here if a run is
missing), on the 2,466 lines of the Dset-1.0 test set, float32 logits, max
absolute differences:

- ``ort-torch``: onnxruntime on the exported graph vs PyTorch (default CPU
  backend, whole test set as one batch): the issue's check, bound 1e-5;
- ``torch-b1``: PyTorch on the whole set vs PyTorch one line at a time;
- ``torch-native``: PyTorch with oneDNN vs PyTorch's native convolution;
- ``ort-f64`` / ``torch-f64``: each against the same network in float64;
- ``ulp``: one float32 step at the largest logit.

The two ``torch-*`` columns are PyTorch's own reproducibility: no float32
runtime can be held closer to "PyTorch" than PyTorch is to itself.
"""

from __future__ import annotations

import argparse
import copy
import tempfile
import warnings
from pathlib import Path

import numpy as np
import torch

from tinydrive.paths import data_dir
from tinydrive.data import load_dataset
from tinydrive.data.published import published_set
from tinydrive.deploy.onnx_export import onnx_bytes, onnxruntime_logits, torch_logits
from tinydrive.nets import MODEL_NAMES
from tinydrive.nets.models import lines_to_input
from tinydrive.train import TrainConfig, load_run, preset, train


def networks(runs: Path, name: str, seeds: list[int], data, tmp: Path):
    """(seed, network) pairs: the stored run's seeds, or one 5-epoch seed-0 network trained now."""
    run_dir = runs / name
    if (run_dir / "run.json").is_file() and load_run(run_dir).complete:
        models = load_run(run_dir).load_models()
        return [(s, models[s]) for s in seeds if s in models]
    net = train(TrainConfig(model=name, seeds=(0,), schedule=preset("fast", epochs=5)), data, tmp / name,
                progress=False).load_models()[0]
    return [(0, net)]


@torch.no_grad()
def agreement(net, lines: np.ndarray) -> dict[str, float]:
    """The differences listed in the module docstring, for one network."""
    reference = torch_logits(net, lines)
    one_by_one = np.concatenate([torch_logits(net, lines[i:i + 1]) for i in range(len(lines))])
    with torch.backends.mkldnn.flags(enabled=False):
        native = torch_logits(net, lines)
    ort = onnxruntime_logits(onnx_bytes(net), lines)
    exact = copy.deepcopy(net).double()(lines_to_input(torch.from_numpy(np.ascontiguousarray(lines))).double()).numpy()
    largest = float(np.abs(reference).max())
    return {"ort-torch": float(np.abs(ort - reference).max()),
            "torch-b1": float(np.abs(one_by_one - reference).max()),
            "torch-native": float(np.abs(native - reference).max()),
            "ort-f64": float(np.abs(ort - exact).max()),
            "torch-f64": float(np.abs(reference - exact).max()),
            "ulp": float(np.spacing(np.float32(largest))), "max abs logit": largest}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--data", default=str(data_dir()))
    parser.add_argument("--runs", default="runs/table")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    args = parser.parse_args()
    warnings.simplefilter("ignore", DeprecationWarning)  # the TorchScript ONNX exporter announces its removal
    warnings.filterwarnings("ignore", message="TF32 acceleration", category=UserWarning)  # oneDNN flag toggle
    d10 = load_dataset(published_set("Dset-1.0", args.data))
    lines = d10.split("test").lines
    columns = ["ort-torch", "torch-b1", "torch-native", "ort-f64", "torch-f64", "ulp", "max abs logit"]
    print(f"float32 logits on the {len(lines)} Dset-1.0 test lines, max abs differences "
          f"(torch {torch.__version__}, {torch.get_num_threads()} threads):")
    print("| network | seed | " + " | ".join(columns) + " | ort-torch <= 1e-5 | ort-torch <= PyTorch's own spread |")
    print("|---" * (len(columns) + 4) + "|")
    met = within_spread = total = 0
    with tempfile.TemporaryDirectory() as tmp:
        for name in MODEL_NAMES:
            for seed, net in networks(Path(args.runs), name, args.seeds, d10, Path(tmp)):
                row = agreement(net, lines)
                spread = max(row["torch-b1"], row["torch-native"])
                total += 1
                met += row["ort-torch"] <= 1e-5
                within_spread += row["ort-torch"] <= spread
                cells = [f"{row[c]:.1f}" if c == "max abs logit" else f"{row[c]:.1e}" for c in columns]
                print(f"| {name} | {seed} | " + " | ".join(cells) +
                      f" | {'yes' if row['ort-torch'] <= 1e-5 else 'NO'} | {'yes' if row['ort-torch'] <= spread else 'NO'} |")
    print(f"ort-torch <= 1e-5 on {met}/{total} networks; no further than PyTorch's own spread on "
          f"{within_spread}/{total}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
