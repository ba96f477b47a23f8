"""``tinydrive expert``: the handcrafted expert (CVA) on recordings and on the simulated track."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from tinydrive.cli.options import circuit_option, json_option, light_option, print_json, seed_option, skip_bad_option
from tinydrive.cli.sim import world_config
from tinydrive.errors import ConfigError

NAME = "expert"
app = typer.Typer(help="The handcrafted expert (CVA): its accuracy on recordings and on the track.",
                  no_args_is_help=True)


@app.command("eval")
def expert_eval(
    data: Optional[list[Path]] = typer.Option(None, "--data", "-d", help="Published-layout dataset(s); default: "
                                              "Dset-2.0, Dset-1.5 and Dset-1.0 from TINYDRIVE_DATA."),
    split: str = typer.Option("test", "--split", help="Split to score."),
    raw: bool = typer.Option(False, "--raw", help="The lines are raw sensor values (no published lookup table)."),
    skip_bad: bool = skip_bad_option(),
    as_json: bool = json_option(),
) -> None:
    """The expert (CVA) on recorded sets: one stream per state in file-number order, accuracy per state."""
    from tinydrive.data import LoadConfig, load_each
    from tinydrive.data.published import default_train_sets
    from tinydrive.expert.cva import CVAConfig
    from tinydrive.expert.evaluate import published_accuracy
    from tinydrive.states import STATES

    paths = list(data) if data else default_train_sets()
    config = CVAConfig(input="raw" if raw else "published")
    results = [{"data": str(path), "name": ds.name, **published_accuracy(ds, split=split, config=config).to_json()}
               for path, ds in zip(paths, load_each(paths, LoadConfig(skip_bad=skip_bad)))]
    if as_json:
        print_json(results)
        return
    typer.echo(f"{'set':<14}{'frames':>7}{'acc %':>8}  " + " ".join(f"{s[:8]:>8}" for s in STATES))
    for r in results:
        per = " ".join(f"{100 * v:8.1f}" if v is not None else f"{'-':>8}" for v in r["per_state"].values())
        typer.echo(f"{r['name']:<14}{r['frames']:>7}{100 * r['accuracy']:8.2f}  {per}")


@app.command("stream")
def expert_stream(
    exposure_ms: str = typer.Option("auto", "--exposure-ms", help="Cam-CVA's exposure: auto (its PID "
                                    "controller) or a fixed number of ms."),
    cars: int = typer.Option(32, "--cars", help="Cars driven at once (one session each)."),
    frames: int = typer.Option(3000, "--frames", help="Frames per car (5 ms each)."),
    seed: int = seed_option("the drive"),
    circuit: str = circuit_option(),
    light: Optional[str] = light_option("nominal 100, steady"),
    as_json: bool = json_option(),
) -> None:
    """The expert driving the simulated track: its accuracy against the map, on the stream."""
    from tinydrive.car.drive import DriveConfig
    from tinydrive.car.stream import fixed_exposure, stream_accuracy

    world, drive = world_config(circuit, light, steady=True), DriveConfig()
    if exposure_ms != "auto":
        world, drive = fixed_exposure(_fixed_ms(exposure_ms), drive, world)
    score = stream_accuracy(world, drive, cars=cars, frames=frames, seed=seed)
    if as_json:
        print_json({"exposure_ms": exposure_ms, "light": light, **score.to_json()})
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
