"""The student at the wheel: a loop point's int8 student drives the deployment circuit, lap after lap.

The same fleet (same sessions: light, floor, mounting) is driven twice from
the same start, by the expert and by the point's student
(:mod:`tinydrive.car.testdrive`, which says what is measured). ``tinydrive loop wheel RUN`` adds the result to
``RUN/wheel.json`` (one entry per point driven).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

from tinydrive.errors import ConfigError, RunError, printable
from tinydrive.car.testdrive import expert_laps, student_laps
from tinydrive.loop.imitation import read_manifest, stored_config
from tinydrive.loop.schedule import schedule_from_json
from tinydrive.progress import task_progress
from tinydrive.deploy.host import int8_predictor
from tinydrive.quant.store import pick_seed
from tinydrive.storage import claim_folder, read_format_json, write_json
from tinydrive.validate import check_int, check_seed

WHEEL_JSON = "wheel.json"
WHEEL_FORMAT = "tinydrive-wheel/1"


@dataclass(frozen=True)
class WheelConfig:
    """The test drive.

    Attributes:
        laps: full laps per car.
        cars: the fleet (each car its own session of the deployment environment).
        seed: the fleet's sessions.
        max_lap_s: the step budget, per lap.
        environment: where to drive: ``"deployment"`` (the schedule's deployment
            environment), ``"initial"`` (the initial session's), or the name of a
            collection point (its environment, e.g. ``"+100%"``'s bright venue).
    """

    laps: int = 10
    cars: int = 16
    seed: int = 0
    max_lap_s: float = 60.0
    environment: str = "deployment"

    def __post_init__(self) -> None:
        check_int(self.laps, "laps", 1, 10_000)
        check_int(self.cars, "cars", 1, 4096)
        check_seed(self.seed, "seed")
        if not self.max_lap_s > 0:
            raise ConfigError(f"max_lap_s = {self.max_lap_s!r}: expected a positive number of seconds")


def wheel_test(run_dir: str | Path, point: str | None = None, config: WheelConfig | None = None,
               progress: bool = True) -> dict[str, Any]:
    """Drive with the expert and with a point's student (same sessions); return (and add to wheel.json) the result.

    Raises:
        RunError: not a loop run, an unknown or unfinished point (named).
    """
    config = config or WheelConfig()
    run_dir = Path(run_dir)
    manifest = read_manifest(run_dir)
    schedule = schedule_from_json(manifest["schedule"], str(run_dir / "loop.json"))
    finished = [p for p in manifest["points"] if p.get("status") == "complete"]
    if not finished:
        raise RunError(f"{run_dir}: no finished point has a student to drive")
    names = [p["name"] for p in finished]
    if point is None:
        record = finished[-1]
    elif point in names:
        record = finished[names.index(point)]
    else:
        raise RunError(f"--point {point!r}: expected a finished point of {run_dir} ({', '.join(names)})")
    deployed = manifest["config"]["deployed"]
    seed, student = pick_seed(run_dir / record["folder"] / f"{deployed}-int8")
    environments = {"deployment": schedule.deployment, "initial": schedule.initial,
                    **{p.name: schedule.environment_of(p) for p in schedule.points if p.kind == "collect"}}
    if config.environment not in environments:
        raise RunError(f"--environment {config.environment!r}: expected one of {', '.join(environments)}")
    world_config = replace(environments[config.environment].world(), student_exposure_ms=schedule.initial_exposure_ms)
    drive = stored_config(manifest, run_dir).drive  # the loop's expert (a team's calibration, or the default)
    with claim_folder(run_dir), task_progress(progress, "wheel") as update:
        drives = read_wheel(run_dir)
        # the expert's drive depends only on the run's schedule and the test's configuration: driven once
        expert = next((d["expert"] for d in drives.values() if d.get("config") == asdict(config)), None)
        if expert is None:
            expert = expert_laps(world_config, config.cars, config.seed, config.laps, config.max_lap_s, update,
                                 config=drive)
        learner = student_laps(int8_predictor(student), world_config, config.cars, config.seed, config.laps,
                               config.max_lap_s, update, f"{deployed} int8 ({record['name']})", config=drive)
        result = {"point": record["name"], "model": deployed, "seed": seed, "config": asdict(config),
                  "expert": expert, "student": learner}
        where = "" if config.environment == "deployment" else f" @ {config.environment}"
        drives[record["name"] + where] = result
        write_json(run_dir / WHEEL_JSON, {"format": WHEEL_FORMAT, "drives": drives})
    return result


def read_wheel(run_dir: str | Path) -> dict[str, Any]:
    """Return the test drives recorded in ``RUN/wheel.json``, by point name (empty when there are none).

    Raises:
        RunError: the file is there but is not JSON or not a wheel record (named).
    """
    path = Path(run_dir) / WHEEL_JSON
    if not path.is_file():
        return {}
    data = read_format_json(path, WHEEL_FORMAT, "")
    if not isinstance(data.get("drives"), dict):
        raise RunError(f"{printable(str(path))}: field 'drives' missing or not an object")
    return data["drives"]


def render_wheel(result: dict[str, Any]) -> str:
    """Return the test drive as a Markdown table (a row per driver)."""
    rows = ["| driver | laps done | cars finished | excursions (per lap) | light at an excursion, median | "
            "lap time (s), median / mean | states right |",
            "|---|---|---|---|---|---|---|"]
    for who, label in (("expert", "expert (CVA, auto-exposure)"),
                       ("student", f"{result['model']} int8 at 1 ms ({result['point']})")):
        r = result[who]
        lap, mean = r["lap_time_s"]["median"], r["lap_time_s"]["mean"]
        light = r["excursion_light_dn_per_ms"]["median"]
        rows.append(f"| {label} | {r['laps_completed']} / {r['cars'] * r['laps_per_car']} | {r['cars_finished']} / "
                    f"{r['cars']} | {r['excursions']} ({r['excursions_per_lap']:.2f}) | "
                    f"{'-' if light is None else f'{light:.1f} DN/ms'} | "
                    f"{'-' if lap is None else f'{lap:.2f} / {mean:.2f}'} | {100 * r['state_accuracy']:.1f} % |")
    return "\n".join(rows)


__all__ = ["WheelConfig", "read_wheel", "render_wheel", "wheel_test"]
