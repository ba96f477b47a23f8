"""``tinydrive expert``: the handcrafted expert (CVA) on recordings and on the simulated track."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from tinydrive.cli.options import (circuit_option, err, json_option, light_option, print_json, seed_option,
                                  skip_bad_option)
from tinydrive.cli.sim import world_config
from tinydrive.errors import ConfigError

NAME = "expert"
app = typer.Typer(help="The handcrafted expert (CVA): its accuracy on recordings and on the track.",
                  no_args_is_help=True)


def calibration_option():
    return typer.Option(None, "--calibration", help="A calibration file of `tinydrive expert calibrate`: the "
                        "expert's thresholds, rules and flat field (default: the built-in thresholds, the flat field "
                        "from the training split's Crossing frames).")


@app.command("eval")
def expert_eval(
    data: Optional[list[Path]] = typer.Option(None, "--data", "-d", help="Published-layout dataset(s); default: "
                                              "Dset-2.0, Dset-1.5 and Dset-1.0 from TINYDRIVE_DATA."),
    split: str = typer.Option("test", "--split", help="Split to score."),
    raw: bool = typer.Option(False, "--raw", help="The lines are raw sensor values (no published lookup table)."),
    calibration: Optional[Path] = calibration_option(),
    skip_bad: bool = skip_bad_option(),
    as_json: bool = json_option(),
) -> None:
    """The expert (CVA) on recorded sets: one stream per state in file-number order, accuracy per state."""
    from tinydrive.data import LoadConfig, load_each
    from tinydrive.data.published import default_train_sets
    from tinydrive.expert.calibrate import expert_config
    from tinydrive.expert.evaluate import published_accuracy

    config = expert_config(calibration, "raw" if raw else "published")
    paths = list(data) if data else default_train_sets()
    results = [{"data": str(path), "name": ds.name, "calibration": None if calibration is None else str(calibration),
                **published_accuracy(ds, split=split, config=config).to_json()}
               for path, ds in zip(paths, load_each(paths, LoadConfig(skip_bad=skip_bad)))]
    if as_json:
        print_json(results)
        return
    _table(results)


def _table(results: list[dict]) -> None:
    from tinydrive.states import STATES

    typer.echo(f"{'set':<18}{'frames':>7}{'acc %':>8}  " + " ".join(f"{s[:8]:>8}" for s in STATES))
    for r in results:
        per = " ".join(f"{100 * v:8.1f}" if v is not None else f"{'-':>8}" for v in r["per_state"].values())
        typer.echo(f"{r['name']:<18}{r['frames']:>7}{100 * r['accuracy']:8.2f}  {per}")


@app.command("calibrate")
def expert_calibrate(
    data: list[Path] = typer.Option(..., "--data", "-d", help="The team's own recording(s), in the published "
                                    "layout: <split>/<State>/<n>Image.jpeg, a folder per state of the seven (each "
                                    "state one continuous run, n its frame number), Crossing and Straight at "
                                    "least; a few hundred frames of each."),
    out_file: Path = typer.Option(..., "--out", "-o", help="The calibration file to write (JSON)."),
    split: str = typer.Option("training", "--split", help="The labelled split to fit on."),
    raw: bool = typer.Option(False, "--raw", help="The lines are raw sensor values (no published lookup table)."),
    skip_bad: bool = skip_bad_option(),
    as_json: bool = json_option(),
) -> None:
    """Fit the expert's calibration (field of view, flat field, edge gate, track width, rules) on a team's own
    labelled recordings, once per car and camera; use the file with eval and stream --calibration (docs/expert.md).
    """
    from tinydrive.data import LoadConfig, load_each
    from tinydrive.expert.calibrate import fit_calibration, lines_kind_warning, write_calibration

    recordings = [(ds.name, ds.split(split)) for ds in load_each(list(data), LoadConfig(skip_bad=skip_bad))]
    if (warning := lines_kind_warning(recordings, "raw" if raw else "published")) is not None:
        err(warning)
    calibration = fit_calibration(recordings, input="raw" if raw else "published")
    write_calibration(calibration, out_file)
    if as_json:
        print_json(calibration.to_json())
        return
    c, m = calibration.config, calibration.measured
    typer.echo(f"wrote {out_file}: field of view {c.first_px}..{c.last_px} px, edge gate {c.edge_contrast:.2f} of "
               f"white (>= {c.edge_threshold_dn:.1f} DN), track {2 * c.half_width_px:.0f} px, stripes "
               f"{c.narrow_px[0]}-{c.narrow_px[1]} / {c.wide_px[0]}-{c.wide_px[1]} px, flat field "
               f"{min(c.flat_field):.2f}..{max(c.flat_field):.2f} (from {m['crossing_frames']} Crossing frames)")
    typer.echo(f"accuracy on the {split!r} split, before -> after:")
    rows = [{"name": f"{name} before", **b} for name, b in zip(calibration.sources, calibration.before) if b]
    rows += [{"name": f"{name} after", **a} for name, a in zip(calibration.sources, calibration.after)]
    _table(rows)


@app.command("stream")
def expert_stream(
    exposure_ms: str = typer.Option("auto", "--exposure-ms", help="Cam-CVA's exposure: auto (its PID "
                                    "controller) or a fixed number of ms."),
    cars: int = typer.Option(32, "--cars", help="Cars driven at once (one session each)."),
    frames: int = typer.Option(3000, "--frames", help="Frames per car (5 ms each)."),
    seed: int = seed_option("the drive"),
    circuit: str = circuit_option(),
    light: Optional[str] = light_option("nominal 100, steady"),
    calibration: Optional[Path] = typer.Option(None, "--calibration", help="A calibration file of `tinydrive "
                                               "expert calibrate` fitted on raw lines (--raw): its thresholds and "
                                               "rules; each car measures its own flat field at the start, as the "
                                               "firmware does."),
    as_json: bool = json_option(),
) -> None:
    """The expert driving the simulated track: its accuracy against the map, on the stream."""
    from tinydrive.car.drive import DriveConfig
    from tinydrive.car.stream import fixed_exposure, stream_accuracy
    from tinydrive.expert.calibrate import expert_config

    world, drive = world_config(circuit, light, steady=True), DriveConfig(cva=expert_config(calibration, "raw"))
    if exposure_ms != "auto":
        world, drive = fixed_exposure(_fixed_ms(exposure_ms), drive, world)
    score = stream_accuracy(world, drive, cars=cars, frames=frames, seed=seed)
    if as_json:
        print_json({"exposure_ms": exposure_ms, "light": light,
                    "calibration": None if calibration is None else str(calibration), **score.to_json()})
        return
    typer.echo(f"expert on {score.frames:,} frames ({cars} cars x {frames}), exposure {exposure_ms}: "
               f"{100 * score.accuracy:.2f} %")
    for state, recall in score.per_state().items():
        typer.echo(f"  {state:<16} {'-' if recall is None else f'{100 * recall:.2f} %'}")


def _fixed_ms(text: str) -> float:
    try:
        return float(text)
    except ValueError:
        raise ConfigError(f"--exposure-ms {text!r}: expected auto or a number of ms") from None
