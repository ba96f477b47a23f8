"""``tinydrive robustness``: a run and its training recipe across domains (another car's camera)."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from tinydrive.cli.options import err, json_option, out, print_json, quiet_option, skip_bad_option


def robustness_command(
    runs: list[Path] = typer.Argument(..., metavar="RUN...", help="Training run(s) or quantized run(s) (int8 "
                                      "models through the integer engine); several are compared."),
    data: Optional[list[Path]] = typer.Option(None, "--data", "-d", help="Labelled sets in the published layout "
                                              "(default: Dset-2.0, Dset-1.5 and Dset-1.0 from TINYDRIVE_DATA)."),
    split: str = typer.Option("test", "--split", help="test (report on the test splits) or validation (choose "
                              "settings: held-out tails of the training splits, no test row read)."),
    validation_fraction: float = typer.Option(0.2, "--validation-fraction", help="With --split validation: the "
                                              "share of every state's stream held out."),
    loso: bool = typer.Option(True, "--loso/--no-loso", help="Train the leave-one-set-out folds."),
    singles: bool = typer.Option(True, "--singles/--no-singles", help="Also train each set alone."),
    axes: Optional[str] = typer.Option(None, "--axes", help="Comma-separated shift axes (default all; "
                                       "--axes none for no shifts)."),
    sim_cars: bool = typer.Option(True, "--sim-cars/--no-sim-cars", help="Score simulated other cars (in both "
                                   "modes: simulated, never a published split)."),
    out_dir: Optional[Path] = typer.Option(None, "--out", "-o", help="Keep the folds' runs, robustness.json and "
                                           "shifts.png here (one subfolder per run when several)."),
    skip_bad: bool = skip_bad_option(),
    quiet: bool = quiet_option(),
    as_json: bool = json_option(),
) -> None:
    """Leave-one-set-out folds, synthetic camera shifts and simulated cars: one table per run."""
    from tinydrive.data import LoadConfig, load_each
    from tinydrive.data.published import default_train_sets
    from tinydrive.data.shifts import SHIFT_AXES
    from tinydrive.report.robustness import RobustnessConfig, render_robustness, robustness_of_runs
    from tinydrive.storage import check_output_path

    chosen = tuple(SHIFT_AXES) if axes is None else tuple(a.strip() for a in axes.split(",") if a.strip()
                                                           and a.strip() != "none")
    config = RobustnessConfig(split=split, validation_fraction=validation_fraction, loso=loso, singles=singles,
                              shifts=bool(chosen), axes=chosen or tuple(SHIFT_AXES), sim_cars=sim_cars)
    datasets = load_each(list(data) if data else default_train_sets(), LoadConfig(skip_bad=skip_bad))
    cars = _sim_cars(config, quiet) if sim_cars else None
    out_dir = out_dir and check_output_path(out_dir)
    reports = robustness_of_runs(runs, datasets, config, out_dir, cars, progress=not quiet)
    if as_json:
        print_json(reports if len(runs) > 1 else next(iter(reports.values())))
        return
    out("\n\n".join(render_robustness(r) for r in reports.values()))


def _sim_cars(config, quiet: bool):
    """The simulated other cars' test sets as (name, dataset), generated once and cached."""
    from tinydrive.car.generate import other_car_sets
    from tinydrive.data import load_dataset
    from tinydrive.progress import task_progress

    with task_progress(not quiet, "simulating other cars") as update:
        folders = other_car_sets(on_progress=update)
    return [(name, load_dataset(folder)) for name, folder in folders.items()]


COMMANDS = {"robustness": robustness_command}
