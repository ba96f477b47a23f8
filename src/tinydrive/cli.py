"""The ``tinydrive`` command line: parses arguments and calls the library.

Every expected failure (bad data, a bad option, a full or read-only disk, an
output another command is writing, ...) is printed to stderr as one clear
message naming the file, field or value, with exit code 1. Anything else is a
bug: one line "internal error ... rerun with --debug" and exit code 70.
``--debug`` (or ``TINYDRIVE_DEBUG=1``) shows the traceback instead.
"""

from __future__ import annotations

import logging
import os
import sys
import time
from pathlib import Path
from typing import Any, Optional

import typer

from tinydrive.errors import ConfigError, DatasetError, TinydriveError, printable
from tinydrive.paths import data_dir

app = typer.Typer(
    help="tinydrive: tiny CNNs that drive a line-scan mini-vehicle robustly.",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    add_completion=False,
)
data_app = typer.Typer(help="Inspect datasets in the published layout.", no_args_is_help=True)
app.add_typer(data_app, name="data")
sim_app = typer.Typer(help="The track world: generate datasets, look at what the car sees, check circuits.",
                      no_args_is_help=True)
app.add_typer(sim_app, name="sim")
expert_app = typer.Typer(help="The handcrafted expert (CVA): its accuracy on recordings and on the track.",
                         no_args_is_help=True)
app.add_typer(expert_app, name="expert")

_state = {"debug": bool(os.environ.get("TINYDRIVE_DEBUG"))}

#: The three published training sets the paper combines (Dset-All without the I-sets).
DEFAULT_TRAIN_SETS = ("Dset-2.0", "Dset-1.5", "Dset-1.0")


def _published(name: str) -> Path:
    """Return the archive (or folder) of a published set in the default data folder."""
    root = data_dir()
    for candidate in (root / f"{name}.tar.gz", root / name):
        if candidate.exists():
            return candidate
    raise DatasetError(f"no --data given and {name} was not found in {root} (looked for {name}.tar.gz and "
                       f"{name}/); set TINYDRIVE_DATA to the folder holding the published datasets, or pass --data")


def _published_available() -> bool:
    """Whether all of the published training sets are in the data folder."""
    root = data_dir()
    return all((root / f"{n}.tar.gz").exists() or (root / n).exists() for n in DEFAULT_TRAIN_SETS)


#: Exit code of an unexpected exception (a bug): EX_SOFTWARE of sysexits.h.
EXIT_INTERNAL = 70


def _print_json(obj: Any) -> None:
    import json

    typer.echo(json.dumps(obj, indent=1))


def _err(message: str) -> None:
    typer.echo(printable(message), err=True)


def _out(text: str) -> None:
    """Print to stdout; file names that are not UTF-8 as ``\\xNN`` (never an encoding error)."""
    typer.echo(printable(text))


class _Messages(logging.Handler):
    """Print the library's warnings and notes (``logging.getLogger("tinydrive")``) as plain lines on stderr."""

    def emit(self, record: logging.LogRecord) -> None:
        _err(record.getMessage())


def _allow_missing_option():
    return typer.Option(False, "--allow-missing-states", help="Use a set whose splits lack some of the seven "
                        "states (recorded in the run) instead of refusing it.")


@app.callback()
def _main(debug: bool = typer.Option(False, "--debug", help="Show tracebacks on errors.")) -> None:
    if debug:
        _state["debug"] = True


# --------------------------------------------------------------------------
# models


@app.command()
def models(as_json: bool = typer.Option(False, "--json", help="Machine-readable output.")) -> None:
    """The five networks: parameters, MACs, activation memory, and the paper's Table I."""
    from tinydrive.nets import MODEL_NAMES, model_cost

    costs = [model_cost(name) for name in MODEL_NAMES]
    if as_json:
        _print_json([c.to_json() for c in costs])
        return
    typer.echo(f"{'model':<8}{'params':>9}{'paper':>9}{'MACs':>10}{'paper KMAC':>12}{'act int8 B':>12}"
               f"{'act f32 B':>11}")
    for c in costs:
        typer.echo(f"{c.name:<8}{c.params:>9,}{c.paper_kparams:>8.2f}K{c.macs:>10,}{c.paper_kmacs:>12.2f}"
                   f"{c.activation_peak_bytes_int8:>12,}{c.activation_peak_bytes_float32:>11,}")
    typer.echo("MACs: conv+FC multiply-accumulates (bias, ReLU, pooling not counted); the paper's Table I counts "
               "more.\nactivation: largest input+output pair of one layer (ping-pong buffers, in-place ReLU).")


# --------------------------------------------------------------------------
# data


@data_app.command("audit")
def data_audit(
    paths: list[Path] = typer.Argument(..., help="Dataset folders or .tar.gz archives."),
    as_json: bool = typer.Option(False, "--json", help="Machine-readable output."),
    no_cache: bool = typer.Option(False, "--no-cache", help="Decode every file again."),
) -> None:
    """Counts per split and state, duplicate rows, train/test leakage, and every bad file.

    Exits with status 1 when any file is bad.
    """
    from tinydrive.data import LoadConfig
    from tinydrive.data.audit import audit

    report = audit(paths, LoadConfig(cache=not no_cache))
    if as_json:
        _print_json(report.to_json())
    else:
        _out(report.render())
    if not report.ok:
        raise typer.Exit(1)


# --------------------------------------------------------------------------
# train


def _parse_seeds(text: str) -> tuple[int, ...]:
    from tinydrive.validate import check_seed

    try:
        seeds = tuple(int(s) for s in text.split(",") if s.strip())
    except ValueError:
        raise ConfigError(f"--seeds {text!r}: expected comma-separated integers such as 0,1,2") from None
    if not seeds:
        raise ConfigError("--seeds: expected at least one seed")
    return tuple(check_seed(s, "--seeds") for s in seeds)


def _load(paths: list[Path], skip_bad: bool, allow_missing_states: bool = False):
    from tinydrive.data import LoadConfig, load_dataset

    config = LoadConfig(skip_bad=skip_bad, allow_missing_states=allow_missing_states)
    loaded = []
    for path in paths:
        dataset = load_dataset(path, config)
        for problem in dataset.skipped:
            _err(f"skipped {problem}")
        for split, states in dataset.sources[0].get("missing_states", {}).items():
            _err(f"{path}: split {split} has no images of {', '.join(states)} (allowed by --allow-missing-states)")
        loaded.append((str(path), dataset))
    return loaded


@app.command()
def train(
    model: Optional[str] = typer.Option(None, "--model", "-m", help="vnn1, vnn2, vnn3, vnn4 (default) or lenet5."),
    data: Optional[list[Path]] = typer.Option(
        None, "--data", "-d", help="Dataset folder or .tar.gz; repeat to combine (default: the published "
        "Dset-2.0, Dset-1.5 and Dset-1.0 from $TINYDRIVE_DATA)."),
    out: Optional[Path] = typer.Option(None, "--out", "-o", help="Run directory (default runs/<model>-<time>)."),
    seeds: Optional[str] = typer.Option(None, "--seeds", help="Comma-separated seeds, one network each "
                                        "(default 0,1,2)."),
    schedule: Optional[str] = typer.Option(None, "--schedule", help="fast (default) or paper (1000 epochs, "
                                           "lr 0.001)."),
    epochs: Optional[int] = typer.Option(None, "--epochs", help="Override the schedule's epochs."),
    lr: Optional[float] = typer.Option(None, "--lr", help="Override the (peak) learning rate."),
    batch_size: Optional[int] = typer.Option(None, "--batch-size", help="Override the batch size."),
    no_augment: bool = typer.Option(False, "--no-augment", help="Train on the lines as recorded."),
    init: Optional[str] = typer.Option(None, "--init", help="revive (default: re-draw ReLU units dead on the "
                                       "training data) or torch (PyTorch's initialisation alone)."),
    backend: str = typer.Option("auto", "--backend", help="auto, fused (C kernels) or torch."),
    threads: int = typer.Option(0, "--threads", help="Worker threads (0 = one per core)."),
    resume: bool = typer.Option(False, "--resume", help="Continue the interrupted run in --out, with the "
                                "configuration and data stored in its run.json."),
    skip_bad: bool = typer.Option(False, "--skip-bad", help="Load the good files, list the bad ones."),
    allow_missing_states: bool = _allow_missing_option(),
    sim: bool = typer.Option(False, "--sim", help="Train on simulated Dset-2.0/1.5/1.0-like sets from the "
                             "built-in track world (the default when the published data is not found)."),
    quiet: bool = typer.Option(False, "--quiet", "-q", help="No progress bar."),
) -> None:
    """Train a network from scratch (several seeds at once) and write a run directory."""
    from tinydrive.data import combine
    from tinydrive.storage import check_output_path
    from tinydrive.train import AugmentConfig, TrainConfig, load_run, preset
    from tinydrive.train import train as run_training

    if resume and out is None:
        raise typer.BadParameter("--resume needs --out RUN")
    if out is not None:
        check_output_path(out)
    if resume and (out / "run.json").is_file():
        stored = load_run(out).meta
        config = TrainConfig.from_json(stored["config"], printable(str(out / "run.json")))
        given = {"--model": model, "--seeds": seeds, "--schedule": schedule, "--epochs": epochs, "--lr": lr,
                 "--batch-size": batch_size, "--no-augment": no_augment or None, "--init": init}
        conflicting = [flag for flag, value in given.items() if value is not None]
        if conflicting:
            raise typer.BadParameter(f"--resume continues {out} with its stored configuration; drop "
                                     f"{', '.join(conflicting)} (or train into a new --out)")
        if backend != "auto":
            config.backend = backend
        allow_missing_states = allow_missing_states or config.allow_missing_states
        if not data:
            data = [Path(s["path"]) for s in stored["data"]["sources"]]
    else:
        config = TrainConfig(
            model=model or "vnn4",
            seeds=_parse_seeds(seeds or "0,1,2"),
            schedule=preset(schedule or "fast", epochs=epochs, lr=lr, batch_size=batch_size),
            augment=AugmentConfig(enabled=not no_augment),
            backend=backend,
            threads=threads,
            init=init or "revive",
            allow_missing_states=allow_missing_states,
        )
    if data:
        paths = list(data)
    elif sim or not _published_available():
        from tinydrive.loop.record import default_sim_sets

        if not sim:
            _err(f"the published datasets are not in {data_dir()} (set TINYDRIVE_DATA): training on simulated "
                 f"Dset-2.0/1.5/1.0-like sets from the built-in track world instead")
        bar, update = _progress_bar("simulating", quiet)
        if bar is not None:
            with bar:
                paths = default_sim_sets(progress=update)
        else:
            paths = default_sim_sets()
    else:
        paths = [_published(name) for name in DEFAULT_TRAIN_SETS]
    loaded = _load(paths, skip_bad, allow_missing_states)
    dataset = combine([d for _, d in loaded], name="+".join(d.name for _, d in loaded) if len(loaded) > 1 else None)
    if out is None:
        out = Path("runs") / f"{config.model}-{time.strftime('%Y%m%d-%H%M%S')}"
    split = dataset.split("training")
    _err(f"training {config.model} seeds {list(config.seeds)} on {dataset.name} ({len(split)} training rows) "
         f"-> {out}")
    run = run_training(config, dataset, out, resume=resume, progress=not quiet)
    metrics = run.meta.get("metrics", {})
    sps = metrics.get("samples_per_second")
    _err(f"done: {out} ({run.meta['engine']} engine, {metrics.get('train_seconds', 0):.1f} s"
         + (f", {sps:,.0f} samples/s" if sps else "") + ")")
    _out(str(out))


# --------------------------------------------------------------------------
# eval


@app.command("eval")
def evaluate(
    run_dir: Path = typer.Argument(..., metavar="RUN", help="A run directory written by `tinydrive train`, or a "
                                   "quantized run written by `tinydrive quantize` (evaluated by the int8 engine)."),
    data: Optional[list[Path]] = typer.Option(
        None, "--data", "-d", help="Dataset folder or .tar.gz; repeat for several (default: the run's own "
        "training sources that have the split)."),
    split: str = typer.Option("test", "--split", help="Which split to evaluate."),
    dedupe: bool = typer.Option(False, "--dedupe", help="Drop rows that also occur in the run's training data."),
    skip_bad: bool = typer.Option(False, "--skip-bad", help="Load the good files, list the bad ones."),
    allow_missing_states: bool = _allow_missing_option(),
    as_json: bool = typer.Option(False, "--json", help="Machine-readable output."),
) -> None:
    """Accuracy per dataset and state, and the confusion matrix, over the run's seeds."""
    from tinydrive.data.dataset import SPLIT_ALIASES
    from tinydrive.quant.store import is_quantized_run
    from tinydrive.train import load_run
    from tinydrive.train.evaluate import evaluate_run, render_eval

    if is_quantized_run(run_dir):
        report = _evaluate_quantized(run_dir, data, split, dedupe, skip_bad, allow_missing_states)
    else:
        run = load_run(run_dir)
        if not data:
            sources = [Path(s["path"]) for s in run.meta["data"]["sources"]]
            want = SPLIT_ALIASES.get(split, split)
            data = [p for p, s in zip(sources, run.meta["data"]["sources"]) if want in s.get("rows", {})]
            if not data:
                raise DatasetError(f"{run_dir}: none of the run's training sources has a {split!r} split; "
                                   f"pass --data")
        report = evaluate_run(run, _load(list(data), skip_bad, allow_missing_states), split=split, dedupe=dedupe)
    if as_json:
        _print_json(report)
    else:
        _out(render_eval(report))


# --------------------------------------------------------------------------
# sim


def _progress_bar(label: str, quiet: bool):
    """A rich progress callback ``(task, done, total)`` on stderr, or None when quiet."""
    if quiet:
        return None, None
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    from rich.console import Console

    bar = Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                   console=Console(stderr=True), transient=False)
    tasks: dict[str, int] = {}

    def update(task: str, done: int, total: int) -> None:
        if task not in tasks:
            tasks[task] = bar.add_task(f"{label} {task}", total=total)
        bar.update(tasks[task], completed=done)

    return bar, update


def _world_config(circuit: str, light: Optional[str], frame_ms: Optional[float] = None, **changes):
    from dataclasses import replace

    from tinydrive.sim.camera import SceneRanges
    from tinydrive.sim.track import circuit_by_name
    from tinydrive.sim.vehicle import VehicleConfig
    from tinydrive.sim.world import WorldConfig

    circuit_by_name(circuit)  # validate early, with the file's own error
    scene = SceneRanges()
    if light:
        try:
            parts = [float(x) for x in light.split(",")]
        except ValueError:
            raise ConfigError(f"--light {light!r}: expected DN/ms as a number or LOW,HIGH") from None
        if len(parts) not in (1, 2):
            raise ConfigError(f"--light {light!r}: expected one number or LOW,HIGH")
        scene = scene.with_light(parts[0] if len(parts) == 1 else (parts[0], parts[1]))
    vehicle = VehicleConfig() if frame_ms is None else VehicleConfig(frame_period_ms=frame_ms)
    return replace(WorldConfig(circuit=circuit, vehicle=vehicle).with_scene(scene), **changes)


@sim_app.command("generate")
def sim_generate(
    out: Path = typer.Option(..., "--out", "-o", help="Output folder (the dataset root, e.g. sets/Dset-1.0)."),
    exposure_ms: float = typer.Option(1.0, "--exposure-ms", help="Cam-VNN's fixed exposure for the set."),
    per_class: int = typer.Option(1000, "--per-class", help="Training frames per state."),
    test_per_class: int = typer.Option(300, "--test-per-class", help="Test frames per state (0: no test split)."),
    seed: int = typer.Option(0, "--seed", help="Everything random derives from it."),
    circuit: str = typer.Option("figure-eight", "--circuit", help="Built-in circuit name or a .yaml/.json file."),
    light: Optional[str] = typer.Option(None, "--light", help="White level in DN per ms: a number or LOW,HIGH "
                                        "(default 85,125)."),
    cars: int = typer.Option(64, "--cars", help="Cars (recording sessions) per split."),
    stride: int = typer.Option(4, "--stride", help="Keep every n-th frame of a car."),
    label: str = typer.Option("truth", "--label", help="State folders from the map (truth) or the expert."),
    raw: bool = typer.Option(False, "--raw", help="Store raw sensor values, not through the published lookup "
                             "table."),
    quiet: bool = typer.Option(False, "--quiet", "-q", help="No progress bar."),
) -> None:
    """Write a dataset from the world in the published layout, with a manifest."""
    from tinydrive.loop.record import GenerateConfig, generate

    config = GenerateConfig(exposure_ms=exposure_ms, per_class=per_class, test_per_class=test_per_class,
                            seed=seed, cars=cars, stride=stride, label=label, published_lut=not raw,
                            world=_world_config(circuit, light))
    start = time.perf_counter()
    bar, update = _progress_bar("collecting", quiet)
    if bar is not None:
        with bar:
            summary = generate(config, out, progress=update)
    else:
        summary = generate(config, out)
    agreement = ", ".join(f"{k} {100 * v:.1f} %" for k, v in summary["expert_agreement"].items())
    _err(f"wrote {summary['files']} files to {out} in {time.perf_counter() - start:.1f} s "
         f"(expert agrees with the map on {agreement})")
    _out(str(out))


@sim_app.command("show")
def sim_show(
    out: Optional[Path] = typer.Option(None, "--out", "-o", help="Write the picture here instead of opening a "
                                       "window (.png, .pdf, .svg, ...; .png is added to a name without a suffix)."),
    frames: int = typer.Option(3000, "--frames", help="Frames to drive (5 ms each)."),
    seed: int = typer.Option(0, "--seed"),
    circuit: str = typer.Option("figure-eight", "--circuit", help="Built-in circuit name or a .yaml/.json file."),
    exposure_ms: float = typer.Option(1.0, "--exposure-ms", help="Cam-VNN's fixed exposure."),
    light: Optional[str] = typer.Option(None, "--light", help="White level in DN per ms (number or LOW,HIGH)."),
) -> None:
    """Draw the track map with the car's path and a waterfall of both cameras with the states."""
    import matplotlib

    from tinydrive.report.show import ShowConfig, show

    if out is None and matplotlib.get_backend().lower() in ("agg", "pdf", "svg", "ps", "cairo", "template"):
        out = Path("sim-show.png")
        _err(f"no display (matplotlib backend {matplotlib.get_backend()}): writing {out}")
    written = show(ShowConfig(frames=frames, seed=seed,
                              world=_world_config(circuit, light, student_exposure_ms=exposure_ms)), out)
    if written is not None:
        _out(str(written))


@sim_app.command("check")
def sim_check(
    circuit: str = typer.Argument("figure-eight", help="Built-in circuit name or a .yaml/.json file."),
    as_json: bool = typer.Option(False, "--json", help="Machine-readable output."),
) -> None:
    """Validate a circuit file and list its pieces (errors name the piece and field)."""
    import math

    from tinydrive.sim.track import circuit_by_name

    c = circuit_by_name(circuit)
    if as_json:
        _print_json(c.to_json())
        return
    typer.echo(f"{c.name}: {len(c.pieces)} pieces, lap {c.length_m:.2f} m, track {c.track_width_m} m "
               f"(from {c.source})")
    for p in c.pieces:
        typer.echo(f"  {p.index:>3} {p.type:<18} {p.length_m:6.3f} m  starts at ({p.start.x_m:7.3f}, "
                   f"{p.start.y_m:7.3f}) heading {math.degrees(p.start.heading_rad):7.1f} deg  -> {p.state}")


# --------------------------------------------------------------------------
# expert


@expert_app.command("eval")
def expert_eval(
    data: Optional[list[Path]] = typer.Option(None, "--data", "-d", help="Published-layout dataset(s); default: "
                                              "Dset-2.0, Dset-1.5 and Dset-1.0 from TINYDRIVE_DATA."),
    split: str = typer.Option("test", "--split", help="Split to score."),
    raw: bool = typer.Option(False, "--raw", help="The lines are raw sensor values (no published lookup table)."),
    skip_bad: bool = typer.Option(False, "--skip-bad", help="Load the good files, list the bad ones."),
    as_json: bool = typer.Option(False, "--json", help="Machine-readable output."),
) -> None:
    """The expert (CVA) on recorded sets: one stream per state in file-number order, accuracy per state."""
    from tinydrive.expert.cva import CVAConfig
    from tinydrive.expert.evaluate import published_accuracy
    from tinydrive.states import STATES

    paths = list(data) if data else [_published(name) for name in DEFAULT_TRAIN_SETS]
    results = []
    for path, ds in _load(paths, skip_bad):
        score = published_accuracy(ds, split=split, config=CVAConfig(input="raw" if raw else "published"))
        results.append({"data": str(path), "name": ds.name, **score.to_json()})
    if as_json:
        _print_json(results)
        return
    typer.echo(f"{'set':<14}{'frames':>7}{'acc %':>8}  " + " ".join(f"{s[:8]:>8}" for s in STATES))
    for r in results:
        per = " ".join(f"{100 * v:8.1f}" if v is not None else f"{'-':>8}" for v in r["per_state"].values())
        typer.echo(f"{r['name']:<14}{r['frames']:>7}{100 * r['accuracy']:8.2f}  {per}")


@expert_app.command("stream")
def expert_stream(
    exposure: str = typer.Option("auto", "--exposure", help="auto (PID) or a fixed Cam-CVA exposure in ms."),
    cars: int = typer.Option(32, "--cars"),
    frames: int = typer.Option(3000, "--frames", help="Frames per car (5 ms each)."),
    seed: int = typer.Option(0, "--seed"),
    circuit: str = typer.Option("figure-eight", "--circuit"),
    light: Optional[str] = typer.Option("100", "--light", help="White level in DN per ms (number or LOW,HIGH); "
                                        "default nominal 100."),
    as_json: bool = typer.Option(False, "--json", help="Machine-readable output."),
) -> None:
    """The expert driving the simulated track: its accuracy against the map, on the stream."""
    from tinydrive.expert.drive import DriveConfig
    from tinydrive.expert.evaluate import fixed_exposure, stream_accuracy
    from tinydrive.sim.camera import SceneRanges

    world = _world_config(circuit, light)
    if light == "100":
        world = world.with_scene(SceneRanges.nominal())
    drive = DriveConfig()
    if exposure != "auto":
        try:
            exposure_ms = float(exposure)
        except ValueError:
            raise ConfigError(f"--exposure {exposure!r}: expected auto or a number of ms") from None
        world, drive = fixed_exposure(exposure_ms, drive, world)
    score = stream_accuracy(world, drive, cars=cars, frames=frames, seed=seed)
    if as_json:
        _print_json({"exposure": exposure, "light": light, **score.to_json()})
        return
    typer.echo(f"expert on {score.frames:,} frames ({cars} cars x {frames}), exposure {exposure}: "
               f"{100 * score.accuracy:.2f} %")
    for state, recall in score.per_state().items():
        typer.echo(f"  {state:<16} {'-' if recall is None else f'{100 * recall:.2f} %'}")


def _evaluate_quantized(qdir: Path, data, split: str, dedupe: bool, skip_bad: bool,
                        allow_missing_states: bool) -> dict:
    """``tinydrive eval Q``: the int8 models of a quantized run, through the integer engine."""
    from tinydrive.quant.store import load_quantized, read_quant_meta
    from tinydrive.train import load_run
    from tinydrive.train.evaluate import evaluate_split

    meta = read_quant_meta(qdir)
    models = load_quantized(qdir)
    if not data:
        data = [Path(s["path"]) for s in meta["calibration"]["data"] if s.get("path")]
    hashes = load_run(meta["run"]).train_row_hashes() if dedupe else None
    results = [evaluate_split(models, ds.split(split), str(path), ds.name, split, hashes).to_json()
               for path, ds in _load(list(data), skip_bad, allow_missing_states)]
    return {"model": meta["model"], "seeds": sorted(models), "run": str(qdir), "split": split, "dedupe": dedupe,
            "int8": {"scheme": meta["scheme"]}, "results": results}


# --------------------------------------------------------------------------
# quantize, export


@app.command("quantize")
def quantize_command(
    run_dir: Path = typer.Argument(..., metavar="RUN", help="A run directory written by `tinydrive train`."),
    calib: list[Path] = typer.Option(..., "--calib", help="Dataset(s) whose TRAINING split calibrates the "
                                     "activation ranges (never a test split); repeat for several."),
    scheme: str = typer.Option("tflite", "--scheme", help="tflite (per-channel int8, Q31 multipliers) or pow2 "
                               "(power-of-two Qm.n, shifts)."),
    out: Path = typer.Option(..., "--out", "-o", help="Output directory for the int8 models."),
    calibration: str = typer.Option("minmax", "--calibration", help="minmax or percentile."),
    percentile: float = typer.Option(99.99, "--percentile", help="With --calibration percentile."),
    skip_bad: bool = typer.Option(False, "--skip-bad", help="Load the good files, list the bad ones."),
    allow_missing_states: bool = _allow_missing_option(),
) -> None:
    """Post-training int8 quantization of every seed of a run (into a new --out)."""
    from tinydrive.data import combine
    from tinydrive.quant.quantize import QuantConfig
    from tinydrive.quant.store import quantize_run
    from tinydrive.storage import require_new_output
    from tinydrive.train import load_run

    config = QuantConfig(scheme=scheme, calibration=calibration, percentile=percentile)
    require_new_output(out)
    run = load_run(run_dir)
    loaded = _load(list(calib), skip_bad, allow_missing_states)
    dataset = combine([d for _, d in loaded], name="+".join(d.name for _, d in loaded) if len(loaded) > 1 else None)
    meta = quantize_run(run, dataset, config, out)
    _err(f"quantized {meta['model']} seeds {meta['seeds']} ({meta['scheme']}, {meta['calibration']['method']} on "
         f"{meta['calibration']['rows']} training rows) -> {out}; weights and tables {meta['weight_bytes']} bytes")
    _out(str(out))


@app.command("export")
def export_command(
    quantized: Path = typer.Argument(..., metavar="Q", help="A quantized run (directory) or one .int8.safetensors."),
    fmt: str = typer.Option("c", "--format", help="c (a C99 module), tflite (int8 flatbuffer, tflite scheme), "
                            "onnx (the float model the int8 one came from) or onnx-qdq (the int8 model as "
                            "QuantizeLinear/DequantizeLinear ONNX, tflite scheme)."),
    out: Path = typer.Option(..., "--out", "-o", help="Output directory."),
    seed: Optional[int] = typer.Option(None, "--seed", help="Which seed (default: the first)."),
    as_json: bool = typer.Option(False, "--json", help="Machine-readable output."),
) -> None:
    """Export an int8 model for deployment; reports flash and RAM."""
    from tinydrive.errors import ModelError
    from tinydrive.quant.store import load_quantized
    from tinydrive.storage import check_output_path, claim_folder

    if fmt not in ("c", "tflite", "onnx", "onnx-qdq"):
        raise ConfigError(f"--format {fmt!r}: expected c, tflite, onnx or onnx-qdq")
    check_output_path(out)
    models = load_quantized(quantized)
    chosen = seed if seed is not None else sorted(models)[0]
    if chosen not in models:
        raise ModelError(f"{printable(str(quantized))}: no seed {chosen}; it has seeds {sorted(models)}")
    with claim_folder(out):
        _export(models, chosen, quantized, fmt, out, as_json)


def _export(models, chosen: int, quantized: Path, fmt: str, out: Path, as_json: bool) -> None:
    from tinydrive.deploy.c_export import export_c
    from tinydrive.errors import ModelError

    if fmt == "tflite":
        from tinydrive.deploy.tflite_export import export_tflite

        path = export_tflite(models[chosen], out)
        info = {"seed": chosen, "scheme": models[chosen].scheme, "tflite": str(path), "bytes": path.stat().st_size}
        _print_json(info) if as_json else _out(str(path))
        return
    if fmt == "onnx":
        from tinydrive.deploy.onnx_export import export_onnx
        from tinydrive.train import load_run

        source = models[chosen].source
        if not source.get("run"):
            raise ModelError(f"{quantized}: does not record the float run it came from; ONNX needs the float model")
        net = load_run(source["run"]).load_models()[int(source.get("seed", chosen))]
        path = export_onnx(net, out)
        info = {"seed": chosen, "onnx": str(path), "bytes": path.stat().st_size, "float_run": source["run"]}
        _print_json(info) if as_json else _out(str(path))
        return
    if fmt == "onnx-qdq":
        from tinydrive.deploy.onnx_export import export_qdq_onnx

        path = export_qdq_onnx(models[chosen], out)
        info = {"seed": chosen, "onnx_qdq": str(path), "bytes": path.stat().st_size}
        _print_json(info) if as_json else _out(str(path))
        return
    module = export_c(models[chosen], out)
    if as_json:
        _print_json({"seed": chosen, "scheme": models[chosen].scheme, **module.to_json()})
        return
    _out(f"{module.source}\n{module.header}")
    _err(f"{models[chosen].model} seed {chosen} ({models[chosen].scheme}): flash {module.flash_bytes} bytes "
         f"(weights, biases, requantization tables), RAM {module.ram_bytes} bytes (activation arena); entry point "
         f"{module.function}()")


#: Click's base exception (typer may vendor click: take it from typer's own BadParameter).
_ClickException = next(c for c in typer.BadParameter.__mro__ if c.__name__ == "ClickException")


def main() -> None:
    """Entry point of the ``tinydrive`` console script (see the module docstring for exit codes)."""
    from tinydrive.storage import os_reason

    messages = logging.getLogger("tinydrive")
    if not any(isinstance(h, _Messages) for h in messages.handlers):
        messages.addHandler(_Messages())
    messages.setLevel(logging.INFO)
    messages.propagate = False
    _state["debug"] = bool(os.environ.get("TINYDRIVE_DEBUG")) or "--debug" in sys.argv[1:]
    try:
        code = app(standalone_mode=False)
    except _ClickException as exc:
        command = getattr(getattr(exc, "ctx", None), "command_path", "tinydrive")
        _err(f"error: {exc.format_message()} (see `{command} --help`)")
        sys.exit(exc.exit_code)
    except typer.Abort:
        _err("aborted")
        sys.exit(1)
    except KeyboardInterrupt:
        _err("interrupted")
        sys.exit(130)
    except TinydriveError as exc:
        if _state["debug"]:
            raise
        _err(f"error: {exc}")
        sys.exit(1)
    except MemoryError:
        if _state["debug"]:
            raise
        _err("error: out of memory: reduce the sizes asked for (--cars, --per-class, --frames, --batch-size)")
        sys.exit(1)
    except OSError as exc:  # the environment refused something: a full or read-only disk, a permission
        if _state["debug"]:
            raise
        where = exc.filename if exc.filename is not None else "tinydrive"
        _err(f"error: {printable(str(where))}: {os_reason(exc)}")
        sys.exit(1)
    except Exception as exc:  # noqa: BLE001 - anything else is a bug: one line, the traceback on request
        if _state["debug"]:
            raise
        first = (str(exc).splitlines() or [""])[0][:200]
        _err(f"internal error ({type(exc).__name__}: {printable(first)}); rerun with --debug for the traceback "
             "and report it")
        sys.exit(EXIT_INTERNAL)
    if isinstance(code, int) and code:
        sys.exit(code)


if __name__ == "__main__":
    main()
