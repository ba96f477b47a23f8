"""``tinydrive loop``: the closed imitation loop, its report, its replay on the published sets, its test drive."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Optional

import typer
from typer.core import TyperGroup

from tinydrive.cli.options import (Driver, Model, ReplayBase, Rule, err, json_option, models_option, out,
                                   parse_models, parse_seeds, print_json, quiet_option, renamed_option,
                                   seed_option, seeds_option, sets_option, value)
from tinydrive.loop.rules import MAX_VISITS_PER_SAMPLE


#: Click's usage error (typer may vendor click: take it from typer's own BadParameter).
_UsageError = next(c for c in typer.BadParameter.__mro__ if c.__name__ == "UsageError")


class _LoopGroup(TyperGroup):
    """``loop`` runs the loop itself when no subcommand follows; ``--resume RUN`` (a path, once) is refused."""

    def resolve_command(self, ctx: typer.Context, args: list[str]):
        if args and args[0] not in self.commands and ctx.params.get("resume"):
            raise _UsageError(f"--resume is a flag (continue the run in --out): give --out {args[0]} --resume",
                                   ctx)
        return super().resolve_command(ctx, args)


NAME = "loop"
app = typer.Typer(cls=_LoopGroup, help="The closed imitation loop: deploy, keep what the expert labels "
                  "differently, retrain. `tinydrive loop --out RUN` runs it (`--out RUN --resume` continues it); "
                  "`loop report RUN`, `loop export RUN` read it.")


@app.callback(invoke_without_command=True)
def loop_run(
    ctx: typer.Context,
    out_dir: Optional[Path] = typer.Option(None, "--out", "-o", help="The loop's run directory (new, or with "
                                           "--resume one to continue)."),
    resume: bool = typer.Option(False, "--resume", help="Continue the loop run in --out, with the configuration "
                                "it was started with."),
    models: Optional[str] = models_option("Networks trained and evaluated at every point (comma-separated; "
                                          "default: all five).", None),
    deploy: Optional[Model] = typer.Option(None, "--deploy", help="The network whose int8 model drives the "
                                           "collection (default vnn4)."),
    seeds: Optional[str] = seeds_option("Comma-separated seeds, one student each (default 0,1,2).", None),
    no_augment: bool = typer.Option(False, "--no-augment", help="Train every student on the lines as recorded."),
    epochs: Optional[int] = typer.Option(None, "--epochs", help="Override the training schedule's epochs."),
    keep_at_chance: bool = typer.Option(False, "--keep-at-chance", help="Keep a student whose training ended at "
                                        "chance as trained (default: its seed is drawn again once, + 1000, and "
                                        "the first training kept beside it as <model>-at-chance)."),
    cars: Optional[int] = typer.Option(None, "--cars", help="Fleet size while collecting (default 64)."),
    rule: Optional[Rule] = typer.Option(None, "--rule", help="Which frames to keep (default disagreement)."),
    driver: Optional[Driver] = typer.Option(None, "--driver", help="Who drives the collection: the expert (the "
                                            "default, the paper's), the deployed student, or a DAgger mix (expert "
                                            "share --dagger-beta ** k at the k-th collection; the expert takes "
                                            "over near the track edge)."),
    dagger_beta: Optional[float] = typer.Option(None, "--dagger-beta", help="DAgger's share of expert actions at "
                                                "the first collection (decays as its powers; default 0.5)."),
    rehearsal: Optional[int] = typer.Option(None, "--rehearsal", help="Keep a class-balanced buffer of N "
                                            "simulated Dset-2.0/1.5 training samples in every retraining after a "
                                            "collection (default 0: none)."),
    max_visits_per_sample: Optional[int] = typer.Option(None, "--max-visits-per-sample", help="A collection stops "
                                                        "(before its next session) once its rate so far says it "
                                                        "needs more frames visited than this per sample it wants "
                                                        f"(default {MAX_VISITS_PER_SAMPLE}; "
                                                        "with --resume: raise it to continue a stopped collection)."),
    schedule_file: Optional[Path] = typer.Option(None, "--schedule-file", help="A loop schedule (.yaml/.json) "
                                                 "replacing the default scenario."),
    _schedule: Optional[str] = renamed_option("--schedule", "--schedule-file", "a loop schedule file"),
    data: Optional[list[Path]] = typer.Option(None, "--data", "-d", help="Published sets whose test splits are "
                                              "also evaluated at every point; repeat for several."),
    seed: Optional[int] = typer.Option(None, "--seed", help="Seed of the loop: everything random derives from "
                                       "it (default 0)."),
    car: Optional[str] = typer.Option(None, "--car", help="Where the collections drive: process (the in-process "
                                      "fleet, the default) or qemu (one car of two emulated boards, the controller "
                                      "and accelerator firmware: the samples come over the link and the student "
                                      "is pushed over it before every collection; needs --cars 1)."),
    calibration: Optional[Path] = typer.Option(None, "--calibration", help="The expert that labels the "
                                               "collections: a calibration file of `tinydrive expert calibrate "
                                               "--raw` (a team's car; kept in loop.json). Default: the built-in "
                                               "expert."),
    quiet: bool = quiet_option(),
) -> None:
    """Run the closed imitation loop (the paper's Fig. 3A) into a run directory."""
    if ctx.invoked_subcommand is not None:
        return
    from tinydrive.expert.calibrate import expert_config
    from tinydrive.loop.resume import open_loop

    if out_dir is None:
        raise typer.BadParameter("give --out RUN for a new loop, or --out RUN --resume to continue one")
    given = {"models": parse_models(models), "deployed": value(deploy), "seeds": parse_seeds(seeds),
             "augment": False if no_augment else None, "epochs": epochs, "cars": cars, "rule": value(rule),
             "redraw_at_chance": False if keep_at_chance else None,
             "driver": value(driver), "dagger_beta": dagger_beta, "rehearsal": rehearsal, "seed": seed, "car": car,
             # resumed, the run keeps its own expert: --calibration is refused by name, its file not read
             "expert": calibration if resume or calibration is None else expert_config(calibration, "raw")}
    loop = open_loop(out_dir, resume, given, schedule_file, data, max_visits_per_sample, progress=not quiet,
                     on_stage=err)
    start = time.perf_counter()
    loop.run()
    err(f"loop done in {time.perf_counter() - start:.0f} s: {loop.out}")
    out(str(loop.out))


@app.command("report")
def loop_report(
    run_dir: Path = typer.Argument(..., metavar="RUN", help="A loop run directory."),
    compare: Optional[list[Path]] = typer.Option(None, "--compare", help="Another loop run (for example with "
                                                 "--rehearsal) drawn beside this one in Fig. 3B; repeatable."),
    as_json: bool = json_option(),
) -> None:
    """Fig. 3A and 3B (PNG) and report.md in RUN, or the figures' data as JSON."""
    from tinydrive.loop.imitation import read_manifest, report

    manifest = read_manifest(run_dir)
    if as_json:
        print_json(report(manifest))
        return
    from tinydrive.report.loop import write_loop_report

    for path in write_loop_report(run_dir, manifest, [read_manifest(p) for p in compare or []]):
        out(str(path))


@app.command("replay")
def loop_replay(
    sets: Path = sets_option(),
    _data: Optional[str] = renamed_option("--data", "--sets", "the folder holding the published sets"),
    out_dir: Path = typer.Option(..., "--out", "-o", help="The replay's run directory (new, or a replay to "
                                 "continue)."),
    models: str = models_option("Networks trained on every set (comma-separated)."),
    seeds: str = seeds_option(),
    no_augment: bool = typer.Option(False, "--no-augment", help="Train every student on the lines as recorded."),
    epochs: Optional[int] = typer.Option(None, "--epochs", help="Override the training schedule's epochs."),
    base: ReplayBase = typer.Option("Dset-2.0", "--base", help="Dset-2.0: train on the published sets as they are; "
                                    "Dset-1.0: merge each phase's collected rows into Dset-1.0 (the paper's text)."),
    as_json: bool = json_option(),
    quiet: bool = quiet_option(),
) -> None:
    """Replay the loop on the published recordings: train on Dset-2.0, +I1, +I2, +I3; test on 2.0 / 1.5 / 1.0.

    Every test is reported on all its rows and deduplicated (rows seen in that training set dropped).
    """
    from tinydrive.loop.replay import ReplayConfig, replay, replay_table
    from tinydrive.storage import check_output_path

    config = ReplayConfig(models=parse_models(models), seeds=parse_seeds(seeds), augment=not no_augment,
                          epochs=epochs, base=base.value)
    manifest = replay(sets, check_output_path(out_dir), config, progress=not quiet, on_stage=None if quiet else err)
    if as_json:
        print_json(manifest)
    else:
        out(replay_table(manifest))


@app.command("wheel")
def loop_wheel(
    run_dir: Path = typer.Argument(..., metavar="RUN", help="A loop run directory."),
    point: Optional[str] = typer.Option(None, "--point", help="Whose student drives (default: the last point)."),
    laps: int = typer.Option(10, "--laps", help="Laps per car."),
    cars: int = typer.Option(16, "--cars", help="Cars in the fleet (each its own session)."),
    seed: int = seed_option("the test drive"),
    environment: str = typer.Option("deployment", "--environment", help="Where to drive: deployment, initial, or "
                                    "a collection point's name (its environment)."),
    as_json: bool = json_option(),
    quiet: bool = quiet_option(),
) -> None:
    """The student at the wheel: its int8 states drive the deployment circuit; off-track frames and lap times
    against the expert's, written to RUN/wheel.json."""
    from tinydrive.loop.wheel import WheelConfig, render_wheel, wheel_test

    config = WheelConfig(laps=laps, cars=cars, seed=seed, environment=environment)
    result = wheel_test(run_dir, point, config, progress=not quiet)
    if as_json:
        print_json(result)
    else:
        out(render_wheel(result))


@app.command("export")
def loop_export(
    run_dir: Path = typer.Argument(..., metavar="RUN", help="A loop run directory."),
    out_dir: Path = typer.Option(..., "--out", "-o", help="Output folder (new): the set in the published layout."),
    phase: Optional[str] = typer.Option(None, "--phase", help="Samples collected up to and including this point "
                                        "(default: all)."),
) -> None:
    """Write the samples collected up to a point in the published layout (a training split, expert labels)."""
    from tinydrive.loop.resume import export_samples

    written, origin = export_samples(run_dir, out_dir, phase)
    err(f"wrote {written} samples ({origin}) to {out_dir}")
    out(str(out_dir))
