"""``tinydrive demo``, ``reproduce``, ``sweep``: the staged jobs and the sweep of trainings."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Optional

import typer

from tinydrive.cli.options import (SchedulePreset, err, json_option, models_option, out, parse_models, parse_seeds,
                                   print_json, quiet_option, renamed_option, seeds_option, sets_option)


def _run_job(job, name: str) -> None:
    """Run a staged job (demo, reproduce), then say where its report is."""
    start = time.perf_counter()
    job.run()
    err(f"{name} done in {time.perf_counter() - start:.0f} s: {job.out / 'report.html'}")
    out(str(job.out / "report.html"))


def demo_command(
    out_dir: Path = typer.Option(Path("runs/demo"), "--out", "-o", help="The run directory (default runs/demo); a "
                                 "rerun into it continues where it stopped and skips what is done."),
    resume: bool = typer.Option(False, "--resume", help="Continue the demo run in --out (an error if there is none)."),
    full: bool = typer.Option(False, "--full", help="The paper's protocol: all five networks, seeds 0, 1, 2."),
    schedule: SchedulePreset = typer.Option("fast", "--schedule", help="fast (default) or paper (1000 epochs)."),
    epochs: Optional[int] = typer.Option(None, "--epochs", help="Override the schedule's epochs."),
    check: bool = typer.Option(False, "--check", help="Only check what every stage needs (compilers, QEMU, "
                               "CMSIS-NN, disk), print it and exit: 1 if a required part is missing."),
    quiet: bool = quiet_option(),
) -> None:
    """The main job on the built-in track world: sets, the closed loop, int8, C and firmware, the targets, a report."""
    from tinydrive.jobs.pipeline import DEMO_JSON, Demo, DemoConfig, estimate_seconds, read_demo
    from tinydrive.storage import check_output_path

    folder = check_output_path(out_dir)
    if resume:
        read_demo(folder)
    config = DemoConfig(full=full, schedule=schedule.value, epochs=epochs)
    if check:
        checks = Demo(folder, config).prerequisites()
        out(checks.render())
        checks.require()
        return
    if (full or schedule.value == "paper") and not (folder / DEMO_JSON).is_file():
        err(f"this configuration takes about {estimate_seconds(config) / 60:.0f} minutes on a 2-core machine")
    _run_job(Demo(folder, config, progress=not quiet, say=err), "demo")


def reproduce_command(
    sets: Path = sets_option(),
    _data: Optional[str] = renamed_option("--data", "--sets", "the folder holding the published sets"),
    out_dir: Path = typer.Option(Path("runs/reproduce"), "--out", "-o", help="The run directory (default "
                                 "runs/reproduce); a rerun into it continues and skips what is done."),
    seeds: str = seeds_option("Comma-separated seeds of every training."),
    models: str = models_option("Networks (comma-separated)."),
    quiet: bool = quiet_option(),
) -> None:
    """The paper's tables and figures on the published recordings, each beside the paper's, into one report."""
    from tinydrive.jobs.pipeline import Reproduce, ReproduceConfig
    from tinydrive.storage import check_output_path

    config = ReproduceConfig(data=str(sets), seeds=parse_seeds(seeds), models=parse_models(models))
    _run_job(Reproduce(check_output_path(out_dir), config, progress=not quiet, say=err), "reproduce")


def sweep_command(
    sets: Path = sets_option("The folder holding the published sets (the same path on every node of a cluster)."),
    _data: Optional[str] = renamed_option("--data", "--sets", "the folder holding the published sets"),
    out_dir: Path = typer.Option(..., "--out", "-o", help="The sweep's directory (new, or a sweep to continue with "
                                 "the same --epochs, augmentation and --tests; another configuration is refused)."),
    models: str = models_option("Networks (comma-separated)."),
    seeds: str = seeds_option("Comma-separated seeds, one task each."),
    _point: Optional[str] = renamed_option("--point", "--training-set", "a training set of the sweep"),
    point: Optional[list[str]] = typer.Option(None, "--training-set", help="A training set: published set names joined "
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
    as_json: bool = json_option(),
) -> None:
    """Train and evaluate networks x seeds x training sets as pure tasks, locally or on a Ray cluster."""
    from tinydrive.jobs.sweep import make_tasks, sweep
    from tinydrive.loop.replay import REPLAY_TRAIN_SETS
    from tinydrive.storage import check_output_path

    points = [tuple(n.strip() for n in p.split(",") if n.strip()) for p in (point or REPLAY_TRAIN_SETS)]
    tasks = make_tasks(sets, parse_models(models), parse_seeds(seeds), points,
                       tuple(t.strip() for t in tests.split(",") if t.strip()), epochs, not no_augment)
    start = time.perf_counter()
    manifest, executor_name = sweep(tasks, check_output_path(out_dir), ray, workers,
                                    on_result=None if as_json else lambda r: err(_result_line(r)))
    if as_json:
        print_json(manifest)
        return
    out(f"{len(manifest['results'])} tasks in {out_dir} ({executor_name}, {time.perf_counter() - start:.0f} s)")


def _result_line(result: dict) -> str:
    accuracy = ", ".join(f"{k} {100 * v:.1f} %" for k, v in result["accuracy"].items())
    return f"{result['name']}: {accuracy} ({result['seconds']:.0f} s on {result['worker']})"


COMMANDS = {"demo": demo_command, "reproduce": reproduce_command, "sweep": sweep_command}
