"""``tinydrive sim``: the track world: datasets from it, what the car sees, circuit files."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Optional

import typer

from tinydrive.cli.options import (Label, circuit_option, err, json_option, light_option, out, print_json,
                                   quiet_option, seed_option)
from tinydrive.errors import ConfigError

NAME = "sim"
app = typer.Typer(help="The track world: generate datasets, look at what the car sees, check circuits.",
                  no_args_is_help=True)


def world_config(circuit: str, light: Optional[str], frame_ms: Optional[float] = None, steady: bool = False,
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


def _agreement_and_drops(summary: dict) -> str:
    agreement = ", ".join(f"{k} {100 * v:.1f} %" for k, v in summary["expert_agreement"].items())
    dropped = "; ".join(f"{split} " + ", ".join(f"{sum(states.values())} {reason}" for reason, states in why.items())
                        for split, why in summary["dropped"].items() if split != "why")
    return f"expert agrees with the map on {agreement}; frames dropped, not counted in the quotas: {dropped}"


def _range_option(flag: str, what: str):
    return typer.Option(None, flag, help=f"{what}: LO:HI drawn per car, or one number (fixed).")


@app.command("generate")
def sim_generate(
    out_dir: Optional[Path] = typer.Option(None, "--out", "-o", help="Output folder (the dataset root, e.g. "
                                           "sets/Dset-1.0); required unless --show-ranges."),
    exposure_ms: float = typer.Option(1.0, "--exposure-ms", help="Cam-VNN's fixed exposure for the set, in ms."),
    per_class: int = typer.Option(1000, "--per-class", help="Training frames per state."),
    test_per_class: int = typer.Option(300, "--test-per-class", help="Test frames per state (0: no test split)."),
    seed: int = seed_option("the set"),
    circuit: str = circuit_option(),
    light: Optional[str] = typer.Option(None, "--light", help="White level in DN per ms: LO:HI (or LO,HI) drawn "
                                        "per session, or one number (fixed); default 85:125."),
    camera_height_cm: Optional[str] = _range_option("--camera-height-cm", "Camera height above the floor, cm"),
    lookahead_cm: Optional[str] = _range_option("--lookahead-cm", "Pitch, as the distance ahead where the scan "
                                                "line meets the floor, cm"),
    roll_deg: Optional[str] = _range_option("--roll-deg", "Camera roll about its optical axis, degrees"),
    lateral_offset_cm: Optional[str] = _range_option("--lateral-offset-cm", "Camera offset from the car's axis "
                                                     "(+: left), cm"),
    psf_sigma_px: Optional[str] = _range_option("--psf-sigma-px", "Focus: the lens's Gaussian PSF sigma, pixels"),
    vignetting: Optional[str] = _range_option("--vignetting", "Vignetting a of V(u) = 1 - a u^2 - b u"),
    vignetting_tilt: Optional[str] = _range_option("--vignetting-tilt", "Vignetting tilt b (+: right darker)"),
    black_level_dn: Optional[str] = _range_option("--black-level-dn", "Sensor black level, DN"),
    sensor_gain: Optional[str] = _range_option("--sensor-gain", "Analog gain after the pixels, x"),
    read_noise_dn: Optional[str] = _range_option("--read-noise-dn", "Read noise, DN rms"),
    conversion_gain: Optional[str] = _range_option("--conversion-gain", "Conversion gain K (shot noise), DN/e-"),
    floor_reflectance: Optional[str] = _range_option("--floor-reflectance", "Floor reflectance, of white"),
    finish_reflectance: Optional[str] = _range_option("--finish-reflectance", "FinishLine stripes' reflectance, "
                                                      "of white"),
    psf_edge_sigma_px: Optional[str] = _range_option("--psf-edge-sigma-px", "Focus at the ends of the line: the "
                                                     "PSF sigma there, pixels"),
    marking_offset_cm: Optional[str] = _range_option("--marking-offset-cm", "Markings laid off the centreline "
                                                     "(+: left), cm"),
    ranges_file: Optional[Path] = typer.Option(None, "--ranges", help="YAML file of SceneRanges fields (name: "
                                               "[low, high]) and a 'camera:' mapping of CameraConfig fields; the "
                                               "options above override it."),
    show_ranges: bool = typer.Option(False, "--show-ranges", help="Print every randomisation range (with the "
                                     "overrides given) and exit."),
    training_world: bool = typer.Option(False, "--training-world", help="Start from the world of the simulated "
                                        "training sets (`train --sim`: wider ranges, a swaying car) instead of the "
                                        "simulator's defaults."),
    cars: int = typer.Option(64, "--cars", help="Cars (recording sessions) per split."),
    stride: int = typer.Option(4, "--stride", help="Keep every n-th frame of a car."),
    label: Label = typer.Option("truth", "--label", help="State folders from the map (truth) or the expert."),
    raw: bool = typer.Option(False, "--raw", help="Store raw sensor values, not through the published lookup "
                             "table."),
    quiet: bool = quiet_option(),
) -> None:
    """Write a dataset from the world in the published layout, with a manifest."""
    from tinydrive.car.generate import GenerateConfig, generate
    from tinydrive.progress import task_progress
    from tinydrive.sim.ranges import format_ranges

    overrides = {"--light": light, "--camera-height-cm": camera_height_cm, "--lookahead-cm": lookahead_cm,
                 "--roll-deg": roll_deg, "--lateral-offset-cm": lateral_offset_cm, "--psf-sigma-px": psf_sigma_px,
                 "--vignetting": vignetting, "--vignetting-tilt": vignetting_tilt,
                 "--black-level-dn": black_level_dn, "--sensor-gain": sensor_gain, "--read-noise-dn": read_noise_dn,
                 "--conversion-gain": conversion_gain, "--floor-reflectance": floor_reflectance,
                 "--finish-reflectance": finish_reflectance, "--psf-edge-sigma-px": psf_edge_sigma_px,
                 "--marking-offset-cm": marking_offset_cm}
    world = _generate_world(circuit, training_world, ranges_file, overrides)
    if show_ranges:
        out(format_ranges(world.camera))
        return
    if out_dir is None:
        raise typer.BadParameter("expected an output folder (or --show-ranges)", param_hint="'--out' / '-o'")
    config = GenerateConfig(exposure_ms=exposure_ms, per_class=per_class, test_per_class=test_per_class,
                            seed=seed, cars=cars, stride=stride, label=label.value, published_lut=not raw,
                            world=world)
    start = time.perf_counter()
    with task_progress(not quiet, "collecting") as update:
        summary = generate(config, out_dir, on_progress=update)
    err(f"wrote {summary['files']} files to {out_dir} in {time.perf_counter() - start:.1f} s "
        f"({_agreement_and_drops(summary)}; see generate.json)")
    out(str(out_dir))


def _generate_world(circuit: str, training_world: bool, ranges_file: Optional[Path], overrides: dict):
    """The world of ``sim generate``: the simulator's defaults or the training sets' world, on ``circuit``,
    with the ranges file and the range options applied."""
    from dataclasses import replace

    from tinydrive.sim.ranges import with_ranges

    world = world_config(circuit, None)
    if training_world:
        from tinydrive.car.generate import training_world as training

        world = replace(training(), circuit=world.circuit)
    return replace(world, camera=with_ranges(world.camera, ranges_file, overrides))


@app.command("show")
def sim_show(
    out_file: Optional[Path] = typer.Option(None, "--out", "-o", help="Write the picture here instead of opening a "
                                            "window (.png, .pdf, .svg, ...; .png is added to a name without a "
                                            "suffix)."),
    frames: int = typer.Option(3000, "--frames", help="Frames to drive (5 ms each)."),
    seed: int = seed_option("the drive"),
    circuit: str = circuit_option(),
    exposure_ms: float = typer.Option(1.0, "--exposure-ms", help="Cam-VNN's fixed exposure, in ms."),
    light: Optional[str] = light_option("85,125"),
) -> None:
    """Draw the track map with the car's path and a waterfall of both cameras with the states."""
    import matplotlib

    from tinydrive.report.show import ShowConfig, show

    if out_file is None and matplotlib.get_backend().lower() in ("agg", "pdf", "svg", "ps", "cairo", "template"):
        out_file = Path("sim-show.png")
        err(f"no display (matplotlib backend {matplotlib.get_backend()}): writing {out_file}")
    written = show(ShowConfig(frames=frames, seed=seed,
                              world=world_config(circuit, light, student_exposure_ms=exposure_ms)), out_file)
    if written is not None:
        out(str(written))


@app.command("check")
def sim_check(
    circuit: str = typer.Argument("figure-eight", help="Built-in circuit name or a .yaml/.json file."),
    as_json: bool = json_option(),
) -> None:
    """Validate a circuit file and list its pieces (errors name the piece and field)."""
    import math

    from tinydrive.sim.track import circuit_by_name

    c = circuit_by_name(circuit)
    if as_json:
        print_json(c.to_json())
        return
    typer.echo(f"{c.name}: {len(c.pieces)} pieces, lap {c.length_m:.2f} m, track {c.track_width_m} m "
               f"(from {c.source})")
    for p in c.pieces:
        typer.echo(f"  {p.index:>3} {p.type:<18} {p.length_m:6.3f} m  starts at ({p.start.x_m:7.3f}, "
                   f"{p.start.y_m:7.3f}) heading {math.degrees(p.start.heading_rad):7.1f} deg  -> {p.state}")
