"""A drive of the emulated car (``tinydrive car drive``): a loop point's student on the two emulated boards.

The world (:class:`~tinydrive.car.qemu.QemuDrive`) plays one car of an environment of the loop's schedule
for ``seconds`` of simulated time, the student at the wheel (the controller built with ``driver="student"``
and no safety override, as :func:`~tinydrive.car.testdrive.student_laps` drives in process). The record
is the test drive's (:func:`~tinydrive.car.testdrive.drive_laps`: laps, excursions, states right, lap
times); the SAMPLEs the controller sent (the frames where student and expert disagree, kept on the device)
go into a SQLite store of the loop's schema. ``check`` drives the same session with the in-process car and
says whether the two are equal, state for state and command for command::

    result = car_drive("runs/loop", CarDriveConfig(seconds=10, check=True), out="runs/drive")
    result["equal_to_in_process"], result["samples"]
"""

from __future__ import annotations

import contextlib
import time

import numpy as np
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

from tinydrive.car.drive import DriveConfig
from tinydrive.car.firmware import ControllerSettings
from tinydrive.car.qemu import QemuCar, QemuDrive, command_log, record_steps
from tinydrive.car.testdrive import drive_laps
from tinydrive.errors import ConfigError, RunError, printable
from tinydrive.loop.store import SampleStore, samples_batch
from tinydrive.sim.world import VectorWorld, WorldConfig
from tinydrive.storage import claim_folder, write_json
from tinydrive.validate import check_int, check_seed

DRIVE_JSON = "drive.json"
DRIVE_FORMAT = "tinydrive-car-drive/1"
#: The phase the samples of a drive are stored under.
DRIVE_PHASE = "car-drive"


@dataclass(frozen=True)
class CarDriveConfig:
    """One drive of the emulated car.

    Attributes:
        seconds: simulated seconds of driving (steps of the vehicle's ``dt_s``).
        seed: the session (as ``tinydrive loop wheel --cars 1 --seed``).
        environment: ``"deployment"``, ``"initial"`` or a collection point's name (its environment).
        point: which finished point's student drives (None: the last).
        link_faults: the fault rate of the cable between accelerator and controller (0: clean).
        fault_seed: the seed of the cable's faults.
        check: drive the same session in process too, and compare.
        watchdog_ms: the controller's wait for a PREDICTION before it drives on the expert.
    """

    seconds: float = 10.0
    seed: int = 0
    environment: str = "deployment"
    point: str | None = None
    link_faults: float = 0.0
    fault_seed: int = 0
    check: bool = False
    watchdog_ms: int = 500

    def __post_init__(self) -> None:
        if not 0 < self.seconds <= 3600:
            raise ConfigError(f"seconds = {self.seconds!r}: expected 0 < seconds <= 3600")
        check_seed(self.seed, "seed")
        check_seed(self.fault_seed, "fault_seed")
        if not 0 <= self.link_faults <= 0.1:
            raise ConfigError(f"link_faults = {self.link_faults!r}: expected a rate from 0 to 0.1")
        check_int(self.watchdog_ms, "watchdog_ms", 1, 60_000)


def student_and_world(source: str | Path, config: CarDriveConfig) -> tuple[Any, WorldConfig, str]:
    """The int8 student and the world of a drive: ``source`` is a loop run (its point's deployed student and
    the environment of its schedule) or a quantized run (the default schedule's environments).

    Raises:
        RunError: not a loop or quantized run, an unknown point or environment (the choices named).
    """
    from tinydrive.loop.imitation import read_manifest
    from tinydrive.loop.schedule import LoopSchedule, schedule_from_json
    from tinydrive.quant.store import pick_seed

    source = Path(source)
    if not source.exists():
        raise RunError(f"{printable(str(source))}: no such file or folder (expected a loop run, a quantized run or "
                       "an .int8.safetensors file)")
    if (source / "loop.json").is_file():
        manifest = read_manifest(source)
        schedule = schedule_from_json(manifest["schedule"], str(source / "loop.json"))
        finished = [p for p in manifest["points"] if p.get("status") == "complete"]
        names = [p["name"] for p in finished]
        if not finished:
            raise RunError(f"{source}: no finished point has a student to drive")
        if config.point is not None and config.point not in names:
            raise RunError(f"--point {config.point!r}: expected a finished point of {source} ({', '.join(names)})")
        record = finished[names.index(config.point) if config.point is not None else -1]
        _, model = pick_seed(source / record["folder"] / f"{manifest['config']['deployed']}-int8")
        label = f"{manifest['config']['deployed']} int8 ({record['name']})"
    else:
        if config.point is not None:
            raise RunError(f"--point {config.point!r}: {source} is a quantized run, not a loop run")
        schedule = LoopSchedule()
        _, model = pick_seed(source)
        label = f"{model.model} int8 ({source.name})"
    environments = {"deployment": schedule.deployment, "initial": schedule.initial,
                    **{p.name: schedule.environment_of(p) for p in schedule.points if p.kind == "collect"}}
    if config.environment not in environments:
        raise RunError(f"--environment {config.environment!r}: expected one of {', '.join(environments)}")
    world = replace(environments[config.environment].world(), student_exposure_ms=schedule.initial_exposure_ms)
    return model, world, label


def owning_loop(source: str | Path) -> Path | None:
    """The loop run ``source`` belongs to: itself, or the run whose point it is part of (a point's quantized
    run ``RUN/points/<point>/<model>-int8``, or a file in it); None for a run outside any loop."""
    source = Path(source)
    if (source / "loop.json").is_file():
        return source
    for ancestor in list(source.parents)[1:4]:
        inside = source.relative_to(ancestor).parts
        if inside[0] == "points" and (ancestor / "loop.json").is_file():
            return ancestor
    return None


def source_drive(source: str | Path) -> DriveConfig:
    """The expert of a drive from ``source``: the loop's it belongs to (:func:`owning_loop`;
    :attr:`LoopConfig.drive`, a team's calibration when the loop was given one), else the default.

    Raises:
        RunError: a loop run whose loop.json is not one (file and field named).
    """
    from tinydrive.loop.imitation import read_manifest, stored_config

    run = owning_loop(source)
    if run is None:
        return DriveConfig()
    return stored_config(read_manifest(run), run).drive


def car_drive(source: str | Path, config: CarDriveConfig | None = None, out: str | Path | None = None,
              progress=None) -> dict[str, Any]:
    """Drive the emulated car (see the module docstring); return the result (and write it, with the samples'
    store, into ``out`` when given). ``progress(task, done, total, note)`` is told the steps driven and, as
    its note, the laps.

    Raises:
        RunError: a bad source (see :func:`student_and_world`).
        CarError: a processor stopped (named); the samples received until then are stored.
        TargetError: no cross compiler or QEMU.
    """
    config = config or CarDriveConfig()
    model, world_config, label = student_and_world(source, config)
    drive_config = source_drive(source)
    steps = int(round(config.seconds / world_config.vehicle.dt_s))
    settings = ControllerSettings(driver="student", safety_px=None, watchdog_ms=config.watchdog_ms,
                                  drive=drive_config)
    out = Path(out) if out is not None else None
    store = None
    with claim_folder(out) if out is not None else contextlib.nullcontext():
        if out is not None:
            store = SampleStore(out / "samples.sqlite", create=not (out / "samples.sqlite").exists())
        start = time.perf_counter()
        drive = None
        try:
            with QemuCar(model, settings, link_faults=config.link_faults, fault_seed=config.fault_seed) as car:
                drive = QemuDrive(car, VectorWorld(1, world_config, seed=config.seed))
                on_step = _stepper(drive, progress, steps)
                if progress is not None:  # the bar from the start: booting, settling and the white target take seconds
                    progress("steps", 0, steps, "0 laps")
                record = drive_laps(drive, 10_000, steps, on_step, label)
                status = car.status()
                controller = car.controller_status()
                accelerator = car.accelerator_counters()
                relay = car.relay.counts.to_json() if car.relay is not None else None
                decoders = {name: endpoint.decoder.stats.to_json() for name, endpoint in car.endpoints.items()}
        finally:
            if store is not None and drive is not None and drive.samples:
                kept = [r for r in drive.samples if not r.off_track]
                if kept:
                    store.add(DRIVE_PHASE, config.seed, samples_batch(kept))
            if store is not None:
                store.close()
        wall = time.perf_counter() - start
        record.pop("seconds", None)
        corrupted = _corrupted(model, drive.samples)
        result = {"model": label, "config": asdict(config), "steps": record["steps"],
                  "laps": record["laps_completed"], "excursions": record["excursions"],
                  "states_right": record["state_accuracy"], "samples": len([r for r in drive.samples
                                                                            if not r.off_track]),
                  "samples_off_track": len([r for r in drive.samples if r.off_track]),
                  "samples_corrupted": corrupted,
                  "wall_s": wall, "steps_per_s": record["steps"] / wall if wall else None,
                  "record": record, "link": {"accelerator": {"active_slot": status.active_slot,
                                                             "active_version": status.active_version,
                                                             "lines": status.lines,
                                                             "predictions": status.predictions,
                                                             "frames_rejected": status.frames_rejected},
                                             "controller": controller, "accelerator_counters": accelerator,
                                             "cable_faults": relay, "decoders": decoders,
                                             "commands": drive.counts.commands}}
        if config.check:
            result["equal_to_in_process"] = _check(model, world_config, config.seed, steps, record, drive,
                                                   drive_config)
        if out is not None:
            write_json(out / DRIVE_JSON, {"format": DRIVE_FORMAT, **result})
    return result


def _corrupted(model, received) -> int:
    """How many SAMPLEs are not what the car saw and thought: a line other than the frame's Cam-VNN line, or a
    student state other than the model's on that line (a damaged PREDICTION taken)."""
    from tinydrive.deploy.host import int8_predictor

    if not received:
        return 0
    lines = np.frombuffer(b"".join(r.sample.pixels for r in received), np.uint8).reshape(len(received), -1)
    states = int8_predictor(model)(lines).argmax(axis=1)
    return int(sum((not r.line_as_shown) or r.sample.student_state != int(s) for r, s in zip(received, states)))


def _check(model, world_config: WorldConfig, seed: int, steps: int, record: dict[str, Any], drive: QemuDrive,
           drive_config: DriveConfig) -> bool:
    """Whether the in-process car's drive of the same session is the emulated car's, state for state (the
    record) and command for command (state, aim, exposure at every step)."""
    from tinydrive.car.drive import FleetDrive
    from tinydrive.car.drivers import StudentDriver
    from tinydrive.deploy.host import int8_predictor

    world = VectorWorld(1, world_config, seed=seed)
    log = record_steps(world)
    reference = drive_laps(FleetDrive(world, int8_predictor(model), StudentDriver(), safety_px=None, seed=seed,
                                      config=drive_config), 10_000, steps)
    reference.pop("seconds", None)
    return reference == record and command_log(drive.commands[:len(log)]) == log


def _stepper(drive: QemuDrive, progress, steps: int):
    if progress is None:
        return None
    return lambda label, laps, wanted: progress("steps", drive.step_count, steps, f"{laps} laps")


__all__ = ["CarDriveConfig", "DRIVE_PHASE", "car_drive", "owning_loop", "source_drive", "student_and_world"]
