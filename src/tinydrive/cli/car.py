"""``tinydrive car``: the paper's two-processor car as firmware on emulated boards: build it, drive it."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from tinydrive.cli.options import json_option, model_seed_option, out, print_json, quiet_option

NAME = "car"
app = typer.Typer(help="The two-processor car (docs/car.md): the controller (the expert, the exposure, the "
                  "steering, the keep rule) and the accelerator (the int8 student) as Cortex-M4 firmware on "
                  "QEMU's mps2-an386, wired by their UARTs. `car build Q --out DIR`, `car drive RUN`.")


@app.command("build")
def car_build(
    quantized: Path = typer.Argument(..., metavar="Q", help="A quantized run (directory) or one .int8.safetensors, "
                                     "or a loop run (its last point's deployed student)."),
    out_dir: Path = typer.Option(..., "--out", "-o", help="Where controller.elf, accelerator.elf and car.json go."),
    driver: str = typer.Option("expert", "--driver", help="Who drives: expert (the CVA; the loop's collection, "
                               "the paper) or student (the accelerator's states; a test drive)."),
    rule: str = typer.Option("disagreement", "--rule", help="The keep rule on the controller: disagreement, "
                             "every or low-confidence."),
    stride: int = typer.Option(4, "--stride", help="A sample is considered at every n-th frame."),
    board: str = typer.Option("mps2-an386", "--board", help="mps2-an386 (QEMU: the controller and the "
                              "accelerator, two boards), or a board a team owns: frdm-k64f or nucleo-l476rg (a "
                              "one-board car, the student built in beside the controller; writes an ELF and a "
                              ".bin to flash, e.g. `pyocd flash -t k64f controller.bin`)."),
    seed: Optional[int] = model_seed_option(),
    calibration: Optional[Path] = typer.Option(None, "--calibration", help="The car's expert: a calibration "
                                               "file of `tinydrive expert calibrate --raw` fitted on the car's "
                                               "own raw recordings (its thresholds and rules; the controller "
                                               "measures the flat field on the white target at start-up). "
                                               "Default: the expert of the loop run Q is or "
                                               "belongs to (a point's int8 run), else the built-in one."),
    as_json: bool = json_option(),
) -> None:
    """Build the car's firmware: the two images of the emulated car, or the one-board car for a real board."""
    from tinydrive.car.boards import BOARDS, build_car
    from tinydrive.car.drive import DriveConfig
    from tinydrive.car.firmware import ControllerSettings
    from tinydrive.expert.calibrate import expert_config
    from tinydrive.loop.cardrive import CarDriveConfig, source_drive, student_and_world
    from tinydrive.quant.store import pick_seed

    if board != "mps2-an386" and board not in BOARDS:
        raise typer.BadParameter(f"--board {board!r}: expected mps2-an386, {', '.join(BOARDS)}")
    is_loop = (quantized / "loop.json").is_file()
    model = student_and_world(quantized, CarDriveConfig())[0] if is_loop else pick_seed(quantized, seed)[1]
    drive = DriveConfig(cva=expert_config(calibration, "raw")) if calibration is not None else source_drive(quantized)
    result = build_car(model, ControllerSettings(driver=driver, rule=rule, stride=stride, drive=drive), board,
                       out_dir)
    if as_json:
        print_json(result)
    elif "flash" in result:
        out(f"{result['controller']}\n{result['bin']} (flash it: {result['flash']})")
    else:
        out(f"{result['controller']}\n{result['accelerator']}\n{result['model_image']} ({model.model}: send it with "
            "`tinydrive link send-model`)")


@app.command("drive")
def car_drive_command(
    source: Path = typer.Argument(..., metavar="RUN", help="A loop run (a finished point's deployed student) or a "
                                  "quantized run."),
    environment: str = typer.Option("deployment", "--environment", help="deployment, initial, or a collection "
                                    "point's name (its environment)."),
    point: Optional[str] = typer.Option(None, "--point", help="Which finished point's student (default: the last)."),
    seconds: float = typer.Option(10.0, "--seconds", help="Simulated seconds of driving."),
    seed: int = typer.Option(0, "--seed", help="The session (as `loop wheel --cars 1 --seed`)."),
    link_faults: float = typer.Option(0.0, "--link-faults", help="Chance that a byte on the cable between "
                                      "accelerator and controller is damaged (dropped, doubled or a bit flipped)."),
    fault_seed: int = typer.Option(0, "--fault-seed", help="Seed of the cable's faults."),
    check: bool = typer.Option(False, "--check", help="Drive the same session with the in-process car too and "
                               "say whether they are equal, state for state and command for command."),
    out_dir: Optional[Path] = typer.Option(None, "--out", "-o", help="Write drive.json and samples.sqlite here."),
    quiet: bool = quiet_option(),
    as_json: bool = json_option(),
) -> None:
    """Drive the emulated car: the world steps it in lockstep, the student at the wheel."""
    from tinydrive.loop.cardrive import CarDriveConfig, car_drive
    from tinydrive.progress import task_progress

    config = CarDriveConfig(seconds=seconds, seed=seed, environment=environment, point=point,
                            link_faults=link_faults, fault_seed=fault_seed, check=check)
    with task_progress(not quiet, "car drive") as progress:
        result = car_drive(source, config, out_dir, progress)
    if as_json:
        print_json(result)
        return
    text = (f"{result['model']}: {result['steps']} steps, {result['laps']} laps, {result['excursions']} "
            f"excursions, states right {100 * result['states_right']:.1f} %, {result['samples']} samples; "
            f"{result['wall_s']:.1f} s ({result['steps_per_s']:.1f} steps/s)")
    if "equal_to_in_process" in result:
        text += f"; equal to the in-process car: {'yes' if result['equal_to_in_process'] else 'NO'}"
    out(text)
