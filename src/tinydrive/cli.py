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
from enum import Enum
from pathlib import Path
from typing import Any, Optional

import typer

from tinydrive.deploy.export import ExportFormat
from tinydrive.errors import ConfigError, TinydriveError, printable
from tinydrive.car.generate import LABELS
from tinydrive.car.drive import DRIVERS
from tinydrive.loop.replay import REPLAY_BASES
from tinydrive.loop.rules import MAX_VISITS_PER_SAMPLE, RULES
from tinydrive.targets.firmware import BACKENDS as TARGET_BACKENDS
from tinydrive.nets.models import MODEL_NAMES
from tinydrive.quant.model import SCHEMES
from tinydrive.quant.quantize import CALIBRATIONS
from tinydrive.train.init import INIT_POLICIES
from tinydrive.train.schedule import PRESETS
from tinydrive.train.trainer import BACKENDS


def _choices(name: str, values) -> type[Enum]:
    """An enum of the library's own names for a fixed choice (click checks it before any work starts)."""
    return Enum(name, {v.replace("-", "_"): v for v in values}, type=str)


Model = _choices("Model", MODEL_NAMES)
SchedulePreset = _choices("SchedulePreset", PRESETS)
InitPolicy = _choices("InitPolicy", INIT_POLICIES)
Backend = _choices("Backend", BACKENDS)
Scheme = _choices("Scheme", SCHEMES)
Calibration = _choices("Calibration", CALIBRATIONS)
Label = _choices("Label", LABELS)
Rule = _choices("Rule", RULES)
Driver = _choices("Driver", DRIVERS)
ReplayBase = _choices("ReplayBase", REPLAY_BASES)
TargetBackend = _choices("TargetBackend", TARGET_BACKENDS)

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
loop_app = typer.Typer(help="The closed imitation loop: deploy, keep what the expert labels differently, retrain. "
                       "`tinydrive loop --out RUN` runs it; `loop report RUN`, `loop export RUN` read it.")
app.add_typer(loop_app, name="loop")
targets_app = typer.Typer(help="Microcontroller targets: the int8 models as Cortex-M4 firmware on an emulated board. "
                          "`targets build Q --out DIR`, `targets run Q --data PATH`, `targets estimate Q`, "
                          "`targets constants`, `targets check-paper`, `targets pareto Q... --out DIR`.")
app.add_typer(targets_app, name="targets")

_state = {"debug": bool(os.environ.get("TINYDRIVE_DEBUG"))}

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


def _json_option():
    return typer.Option(False, "--json", help="Machine-readable output on stdout.")


def _skip_bad_option():
    return typer.Option(False, "--skip-bad", help="Load the good files, list the bad ones.")


def _quiet_option():
    return typer.Option(False, "--quiet", "-q", help="No progress bar.")


def _quantized_argument():
    return typer.Argument(..., metavar="Q", help="A quantized run (directory) or one .int8.safetensors.")


def _model_seed_option():
    return typer.Option(None, "--seed", help="Which seed of the quantized run (default: the first).")


def _backend_option():
    return typer.Option("tinydrive", "--backend", help="What runs the layers: tinydrive (our Cortex-M4 DSP kernels), "
                        "cmsis-nn (Arm's CMSIS-NN, tflite scheme) or reference (the plain generated C).")


def _opt_option():
    return typer.Option("-O2", "--opt", help="Optimisation level: -O2 or -Os.")


def _cmsis_nn_option():
    return typer.Option(None, "--cmsis-nn", help="CMSIS-NN source folder for --backend cmsis-nn (default: "
                        "$TINYDRIVE_CMSIS_NN, else ../shared/third_party/CMSIS-NN beside the repository).")


def _seed_option(what: str):
    return typer.Option(0, "--seed", help=f"Seed of {what}: everything random derives from it.")


def _circuit_option():
    return typer.Option("figure-eight", "--circuit", help="Built-in circuit name or a .yaml/.json file.")


def _light_option(default_text: str):
    return typer.Option(None, "--light", help=f"White level in DN per ms: a number (fixed) or LOW,HIGH (drawn per "
                        f"session); default {default_text}.")


@app.callback()
def _main(debug: bool = typer.Option(False, "--debug", help="Show tracebacks on errors.")) -> None:
    if debug:
        _state["debug"] = True


# --------------------------------------------------------------------------
# models


@app.command()
def models(as_json: bool = _json_option()) -> None:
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
    as_json: bool = _json_option(),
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
    model: Optional[Model] = typer.Option(None, "--model", "-m", case_sensitive=False,
                                         help="The network (default vnn4)."),
    data: Optional[list[Path]] = typer.Option(
        None, "--data", "-d", help="Dataset folder or .tar.gz; repeat to combine (default: the published "
        "Dset-2.0, Dset-1.5 and Dset-1.0 from $TINYDRIVE_DATA, else simulated stand-ins)."),
    out: Optional[Path] = typer.Option(None, "--out", "-o", help="Run directory (default runs/<model>-<time>)."),
    seeds: Optional[str] = typer.Option(None, "--seeds", help="Comma-separated seeds, one network each "
                                        "(default 0,1,2)."),
    schedule: Optional[SchedulePreset] = typer.Option(None, "--schedule", help="fast (default) or paper (1000 "
                                                      "epochs, lr 0.001)."),
    epochs: Optional[int] = typer.Option(None, "--epochs", help="Override the schedule's epochs."),
    lr: Optional[float] = typer.Option(None, "--lr", help="Override the (peak) learning rate."),
    batch_size: Optional[int] = typer.Option(None, "--batch-size", help="Override the batch size."),
    no_augment: bool = typer.Option(False, "--no-augment", help="Train on the lines as recorded."),
    init: Optional[InitPolicy] = typer.Option(None, "--init", help="revive (default: re-draw ReLU units dead on "
                                              "the training data) or torch (PyTorch's initialisation alone)."),
    backend: Backend = typer.Option("auto", "--backend", help="auto (fused if the C kernels compile, else "
                                    "torch), fused (C kernels) or torch (vmap over the seeds); pin it for "
                                    "weights reproducible across machines."),
    threads: int = typer.Option(0, "--threads", help="Worker threads of the fused engine (0 = one per core)."),
    resume: bool = typer.Option(False, "--resume", help="Continue the interrupted run in --out, with the "
                                "configuration and data stored in its run.json."),
    skip_bad: bool = _skip_bad_option(),
    allow_missing_states: bool = _allow_missing_option(),
    sim: bool = typer.Option(False, "--sim", help="Train on simulated Dset-2.0/1.5/1.0-like sets from the "
                             "built-in track world (the default when the published data is not found)."),
    quiet: bool = _quiet_option(),
) -> None:
    """Train a network from scratch (several seeds at once) and write a run directory."""
    from tinydrive.data import combine
    from tinydrive.car.generate import default_training_sets
    from tinydrive.progress import task_progress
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
        if backend.value != "auto":
            config.backend = backend.value
        allow_missing_states = allow_missing_states or config.allow_missing_states
        if not data:
            data = [Path(s["path"]) for s in stored["data"]["sources"]]
    else:
        config = TrainConfig(
            model=model.value if model else "vnn4",
            seeds=_parse_seeds(seeds or "0,1,2"),
            schedule=preset(schedule.value if schedule else "fast", epochs=epochs, lr=lr, batch_size=batch_size),
            augment=AugmentConfig(enabled=not no_augment),
            backend=backend.value,
            threads=threads,
            init=init.value if init else "revive",
            allow_missing_states=allow_missing_states,
        )
    if data:
        paths = list(data)
    else:
        with task_progress(not quiet, "simulating") as update:
            paths = default_training_sets(sim=sim, progress=update)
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
        "training sources that have the split; for a quantized run, its calibration data)."),
    split: str = typer.Option("test", "--split", help="Which split to evaluate."),
    dedupe: bool = typer.Option(False, "--dedupe", help="Drop rows that also occur in the run's training data."),
    skip_bad: bool = _skip_bad_option(),
    allow_missing_states: bool = _allow_missing_option(),
    as_json: bool = _json_option(),
) -> None:
    """Accuracy per dataset and state, and the confusion matrix, over the run's seeds."""
    from tinydrive.quant.store import load_any_run
    from tinydrive.train.evaluate import evaluate_run, render_eval

    run = load_any_run(run_dir)
    paths = list(data) if data else run.default_data(split)
    report = evaluate_run(run, _load(paths, skip_bad, allow_missing_states), split=split, dedupe=dedupe)
    if as_json:
        _print_json(report)
    else:
        _out(render_eval(report))


# --------------------------------------------------------------------------
# sim


def _world_config(circuit: str, light: Optional[str], frame_ms: Optional[float] = None, steady: bool = False,
                  **changes):
    """The world of a sim or expert command; ``light`` None keeps the default light (``steady``: nominal)."""
    from dataclasses import replace

    from tinydrive.sim.camera import SceneRanges
    from tinydrive.sim.track import circuit_by_name
    from tinydrive.sim.vehicle import VehicleConfig
    from tinydrive.sim.world import WorldConfig

    circuit_by_name(circuit)  # validate early, with the file's own error
    scene = SceneRanges.nominal() if steady and not light else SceneRanges()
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
    exposure_ms: float = typer.Option(1.0, "--exposure-ms", help="Cam-VNN's fixed exposure for the set, in ms."),
    per_class: int = typer.Option(1000, "--per-class", help="Training frames per state."),
    test_per_class: int = typer.Option(300, "--test-per-class", help="Test frames per state (0: no test split)."),
    seed: int = _seed_option("the set"),
    circuit: str = _circuit_option(),
    light: Optional[str] = _light_option("85,125"),
    cars: int = typer.Option(64, "--cars", help="Cars (recording sessions) per split."),
    stride: int = typer.Option(4, "--stride", help="Keep every n-th frame of a car."),
    label: Label = typer.Option("truth", "--label", help="State folders from the map (truth) or the expert."),
    raw: bool = typer.Option(False, "--raw", help="Store raw sensor values, not through the published lookup "
                             "table."),
    quiet: bool = _quiet_option(),
) -> None:
    """Write a dataset from the world in the published layout, with a manifest."""
    from tinydrive.car.generate import GenerateConfig, generate
    from tinydrive.progress import task_progress

    config = GenerateConfig(exposure_ms=exposure_ms, per_class=per_class, test_per_class=test_per_class,
                            seed=seed, cars=cars, stride=stride, label=label.value, published_lut=not raw,
                            world=_world_config(circuit, light))
    start = time.perf_counter()
    with task_progress(not quiet, "collecting") as update:
        summary = generate(config, out, progress=update)
    agreement = ", ".join(f"{k} {100 * v:.1f} %" for k, v in summary["expert_agreement"].items())
    dropped = "; ".join(f"{split} " + ", ".join(f"{sum(states.values())} {reason}" for reason, states in why.items())
                        for split, why in summary["dropped"].items() if split != "why")
    _err(f"wrote {summary['files']} files to {out} in {time.perf_counter() - start:.1f} s "
         f"(expert agrees with the map on {agreement}; frames dropped, not counted in the quotas: {dropped}; "
         f"see generate.json)")
    _out(str(out))


@sim_app.command("show")
def sim_show(
    out: Optional[Path] = typer.Option(None, "--out", "-o", help="Write the picture here instead of opening a "
                                       "window (.png, .pdf, .svg, ...; .png is added to a name without a suffix)."),
    frames: int = typer.Option(3000, "--frames", help="Frames to drive (5 ms each)."),
    seed: int = _seed_option("the drive"),
    circuit: str = _circuit_option(),
    exposure_ms: float = typer.Option(1.0, "--exposure-ms", help="Cam-VNN's fixed exposure, in ms."),
    light: Optional[str] = _light_option("85,125"),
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
    as_json: bool = _json_option(),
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
    skip_bad: bool = _skip_bad_option(),
    as_json: bool = _json_option(),
) -> None:
    """The expert (CVA) on recorded sets: one stream per state in file-number order, accuracy per state."""
    from tinydrive.data.published import DEFAULT_TRAIN_SETS, published_set
    from tinydrive.expert.cva import CVAConfig
    from tinydrive.expert.evaluate import published_accuracy
    from tinydrive.states import STATES

    paths = list(data) if data else [published_set(name) for name in DEFAULT_TRAIN_SETS]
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
    exposure_ms: str = typer.Option("auto", "--exposure-ms", help="Cam-CVA's exposure: auto (its PID "
                                    "controller) or a fixed number of ms."),
    cars: int = typer.Option(32, "--cars", help="Cars driven at once (one session each)."),
    frames: int = typer.Option(3000, "--frames", help="Frames per car (5 ms each)."),
    seed: int = _seed_option("the drive"),
    circuit: str = _circuit_option(),
    light: Optional[str] = _light_option("nominal 100, steady"),
    as_json: bool = _json_option(),
) -> None:
    """The expert driving the simulated track: its accuracy against the map, on the stream."""
    from tinydrive.car.drive import DriveConfig
    from tinydrive.car.stream import fixed_exposure, stream_accuracy

    world = _world_config(circuit, light, steady=True)
    drive = DriveConfig()
    if exposure_ms != "auto":
        try:
            fixed_ms = float(exposure_ms)
        except ValueError:
            raise ConfigError(f"--exposure-ms {exposure_ms!r}: expected auto or a number of ms") from None
        world, drive = fixed_exposure(fixed_ms, drive, world)
    score = stream_accuracy(world, drive, cars=cars, frames=frames, seed=seed)
    if as_json:
        _print_json({"exposure_ms": exposure_ms, "light": light, **score.to_json()})
        return
    typer.echo(f"expert on {score.frames:,} frames ({cars} cars x {frames}), exposure {exposure_ms}: "
               f"{100 * score.accuracy:.2f} %")
    for state, recall in score.per_state().items():
        typer.echo(f"  {state:<16} {'-' if recall is None else f'{100 * recall:.2f} %'}")


# --------------------------------------------------------------------------
# loop


def _parse_models(text: str) -> tuple[str, ...]:
    names = tuple(n.strip().lower() for n in text.split(",") if n.strip())
    unknown = [n for n in names if n not in MODEL_NAMES]
    if unknown or not names:
        raise ConfigError(f"--models {text!r}: expected comma-separated names of {', '.join(MODEL_NAMES)}")
    return names


@loop_app.callback(invoke_without_command=True)
def loop_run(
    ctx: typer.Context,
    out: Optional[Path] = typer.Option(None, "--out", "-o", help="The loop's run directory (new)."),
    resume: Optional[Path] = typer.Option(None, "--resume", help="Continue the loop run in this directory, with "
                                          "the configuration it was started with."),
    models: str = typer.Option(",".join(MODEL_NAMES), "--models", help="Networks trained and evaluated at every "
                               "point (comma-separated)."),
    deploy: Model = typer.Option("vnn4", "--deploy", help="The network whose int8 model drives the collection."),
    seeds: str = typer.Option("0,1,2", "--seeds", help="Comma-separated seeds, one student each."),
    no_augment: bool = typer.Option(False, "--no-augment", help="Train every student on the lines as recorded."),
    epochs: Optional[int] = typer.Option(None, "--epochs", help="Override the training schedule's epochs."),
    cars: int = typer.Option(64, "--cars", help="Fleet size while collecting."),
    rule: Rule = typer.Option("disagreement", "--rule", help="Which frames to keep."),
    driver: Driver = typer.Option("expert", "--driver", help="Who drives the collection: the expert (the paper), "
                                  "the deployed student, or a DAgger mix (expert share --dagger-beta ** k at the "
                                  "k-th collection; the expert takes over near the track edge)."),
    dagger_beta: float = typer.Option(0.5, "--dagger-beta", help="DAgger's share of expert actions at the first "
                                      "collection (decays as its powers)."),
    rehearsal: int = typer.Option(0, "--rehearsal", help="Keep a class-balanced buffer of N simulated Dset-2.0/1.5 "
                                  "training samples in every retraining after a collection (0: none)."),
    max_visits_per_sample: Optional[int] = typer.Option(None, "--max-visits-per-sample", help="A collection stops "
                                                        "(before its next session) once its rate so far says it "
                                                        "needs more frames visited than this per sample it wants "
                                                        f"(default {MAX_VISITS_PER_SAMPLE}; "
                                                        "with --resume: raise it to continue a stopped collection)."),
    schedule: Optional[Path] = typer.Option(None, "--schedule", help="A loop schedule (.yaml/.json) replacing the "
                                            "default scenario."),
    data: Optional[list[Path]] = typer.Option(None, "--data", "-d", help="Published sets whose test splits are "
                                              "also evaluated at every point; repeat for several."),
    seed: int = _seed_option("the loop"),
    quiet: bool = _quiet_option(),
) -> None:
    """Run the closed imitation loop (the paper's Fig. 3A) into a run directory."""
    if ctx.invoked_subcommand is not None:
        return
    from dataclasses import replace

    from tinydrive.loop.imitation import ImitationLoop, LoopConfig, read_manifest
    from tinydrive.loop.schedule import LoopSchedule, load_schedule, schedule_from_json
    from tinydrive.storage import check_output_path

    if (out is None) == (resume is None):
        raise typer.BadParameter("give --out RUN for a new loop or --resume RUN to continue one")
    folder = check_output_path(out or resume)
    if resume is not None:
        manifest = read_manifest(folder)
        config = LoopConfig(**{k: tuple(v) if isinstance(v, list) else v for k, v in manifest["config"].items()})
        if max_visits_per_sample is not None:
            config = replace(config, max_visits_per_sample=max_visits_per_sample)
        plan = schedule_from_json(manifest["schedule"], str(folder / "loop.json"))
        paths = [Path(p) for p in manifest.get("data", [])]
    else:
        config = LoopConfig(models=_parse_models(models), deployed=deploy.value, seeds=_parse_seeds(seeds),
                            augment=not no_augment, epochs=epochs, cars=cars, rule=rule.value, driver=driver.value,
                            dagger_beta=dagger_beta, rehearsal=rehearsal, seed=seed,
                            **({} if max_visits_per_sample is None else
                               {"max_visits_per_sample": max_visits_per_sample}))
        plan = load_schedule(schedule) if schedule else LoopSchedule()
        paths = list(data or [])
    start = time.perf_counter()
    ImitationLoop(folder, config, plan, resume=resume is not None, data=paths, progress=not quiet,
                  on_stage=_err).run()
    _err(f"loop done in {time.perf_counter() - start:.0f} s: {folder}")
    _out(str(folder))


@loop_app.command("report")
def loop_report(
    run_dir: Path = typer.Argument(..., metavar="RUN", help="A loop run directory."),
    compare: Optional[list[Path]] = typer.Option(None, "--compare", help="Another loop run (for example with "
                                                 "--rehearsal) drawn beside this one in Fig. 3B; repeatable."),
    as_json: bool = _json_option(),
) -> None:
    """Fig. 3A and 3B (PNG) and report.md in RUN, or the figures' data as JSON."""
    from tinydrive.loop.imitation import read_manifest, report

    manifest = read_manifest(run_dir)
    if as_json:
        _print_json(report(manifest))
        return
    from tinydrive.report.loop import write_loop_report

    others = [read_manifest(p) for p in compare or []]
    for path in write_loop_report(run_dir, manifest, others):
        _out(str(path))


@loop_app.command("replay")
def loop_replay(
    data: Path = typer.Option(..., "--data", "-d", help="The folder holding the published sets (Dset-2.0, "
                              "Dset-2.0+I1..I3, Dset-1.5, Dset-1.0; folders or .tar.gz)."),
    out: Path = typer.Option(..., "--out", "-o", help="The replay's run directory (new, or a replay to continue)."),
    models: str = typer.Option(",".join(MODEL_NAMES), "--models", help="Networks trained on every set "
                               "(comma-separated)."),
    seeds: str = typer.Option("0,1,2", "--seeds", help="Comma-separated seeds, one student each."),
    no_augment: bool = typer.Option(False, "--no-augment", help="Train every student on the lines as recorded."),
    epochs: Optional[int] = typer.Option(None, "--epochs", help="Override the training schedule's epochs."),
    base: ReplayBase = typer.Option("Dset-2.0", "--base", help="Dset-2.0: train on the published sets as they are; "
                                    "Dset-1.0: merge each phase's collected rows into Dset-1.0 (the paper's text)."),
    as_json: bool = _json_option(),
    quiet: bool = _quiet_option(),
) -> None:
    """Replay the loop on the published recordings: train on Dset-2.0, +I1, +I2, +I3; test on 2.0 / 1.5 / 1.0.

    Every test is reported on all its rows and deduplicated (rows seen in that training set dropped).
    """
    from tinydrive.loop.replay import ReplayConfig, replay, replay_table
    from tinydrive.storage import check_output_path

    config = ReplayConfig(models=_parse_models(models), seeds=_parse_seeds(seeds), augment=not no_augment,
                          epochs=epochs, base=base.value)
    manifest = replay(data, check_output_path(out), config, progress=not quiet, on_stage=None if quiet else _err)
    if as_json:
        _print_json(manifest)
    else:
        _out(replay_table(manifest))


@loop_app.command("wheel")
def loop_wheel(
    run_dir: Path = typer.Argument(..., metavar="RUN", help="A loop run directory."),
    point: Optional[str] = typer.Option(None, "--point", help="Whose student drives (default: the last point)."),
    laps: int = typer.Option(10, "--laps", help="Laps per car."),
    cars: int = typer.Option(16, "--cars", help="Cars in the fleet (each its own session)."),
    seed: int = _seed_option("the test drive"),
    environment: str = typer.Option("deployment", "--environment", help="Where to drive: deployment, initial, or "
                                    "a collection point's name (its environment)."),
    as_json: bool = _json_option(),
    quiet: bool = _quiet_option(),
) -> None:
    """The student at the wheel: its int8 states drive the deployment circuit; off-track frames and lap times
    against the expert's, written to RUN/wheel.json."""
    from tinydrive.loop.wheel import WheelConfig, wheel_test, render_wheel

    result = wheel_test(run_dir, point, WheelConfig(laps=laps, cars=cars, seed=seed, environment=environment), progress=not quiet)
    if as_json:
        _print_json(result)
    else:
        _out(render_wheel(result))


@loop_app.command("export")
def loop_export(
    run_dir: Path = typer.Argument(..., metavar="RUN", help="A loop run directory."),
    out: Path = typer.Option(..., "--out", "-o", help="Output folder (new): the set in the published layout."),
    phase: Optional[str] = typer.Option(None, "--phase", help="Samples collected up to and including this point "
                                        "(default: all)."),
) -> None:
    """Write the samples collected up to a point in the published layout (a training split, expert labels)."""
    from tinydrive.data.writer import write_dataset
    from tinydrive.loop.imitation import SAMPLES, read_manifest
    from tinydrive.loop.schedule import schedule_from_json
    from tinydrive.loop.store import SampleStore
    from tinydrive.storage import require_new_output, staged_directory

    manifest = read_manifest(run_dir)
    # the schedule's points, not only those the manifest has reached: a collection under way is exported too
    names = [p.name for p in schedule_from_json(manifest["schedule"], str(Path(run_dir) / "loop.json")).points]
    if phase is not None and phase not in names:
        raise ConfigError(f"--phase {phase!r}: expected one of the run's points ({', '.join(names)})")
    upto = names if phase is None else names[:names.index(phase) + 1]
    require_new_output(out)
    with SampleStore(Path(run_dir) / SAMPLES, readonly=True) as store:
        store.check()
        counts = store.counts()
        dataset = store.dataset(upto, name=out.name)
        with staged_directory(out) as partial:
            write_dataset(dataset, partial)
    status = {p.get("name"): p.get("status") for p in manifest["points"]}
    parts = [f"{counts.get(n, 0)} of {n}" + ("" if status.get(n) == "complete" or not counts.get(n)
                                             else " (collection not finished)") for n in upto if counts.get(n)]
    _err(f"wrote {len(dataset.split('training'))} samples ({', '.join(parts) or 'none collected yet'}) to {out}")
    _out(str(out))


# --------------------------------------------------------------------------
# quantize, export


def _run_job(job, name: str) -> None:
    """Run a staged job (demo, reproduce), then say where its report is."""
    start = time.perf_counter()
    job.run()
    _err(f"{name} done in {time.perf_counter() - start:.0f} s: {job.out / 'report.html'}")
    _out(str(job.out / "report.html"))


@app.command("demo")
def demo_command(
    out: Path = typer.Option(Path("runs/demo"), "--out", "-o", help="The run directory (default runs/demo); a "
                             "rerun into it continues where it stopped and skips what is done."),
    resume: bool = typer.Option(False, "--resume", help="Continue the demo run in --out (an error if there is none)."),
    full: bool = typer.Option(False, "--full", help="The paper's protocol: all five networks, seeds 0, 1, 2."),
    schedule: SchedulePreset = typer.Option("fast", "--schedule", help="fast (default) or paper (1000 epochs)."),
    epochs: Optional[int] = typer.Option(None, "--epochs", help="Override the schedule's epochs."),
    quiet: bool = _quiet_option(),
) -> None:
    """The main job on the built-in track world: sets, the closed loop, int8, C and firmware, the targets, a report."""
    from tinydrive.jobs.pipeline import DEMO_JSON, Demo, DemoConfig, estimate_seconds, read_demo
    from tinydrive.storage import check_output_path

    folder = check_output_path(out)
    if resume:
        read_demo(folder)
    config = DemoConfig(full=full, schedule=schedule.value, epochs=epochs)
    if (full or schedule.value == "paper") and not (folder / DEMO_JSON).is_file():
        _err(f"this configuration takes about {estimate_seconds(config) / 60:.0f} minutes on a 2-core machine")
    _run_job(Demo(folder, config, progress=not quiet, say=_err), "demo")


@app.command("reproduce")
def reproduce_command(
    data: Path = typer.Option(..., "--data", "-d", help="The folder holding the published sets (Dset-2.0, "
                              "Dset-2.0+I1..I3, Dset-1.5, Dset-1.0; folders or .tar.gz)."),
    out: Path = typer.Option(Path("runs/reproduce"), "--out", "-o", help="The run directory (default "
                             "runs/reproduce); a rerun into it continues and skips what is done."),
    seeds: str = typer.Option("0,1,2", "--seeds", help="Comma-separated seeds of every training."),
    models: str = typer.Option(",".join(MODEL_NAMES), "--models", help="Networks (comma-separated)."),
    quiet: bool = _quiet_option(),
) -> None:
    """The paper's tables and figures on the published recordings, each beside the paper's, into one report."""
    from tinydrive.jobs.pipeline import Reproduce, ReproduceConfig
    from tinydrive.storage import check_output_path

    folder = check_output_path(out)
    _run_job(Reproduce(folder, ReproduceConfig(data=str(data), seeds=_parse_seeds(seeds),
                                               models=_parse_models(models)), progress=not quiet, say=_err),
             "reproduce")


@app.command("sweep")
def sweep_command(
    data: Path = typer.Option(..., "--data", "-d", help="The folder holding the published sets (the same path on "
                              "every node of a cluster)."),
    out: Path = typer.Option(..., "--out", "-o", help="The sweep's directory (new, or a sweep to continue with "
                             "the same --epochs, augmentation and --tests; another configuration is refused)."),
    models: str = typer.Option(",".join(MODEL_NAMES), "--models", help="Networks (comma-separated)."),
    seeds: str = typer.Option("0,1,2", "--seeds", help="Comma-separated seeds, one task each."),
    point: Optional[list[str]] = typer.Option(None, "--point", help="A training set: published set names joined "
                                              "by commas (combined); repeat (default: Dset-2.0, Dset-2.0+I1, "
                                              "Dset-2.0+I2, Dset-2.0+I3, one point each)."),
    tests: str = typer.Option("Dset-2.0,Dset-1.5,Dset-1.0", "--tests", help="Published sets whose test splits "
                              "every task evaluates."),
    epochs: Optional[int] = typer.Option(None, "--epochs", help="Override the fast schedule's epochs."),
    no_augment: bool = typer.Option(False, "--no-augment", help="Train on the lines as recorded."),
    ray: Optional[str] = typer.Option(None, "--ray", help="Run on Ray: 'local' (start an instance here), 'auto' "
                                      "(this machine's cluster) or a cluster address HOST:PORT; needs "
                                      "tinydrive[ray]. Default: local processes."),
    workers: int = typer.Option(1, "--workers", help="Local processes (without --ray)."),
    as_json: bool = _json_option(),
) -> None:
    """Train and evaluate networks x seeds x training sets as pure tasks, locally or on a Ray cluster."""
    from tinydrive.loop.replay import REPLAY_TRAIN_SETS
    from tinydrive.storage import check_output_path
    from tinydrive.jobs.sweep import executor_for, make_tasks, run_sweep

    points = [tuple(n.strip() for n in p.split(",") if n.strip()) for p in point] if point else \
        [(n,) for n in REPLAY_TRAIN_SETS]
    tasks = make_tasks(data, _parse_models(models), _parse_seeds(seeds), points,
                       tuple(t.strip() for t in tests.split(",") if t.strip()), epochs, not no_augment)
    folder = check_output_path(out)
    executor = executor_for(ray, workers)
    start = time.perf_counter()
    try:
        manifest = run_sweep(tasks, executor, folder, on_result=None if as_json else lambda r: _err(
            f"{r['name']}: {', '.join(f'{k} {100 * v:.1f} %' for k, v in r['accuracy'].items())} "
            f"({r['seconds']:.0f} s on {r['worker']})"))
    finally:
        if hasattr(executor, "shutdown"):
            executor.shutdown()
    if as_json:
        _print_json(manifest)
        return
    _out(f"{len(manifest['results'])} tasks in {folder} ({executor.name}, {time.perf_counter() - start:.0f} s)")


@app.command("quantize")
def quantize_command(
    run_dir: Path = typer.Argument(..., metavar="RUN", help="A run directory written by `tinydrive train`."),
    data: list[Path] = typer.Option(..., "--data", "-d", help="Dataset(s) whose TRAINING split calibrates the "
                                    "activation ranges (never a test split); repeat for several."),
    scheme: Scheme = typer.Option("tflite", "--scheme", help="tflite (per-channel int8, Q31 multipliers) or pow2 "
                                  "(power-of-two Qm.n, shifts)."),
    out: Path = typer.Option(..., "--out", "-o", help="Output directory for the int8 models (must be new)."),
    calibration: Calibration = typer.Option("minmax", "--calibration", help="How ranges are taken: minmax or "
                                            "percentile."),
    percentile: float = typer.Option(99.99, "--percentile", help="With --calibration percentile."),
    skip_bad: bool = _skip_bad_option(),
    allow_missing_states: bool = _allow_missing_option(),
) -> None:
    """Post-training int8 quantization of every seed of a run (into a new --out)."""
    from tinydrive.data import combine
    from tinydrive.quant.quantize import QuantConfig
    from tinydrive.quant.store import quantize_run
    from tinydrive.storage import require_new_output
    from tinydrive.train import load_run

    config = QuantConfig(scheme=scheme.value, calibration=calibration.value, percentile=percentile)
    require_new_output(out)
    run = load_run(run_dir)
    loaded = _load(list(data), skip_bad, allow_missing_states)
    dataset = combine([d for _, d in loaded], name="+".join(d.name for _, d in loaded) if len(loaded) > 1 else None)
    meta = quantize_run(run, dataset, config, out)
    _err(f"quantized {meta['model']} seeds {meta['seeds']} ({meta['scheme']}, {meta['calibration']['method']} on "
         f"{meta['calibration']['rows']} training rows) -> {out}; weights and tables {meta['weight_bytes']} bytes")
    _out(str(out))


@app.command("export")
def export_command(
    quantized: Path = _quantized_argument(),
    fmt: ExportFormat = typer.Option("c", "--format", help="c (a C99 module), tflite (int8 flatbuffer, tflite "
                                     "scheme), onnx (the float model the int8 one came from) or onnx-qdq (the "
                                     "int8 model as QuantizeLinear/DequantizeLinear ONNX, tflite scheme)."),
    out: Path = typer.Option(..., "--out", "-o", help="Output directory."),
    seed: Optional[int] = _model_seed_option(),
    as_json: bool = _json_option(),
) -> None:
    """Export an int8 model for deployment; reports flash and RAM."""
    from tinydrive.deploy.export import export_model
    from tinydrive.storage import check_output_path, claim_folder

    check_output_path(out)
    chosen, model = _pick_seed(quantized, seed)
    with claim_folder(out):
        exported = export_model(model, fmt, out, where=quantized)
    if as_json:
        _print_json({**exported.info, "seed": chosen})
        return
    _out("\n".join(str(path) for path in exported.files))
    if exported.summary:
        _err(exported.summary)


# --------------------------------------------------------------------------
# targets


def _pick_seed(quantized: Path, seed: Optional[int]):
    from tinydrive.errors import ModelError
    from tinydrive.quant.store import load_quantized

    models = load_quantized(quantized)
    chosen = seed if seed is not None else sorted(models)[0]
    if chosen not in models:
        raise ModelError(f"{printable(str(quantized))}: no seed {chosen}; it has seeds {sorted(models)}")
    return chosen, models[chosen]


@targets_app.command("build")
def targets_build(
    quantized: Path = _quantized_argument(),
    out: Path = typer.Option(..., "--out", "-o", help="Output directory (new): fw.elf and its sources."),
    backend: TargetBackend = _backend_option(),
    opt: str = _opt_option(),
    cmsis_nn: Optional[Path] = _cmsis_nn_option(),
    seed: Optional[int] = _model_seed_option(),
) -> None:
    """Cross-compile an int8 model into Cortex-M4 firmware for QEMU's mps2-an386 board."""
    from tinydrive.storage import require_new_output, staged_directory
    from tinydrive.targets import FirmwareConfig, build_firmware

    config = FirmwareConfig(backend=backend.value, opt=opt, cmsis_nn=str(cmsis_nn) if cmsis_nn else None)
    require_new_output(out)
    _, model = _pick_seed(quantized, seed)
    with staged_directory(out) as partial:  # a failed build (no cross compiler, ...) leaves nothing at --out
        firmware = build_firmware(model, partial, config)
    _out(str(out / firmware.elf.relative_to(partial)))


@targets_app.command("run")
def targets_run(
    quantized: Path = _quantized_argument(),
    data: Path = typer.Option(..., "--data", "-d", help="A dataset whose test split the firmware runs."),
    backend: TargetBackend = _backend_option(),
    opt: str = _opt_option(),
    cmsis_nn: Optional[Path] = _cmsis_nn_option(),
    seed: Optional[int] = _model_seed_option(),
    as_json: bool = _json_option(),
) -> None:
    """Build the firmware, boot it in QEMU on the test split of DATA, and compare every logit with the host's.

    The report is printed either way; logits that differ from the host engine's on any line are a
    failure (exit 1, one line on stderr saying how many lines differ).
    """
    import tempfile

    import numpy as np

    from tinydrive.data import load_dataset
    from tinydrive.errors import TargetError
    from tinydrive.quant.engine import run as run_engine
    from tinydrive.targets import FirmwareConfig, build_firmware
    from tinydrive.targets.memory import BOARDS, firmware_memory
    from tinydrive.targets.qemu import run_firmware

    config = FirmwareConfig(backend=backend.value, opt=opt, cmsis_nn=str(cmsis_nn) if cmsis_nn else None)
    chosen, model = _pick_seed(quantized, seed)
    test = load_dataset(data).split("test")
    with tempfile.TemporaryDirectory(prefix="tinydrive-fw-") as tmp:
        firmware = build_firmware(model, tmp, config)
        result = run_firmware(firmware, test.lines)
        memory = firmware_memory(firmware, result.stack_bytes)
    logits = result.logits
    host = run_engine(model, test.lines)
    report = {"model": model.model, "scheme": model.scheme, "seed": chosen, "backend": config.backend,
              "opt": config.opt, "n": len(test), "accuracy": float((logits.argmax(axis=1) == test.states).mean()),
              "equal_to_host": bool(np.array_equal(logits, host)),
              "lines_differing": int((logits != host).any(axis=1).sum()),
              "rom_bytes": memory.rom_bytes, "ram_bytes": memory.ram_bytes, "stack_bytes": memory.stack_bytes,
              "fits": {board: memory.fits(board) for board in BOARDS}}
    if as_json:
        _print_json(report)
    else:
        _out(f"{model.model} int8 ({model.scheme}) on QEMU {config.backend} {config.opt}: {report['n']} lines, "
             f"accuracy {100 * report['accuracy']:.2f} %, logits equal to the host engine's: "
             f"{report['equal_to_host']}; ROM {memory.rom_bytes} B, RAM {memory.ram_bytes} B (stack "
             f"{memory.stack_bytes} B); fits " + ", ".join(f"{board} {'yes' if ok else 'NO'}"
                                                           for board, ok in report["fits"].items()))
    if not report["equal_to_host"]:
        raise TargetError(f"{printable(str(quantized))}: the {config.backend} firmware's logits differ from the host "
                          f"engine's on {report['lines_differing']} of {report['n']} lines (seed {chosen}): the "
                          "firmware does not compute this model")


def _estimate_rows(models, mcus, backends, data, layers, cmsis_nn, quiet, label, require_fit=False):
    from tinydrive.targets.estimate import estimate_lines, estimate_shown

    lines, _source = estimate_lines(data)
    return estimate_shown(models, not quiet, label, mcus=mcus, backends=backends, lines=lines, layers=layers,
                          cmsis_nn=str(cmsis_nn) if cmsis_nn else None, require_fit=require_fit)


def _fmt(value, spec: str) -> str:
    return "-" if value is None else format(value, spec)


@targets_app.command("estimate")
def targets_estimate(
    quantized: Path = _quantized_argument(),
    mcu: Optional[list[str]] = typer.Option(None, "--mcu", help="stm32l476, k64f or gap8; repeat (default: all)."),
    backend: Optional[list[str]] = typer.Option(None, "--backend", help="tinydrive, cmsis-nn, reference, x-cube-ai, "
                                                "pulp-nn or pulp-nn-1core; repeat (default: each MCU's all)."),
    layers: bool = typer.Option(False, "--layers", help="Per-layer rows too (cycles, MAC/cycle per stage)."),
    data: Optional[Path] = typer.Option(None, "--data", "-d", help="Dataset whose first test lines the firmware "
                                        "runs (default: the published Dset-1.0, else seeded random lines)."),
    cmsis_nn: Optional[Path] = _cmsis_nn_option(),
    seed: Optional[int] = _model_seed_option(),
    quiet: bool = _quiet_option(),
    as_json: bool = _json_option(),
) -> None:
    """Latency, cycles, MAC/cycle, energy, ROM and RAM of an int8 model on each MCU and backend."""
    from tinydrive.targets.constants import MCUS, check_backend, check_mcu

    mcus = tuple(check_mcu(m) for m in mcu) if mcu else MCUS
    backends = tuple(check_backend(b) for b in backend) if backend else None
    _chosen, model = _pick_seed(quantized, seed)
    rows = _estimate_rows([model], mcus, backends, data, layers, cmsis_nn, quiet or as_json, "estimating",
                          require_fit=bool(mcu))
    if as_json:
        _print_json(rows)
        return
    _out(f"{model.model} int8 ({model.scheme}); cycles include the flash wait states; measured = firmware run in "
         "unicorn, else modelled (see `tinydrive targets constants`)")
    _out(f"{'mcu':10s} {'backend':14s} {'how':9s} {'cycles':>10s} {'ms':>8s} {'uJ':>8s} {'MAC/cyc':>8s} "
         f"{'ROM B':>8s} {'RAM B':>8s}")
    for row in rows:
        if "stage" in row:
            _out(f"{'':10s}   {row['stage']:10s} {row['kind']:14s} core {row['core_cycles']:>9d} wait "
                 f"{row['wait_cycles']:>7d} MACs {row['macs']:>7d} MAC/cycle {row['macs_per_cycle']:.3f}")
            continue
        _out(f"{row['mcu']:10s} {row['backend']:14s} {'measured' if row['measured'] else 'modelled':9s} "
             f"{row['cycles']:>10d} {row['latency_ms']:>8.3f} {row['energy_uj']:>8.2f} {row['macs_per_cycle']:>8.3f} "
             f"{_fmt(row['rom_bytes'], '>8d')} {_fmt(row['ram_bytes'], '>8d')}")


@targets_app.command("constants")
def targets_constants(
    cmsis_nn: Optional[Path] = _cmsis_nn_option(),
    as_json: bool = _json_option(),
) -> None:
    """Every constant of the latency and energy models with its kind and source (calibrated ones measured now)."""
    from tinydrive.targets.constants import constants
    from tinydrive.targets.estimate import calibrate

    table = constants() + list(calibrate(str(cmsis_nn) if cmsis_nn else None).values())
    if as_json:
        _print_json([c.to_json() for c in table])
        return
    for c in table:
        _out(f"{c.name:38s} {c.value:>14.6g} {c.unit:18s} {c.kind:10s} {c.source}")


@targets_app.command("check-paper")
def targets_check_paper(
    cmsis_nn: Optional[Path] = _cmsis_nn_option(),
    quiet: bool = _quiet_option(),
    as_json: bool = _json_option(),
) -> None:
    """Every deployment figure the paper states, ours beside it (ours / paper; calibration figures apart)."""
    from tinydrive.targets.cva_c import cva_k64f_ms
    from tinydrive.targets.estimate import estimate_shown
    from tinydrive.targets.paper import TOLERANCE, check_paper, reference_models

    rows = estimate_shown(reference_models(), not (quiet or as_json), "measuring",
                          cmsis_nn=str(cmsis_nn) if cmsis_nn else None)
    result = check_paper(rows, cva_ms=cva_k64f_ms())
    if as_json:
        _print_json([r.to_json() for r in result])
        return
    _out(f"{'figure':62s} {'paper':>8s} {'ours':>9s} {'ours/paper':>10s}  verdict")
    for r in result:
        verdict = "calibration (not a check)" if r.calibration else (
            ("ok" if r.within else "OUTSIDE") + (" (bound)" if r.bound == "upper" else f" (+-{TOLERANCE:.0%})"))
        _out(f"{r.figure:62s} {r.paper:>8.2f} {r.ours:>9.3f} {r.ratio:>10.2f}  {verdict}  [{r.unit}; {r.how}]")


@targets_app.command("pareto")
def targets_pareto(
    runs: list[Path] = typer.Argument(..., metavar="RUN_OR_Q...", help="Quantized runs (or .int8.safetensors), or "
                                      "float runs (quantized here, tflite scheme, on the training split of --data)."),
    out: Path = typer.Option(..., "--out", "-o", help="Output directory: pareto.png and pareto.csv."),
    data: Optional[Path] = typer.Option(None, "--data", "-d", help="Dset-1.0 (its test split gives the accuracy; "
                                        "default: the published one)."),
    cmsis_nn: Optional[Path] = _cmsis_nn_option(),
    quiet: bool = _quiet_option(),
) -> None:
    """The paper's Fig. 4: accuracy vs latency per target and backend, balloon area = energy; the Pareto front."""
    from tinydrive.data import load_dataset
    from tinydrive.paths import data_dir
    from tinydrive.quant import QuantConfig, quantize
    from tinydrive.quant.engine import predict
    from tinydrive.quant.store import is_quantized_run, load_quantized
    from tinydrive.targets.constants import MCUS
    from tinydrive.targets.pareto import pareto_points, write_pareto

    dset = load_dataset(data if data is not None else data_dir() / "Dset-1.0.tar.gz")
    test = dset.split("test")
    models = []
    for run in runs:
        if is_quantized_run(run) or str(run).endswith(".safetensors"):
            found = load_quantized(run)
            models.append(found[sorted(found)[0]])
        else:
            from tinydrive.train import load_run

            nets = load_run(run).load_models()
            models.append(quantize(nets[sorted(nets)[0]], dset.split("training").lines, QuantConfig(scheme="tflite")))
    accuracies = {(m.model, m.scheme): float((predict(m, test.lines) == test.states).mean()) for m in models}
    rows = _estimate_rows(models, MCUS, None, data, False, cmsis_nn, quiet, "estimating")
    points = pareto_points(rows, accuracies)
    csv_path, png_path = write_pareto(points, out)
    front = [p for p in points if p["on_front"]]
    _out(f"{len(points)} points ({len(models)} models x target/backend pairs); the Pareto front: "
         + ", ".join(f"{p['model']} {p['scheme']} {p['mcu']} {p['backend']} ({p['latency_ms']:.3f} ms, "
                     f"{100 * p['accuracy']:.1f} %)" for p in front))
    _out(f"wrote {png_path} and {csv_path}")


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
    if code == 130:  # typer turns Ctrl-C (SIGINT) into an exit code of 130, silently
        _err("interrupted")
    if isinstance(code, int) and code:
        sys.exit(code)


if __name__ == "__main__":
    main()
