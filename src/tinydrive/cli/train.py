"""``tinydrive train``, ``eval``, ``quantize``, ``export``: a run from data, scored, in int8, for deployment."""

from __future__ import annotations

from functools import partial
from pathlib import Path
from typing import Optional

import typer

from tinydrive.cli.options import (Calibration, Engine, InitPolicy, Model, SchedulePreset, Scheme,
                                   allow_missing_option, err, json_option, model_seed_option, old_model_seed_option, out, parse_seeds,
                                   print_json, quantized_argument, quiet_option, renamed_option, skip_bad_option,
                                   value)
from tinydrive.deploy.export import ExportFormat


def train(
    model: Optional[Model] = typer.Option(None, "--model", "-m", case_sensitive=False,
                                         help="The network (default vnn4)."),
    data: Optional[list[Path]] = typer.Option(
        None, "--data", "-d", help="Dataset folder or .tar.gz; repeat to combine (default: the published "
        "Dset-2.0, Dset-1.5 and Dset-1.0 from $TINYDRIVE_DATA, else simulated stand-ins)."),
    out_dir: Optional[Path] = typer.Option(None, "--out", "-o", help="Run directory (default "
                                           "runs/<model>-<time>)."),
    seeds: Optional[str] = typer.Option(None, "--seeds", help="Comma-separated seeds, one network each "
                                        "(default 0,1,2)."),
    schedule: Optional[SchedulePreset] = typer.Option(None, "--schedule", help="fast (default) or paper (1000 "
                                                      "epochs, lr 0.001)."),
    epochs: Optional[int] = typer.Option(None, "--epochs", help="Override the schedule's epochs."),
    lr: Optional[float] = typer.Option(None, "--lr", help="Override the (peak) learning rate."),
    batch_size: Optional[int] = typer.Option(None, "--batch-size", help="Override the batch size."),
    no_augment: bool = typer.Option(False, "--no-augment", help="Train on the lines as recorded."),
    augment_preset: Optional[str] = typer.Option(None, "--augment-preset", help="default (the line transforms), "
                                                 "camera (for another car: wider exposure, the track scaled, "
                                                 "a lifted black level; docs/robustness.md), line (the line "
                                                 "transforms alone) or none."),
    augment: Optional[list[str]] = typer.Option(None, "--augment", help="Change one augmentation setting, "
                                                "FIELD=VALUE (ranges LO:HI), e.g. --augment p_scale=0.5 "
                                                "--augment exposure_ratio=0.5:3; repeat for several."),
    init: Optional[InitPolicy] = typer.Option(None, "--init", help="revive (default: re-draw ReLU units dead on "
                                              "the training data) or torch (PyTorch's initialisation alone)."),
    engine: Engine = typer.Option("auto", "--engine", help="The training engine: auto (fused if the C kernels "
                                  "compile, else torch), fused (C kernels) or torch (vmap over the seeds); pin it "
                                  "for weights reproducible across machines."),
    _backend: Optional[str] = renamed_option("--backend", "--engine", "the training engine"),
    threads: int = typer.Option(0, "--threads", help="Worker threads of the fused engine (0 = one per core)."),
    resume: bool = typer.Option(False, "--resume", help="Continue the interrupted run in --out, with the "
                                "configuration and data stored in its run.json."),
    skip_bad: bool = skip_bad_option(),
    allow_missing_states: bool = allow_missing_option(),
    sim: bool = typer.Option(False, "--sim", help="Train on simulated Dset-2.0/1.5/1.0-like sets from the "
                             "built-in track world (the default when the published data is not found)."),
    sim_mix: Optional[float] = typer.Option(None, "--sim-mix", help="Mix simulated rows into the training "
                                            "split, this share of the whole (0 < FRACTION < 1), from the "
                                            "built-in world's Dset-2.0/1.5/1.0-like sets (generated once, "
                                            "cached)."),
    quiet: bool = quiet_option(),
) -> None:
    """Train a network from scratch (several seeds at once) and write a run directory."""
    from tinydrive.data import LoadConfig
    from tinydrive.storage import check_output_path
    from tinydrive.train import train as run_training
    from tinydrive.train.resume import TrainOptions, default_run_dir, train_setup, training_data
    from tinydrive.train.run import chance_notes

    options = TrainOptions(model=value(model), seeds=parse_seeds(seeds), schedule=value(schedule), epochs=epochs,
                           lr=lr, batch_size=batch_size, no_augment=no_augment, augment_preset=augment_preset,
                           augment=tuple(augment or ()) or None, init=value(init), engine=engine.value,
                           threads=threads, allow_missing_states=allow_missing_states)
    setup = train_setup(options, out_dir and check_output_path(out_dir), resume)
    load = LoadConfig(skip_bad=skip_bad, allow_missing_states=setup.allow_missing_states)
    dataset = training_data(setup, list(data or []), load, partial(_default_sets, quiet=quiet), sim, sim_mix, resume)
    out_dir = out_dir or default_run_dir(setup.config.model)
    err(f"training {setup.config.model} seeds {list(setup.config.seeds)} on {dataset.name} "
        f"({len(dataset.split('training'))} training rows) -> {out_dir}")
    run = run_training(setup.config, dataset, out_dir, resume=resume, progress=not quiet)
    metrics = run.meta.get("metrics", {})
    sps = metrics.get("samples_per_second")
    err(f"done: {out_dir} ({run.meta['engine']} engine, {metrics.get('train_seconds', 0):.1f} s"
        + (f", {sps:,.0f} samples/s" if sps else "") + ")")
    for note in chance_notes(run.seeds_at_chance()):
        err(note)
    out(str(out_dir))


def _default_sets(sim: bool, quiet: bool) -> list[Path]:
    from tinydrive.car.generate import default_training_sets
    from tinydrive.progress import task_progress

    with task_progress(not quiet, "simulating") as update:
        return default_training_sets(sim=sim, on_progress=update)


def evaluate(
    run_dir: Path = typer.Argument(..., metavar="RUN", help="A run directory written by `tinydrive train`, or a "
                                   "quantized run written by `tinydrive quantize` (evaluated by the int8 engine)."),
    data: Optional[list[Path]] = typer.Option(
        None, "--data", "-d", help="Dataset folder or .tar.gz; repeat for several (default: the run's own "
        "training sources that have the split; for a quantized run, its calibration data)."),
    split: str = typer.Option("test", "--split", help="Which split to evaluate."),
    dedupe: bool = typer.Option(False, "--dedupe", help="Drop rows that also occur in the run's training data."),
    skip_bad: bool = skip_bad_option(),
    allow_missing_states: bool = allow_missing_option(),
    as_json: bool = json_option(),
) -> None:
    """Accuracy per dataset and state, and the confusion matrix, over the run's seeds."""
    from tinydrive.data import LoadConfig, load_each
    from tinydrive.quant.store import load_any_run
    from tinydrive.train.evaluate import evaluate_run, render_eval

    run = load_any_run(run_dir)
    paths = list(data) if data else run.default_data(split)
    loaded = load_each(paths, LoadConfig(skip_bad=skip_bad, allow_missing_states=allow_missing_states))
    report = evaluate_run(run, [(str(p), d) for p, d in zip(paths, loaded)], split=split, dedupe=dedupe)
    if as_json:
        print_json(report)
    else:
        out(render_eval(report))


def quantize_command(
    run_dir: Path = typer.Argument(..., metavar="RUN", help="A run directory written by `tinydrive train`."),
    data: list[Path] = typer.Option(..., "--data", "-d", help="Dataset(s) whose TRAINING split calibrates the "
                                    "activation ranges (never a test split); repeat for several."),
    scheme: Scheme = typer.Option("tflite", "--scheme", help="tflite (per-channel int8, Q31 multipliers) or pow2 "
                                  "(power-of-two Qm.n, shifts)."),
    out_dir: Path = typer.Option(..., "--out", "-o", help="Output directory for the int8 models (must be new)."),
    calibration: Calibration = typer.Option("minmax", "--calibration", help="How ranges are taken: minmax or "
                                            "percentile."),
    percentile: float = typer.Option(99.99, "--percentile", help="With --calibration percentile."),
    skip_bad: bool = skip_bad_option(),
    allow_missing_states: bool = allow_missing_option(),
) -> None:
    """Post-training int8 quantization of every seed of a run (into a new --out)."""
    from tinydrive.data import LoadConfig, load_combined
    from tinydrive.quant.quantize import QuantConfig
    from tinydrive.quant.store import quantize_run
    from tinydrive.storage import require_new_output
    from tinydrive.train import load_run

    config = QuantConfig(scheme=scheme.value, calibration=calibration.value, percentile=percentile)
    require_new_output(out_dir)
    run = load_run(run_dir)
    dataset = load_combined(list(data), LoadConfig(skip_bad=skip_bad, allow_missing_states=allow_missing_states))
    meta = quantize_run(run, dataset, config, out_dir)
    err(f"quantized {meta['model']} seeds {meta['seeds']} ({meta['scheme']}, {meta['calibration']['method']} on "
        f"{meta['calibration']['rows']} training rows) -> {out_dir}; weights and tables {meta['weight_bytes']} bytes")
    out(str(out_dir))


def export_command(
    quantized: Path = quantized_argument(),
    fmt: ExportFormat = typer.Option("c", "--format", help="c (a C99 module), tflite (int8 flatbuffer, tflite "
                                     "scheme), onnx (the float model the int8 one came from) or onnx-qdq (the "
                                     "int8 model as QuantizeLinear/DequantizeLinear ONNX, tflite scheme)."),
    out_dir: Path = typer.Option(..., "--out", "-o", help="Output directory."),
    seed: Optional[int] = model_seed_option(),
    _seed: Optional[str] = old_model_seed_option(),
    as_json: bool = json_option(),
) -> None:
    """Export an int8 model for deployment; reports flash and RAM."""
    from tinydrive.deploy.export import export_model
    from tinydrive.quant.store import pick_seed
    from tinydrive.storage import check_output_path, claim_folder

    check_output_path(out_dir)
    chosen, model = pick_seed(quantized, seed)
    with claim_folder(out_dir):
        exported = export_model(model, fmt, out_dir, where=quantized)
    if as_json:
        print_json({**exported.info, "seed": chosen})
        return
    out("\n".join(str(path) for path in exported.files))
    if exported.summary:
        err(exported.summary)


COMMANDS = {"train": train, "eval": evaluate, "quantize": quantize_command, "export": export_command}
