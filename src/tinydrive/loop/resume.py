"""What a loop command starts from: a new loop from its options, or the one a run directory stored;
and a loop run's samples up to a point, as a dataset in the published layout.

On resume the run's ``loop.json`` fixes the configuration, the schedule and the evaluated sets;
an option that would change them is refused by name rather than ignored. Only the bound on
frames visited per sample (``max_visits_per_sample``) may be raised, to continue a collection
that stopped on it.
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path
from typing import Any, Callable

from tinydrive.data.writer import write_dataset
from tinydrive.errors import ConfigError
from tinydrive.loop.imitation import SAMPLES, ImitationLoop, LoopConfig, read_manifest, stored_config
from tinydrive.loop.schedule import LoopSchedule, load_schedule, schedule_from_json
from tinydrive.loop.store import SampleStore
from tinydrive.storage import check_output_path, require_new_output, staged_directory
from tinydrive.validate import refuse_on_resume

#: The option that sets each field a resumed loop takes from its loop.json.
STORED_OPTIONS = {"models": "--models", "deployed": "--deploy", "seeds": "--seeds", "augment": "--no-augment",
                  "epochs": "--epochs", "cars": "--cars", "rule": "--rule", "driver": "--driver",
                  "dagger_beta": "--dagger-beta", "rehearsal": "--rehearsal", "seed": "--seed",
                  "schedule_file": "--schedule-file", "data": "--data", "car": "--car",
                  "redraw_at_chance": "--keep-at-chance", "expert": "--calibration"}


def open_loop(out: str | Path, resume: bool, given: dict[str, Any], schedule_file: str | Path | None = None,
              data: list[Path] | None = None, max_visits_per_sample: int | None = None, progress: bool = True,
              on_stage: Callable[[str], None] | None = None) -> ImitationLoop:
    """The loop to run in ``out``, ready for :meth:`ImitationLoop.run`.

    A new loop: :class:`LoopConfig` of the ``given`` fields (None: the default), the schedule in
    ``schedule_file`` (default: the default scenario), ``data`` evaluated at every point. With
    ``resume``: the configuration, schedule and sets ``out/loop.json`` stored, with
    ``max_visits_per_sample`` when given.

    Raises:
        ConfigError: ``resume`` with an option the stored loop fixes (named), or a field of
            ``given`` out of range.
        RunError: ``out/loop.json`` is not a loop run's (file and field named).
        StorageError: ``out`` is a file or under one.
    """
    folder = check_output_path(out)
    bound = {} if max_visits_per_sample is None else {"max_visits_per_sample": max_visits_per_sample}
    if resume:
        refuse_on_resume({**given, "schedule_file": schedule_file, "data": data or None}, STORED_OPTIONS, folder,
                         "start a new loop with --out NEW")
        manifest = read_manifest(folder)
        config = stored_config(manifest, folder)
        plan = schedule_from_json(manifest["schedule"], str(folder / "loop.json"))
        config, data = replace(config, **bound), [Path(p) for p in manifest.get("data", [])]
    else:
        config = LoopConfig(**{name: value for name, value in given.items() if value is not None}, **bound)
        plan = load_schedule(schedule_file) if schedule_file else LoopSchedule()
    return ImitationLoop(folder, config, plan, resume=resume, data=list(data or []), progress=progress,
                         on_stage=on_stage)


def phases_up_to(manifest: dict[str, Any], run_dir: str | Path, phase: str | None = None) -> list[str]:
    """The names of the loop's points up to and including ``phase`` (None: all), in schedule order.

    The schedule's points, not only those the manifest has reached: a collection under way counts.

    Raises:
        ConfigError: ``phase`` is not one of the run's points (they are listed).
    """
    names = [p.name for p in schedule_from_json(manifest["schedule"], str(Path(run_dir) / "loop.json")).points]
    if phase is not None and phase not in names:
        raise ConfigError(f"--phase {phase!r}: expected one of the run's points ({', '.join(names)})")
    return names if phase is None else names[:names.index(phase) + 1]


def export_samples(run_dir: str | Path, out: str | Path, phase: str | None = None) -> tuple[int, str]:
    """Write the samples collected up to ``phase`` (see :func:`phases_up_to`) into the new folder ``out``
    in the published layout (a training split, the expert's labels).

    Returns how many samples were written and where they came from, for example
    ``"120 of collect-1, 40 of collect-2 (collection not finished)"``.

    Raises:
        StorageError: ``out`` exists or cannot be written (nothing is left at ``out``).
        ConfigError, RunError: as :func:`phases_up_to` and :func:`read_manifest`.
    """
    manifest = read_manifest(run_dir)
    upto = phases_up_to(manifest, run_dir, phase)
    out = require_new_output(out)
    with SampleStore(Path(run_dir) / SAMPLES, readonly=True) as store:
        store.check()
        counts = store.counts()
        dataset = store.dataset(upto, name=out.name)
        with staged_directory(out) as partial:
            write_dataset(dataset, partial)
    status = {p.get("name"): p.get("status") for p in manifest["points"]}
    parts = [f"{counts.get(n, 0)} of {n}" + ("" if status.get(n) == "complete" else " (collection not finished)")
             for n in upto if counts.get(n)]
    return len(dataset.split("training")), ", ".join(parts) or "none collected yet"


__all__ = ["STORED_OPTIONS", "export_samples", "open_loop", "phases_up_to"]
