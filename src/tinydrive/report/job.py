"""The main job, ``tinydrive demo``: the whole flow on the built-in track world, into one run directory.

Stages, each skipped when the run directory says it is done (``demo.json``),
so a rerun finishes at once and an interrupted run continues:

1. ``loop``: the closed imitation loop (:mod:`tinydrive.loop.imitation`) on the
   default scenario: it generates the simulated Dset-2.0 / 1.5 / 1.0-like sets
   and the deployment test set, trains the VNN family from scratch at every
   point, quantizes every student to int8 and evaluates it (Fig. 3A/3B); the
   loop resumes where it stopped.
2. ``deploy``: the last point's int8 students (first seed): the C module
   (:mod:`tinydrive.deploy.c_export`) and Cortex-M4 firmware with our DSP kernels,
   booted in QEMU on the deployment test set, every logit compared with the
   host engine's.
3. ``targets``: cycles, latency, energy, ROM and RAM on the STM32L476, the K64F
   and GAP8 (:mod:`tinydrive.targets.estimate`), the Pareto front (the paper's
   Fig. 4, accuracy on the simulated Dset-1.0 test) and ``check-paper``.
4. ``report``: ``report.md`` and a self-contained ``report.html``
   (:mod:`tinydrive.report.document`).

``DemoConfig(full=True)`` is the paper's protocol: all five networks, seeds
0, 1, 2 (``schedule="paper"`` for its 1000 epochs).
"""

from __future__ import annotations

import platform
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Callable

from tinydrive import __version__
from tinydrive.errors import ConfigError, RunError
from tinydrive.nets import MODEL_NAMES
from tinydrive.storage import printable, read_format_json, write_json

DEMO_JSON = "demo.json"
DEMO_FORMAT = "tinydrive-demo/1"
STAGES = ("loop", "deploy", "targets", "report")
VNN_FAMILY = ("vnn1", "vnn2", "vnn3", "vnn4")
#: Seconds per stage measured here for the default (2 cores), to say beforehand how long ``--full`` takes.
DEFAULT_LOOP_SECONDS = 300.0


@dataclass(frozen=True)
class DemoConfig:
    """What ``tinydrive demo`` runs.

    Attributes:
        full: the paper's protocol (all five networks, seeds 0, 1, 2); the default is the VNN family, seed 0.
        schedule: ``fast`` (default) or ``paper`` (1000 epochs) for every training.
        epochs: override the schedule's epochs.
        cars: fleet size while collecting.
        seed: the seed of the scenario (sets, sessions).
    """

    full: bool = False
    schedule: str = "fast"
    epochs: int | None = None
    cars: int = 64
    seed: int = 0

    def __post_init__(self) -> None:
        if self.schedule not in ("fast", "paper"):
            raise ConfigError(f"schedule {self.schedule!r}: expected 'fast' or 'paper'")

    @property
    def models(self) -> tuple[str, ...]:
        """The networks trained at every point."""
        return tuple(MODEL_NAMES) if self.full else VNN_FAMILY

    @property
    def seeds(self) -> tuple[int, ...]:
        """The seeds, one student each."""
        return (0, 1, 2) if self.full else (0,)

    def to_json(self) -> dict[str, Any]:
        """The configuration as JSON-ready data."""
        return asdict(self)


def estimate_seconds(config: DemoConfig) -> float:
    """About how long a demo of ``config`` takes on a 2-core machine like this one (said before ``--full`` starts).

    Scaled from the default's measured loop time by the training work: networks, seeds and epochs.
    """
    from tinydrive.train.schedule import preset

    default_epochs = preset("fast").epochs
    epochs = config.epochs or preset(config.schedule).epochs
    weight = {"vnn1": 0.6, "vnn2": 0.3, "vnn3": 0.5, "vnn4": 1.0, "lenet5": 1.3}  # docs/results.md training times
    work = sum(weight[m] for m in config.models) / sum(weight[m] for m in VNN_FAMILY)
    seeds = 1.0 + 0.5 * (len(config.seeds) - 1)  # the fused engine trains seeds together
    return DEFAULT_LOOP_SECONDS * work * seeds * epochs / default_epochs + 60.0


def _read_state(out: Path) -> dict[str, Any]:
    return read_format_json(out / DEMO_JSON, DEMO_FORMAT, "a tinydrive demo run")


def _environment() -> dict[str, Any]:
    import numpy
    import torch

    packages = {"tinydrive": __version__, "python": platform.python_version(), "numpy": numpy.__version__,
                "torch": torch.__version__}
    for name in ("unicorn", "capstone", "matplotlib"):
        try:
            packages[name] = __import__(name).__version__
        except Exception:  # optional or without a version: not listed
            pass
    import os

    return {"packages": packages, "machine": f"{platform.machine()}, {os.cpu_count()} cores, {platform.system()} "
                                            f"{platform.release()}", "command": " ".join(["tinydrive", *sys.argv[1:]])}


class Demo:
    """Runs the stages of the main job into ``out`` (see the module docstring).

    Raises:
        RunError: ``out`` holds something that is not a demo run, or a demo of another configuration.
    """

    def __init__(self, out: str | Path, config: DemoConfig | None = None, progress: bool = True,
                 say: Callable[[str], None] | None = None):
        self.out = Path(out)
        self.config = config or DemoConfig()
        self.progress = progress
        self.say = say or (lambda text: None)

    def _state(self) -> dict[str, Any]:
        if (self.out / DEMO_JSON).is_file():
            state = _read_state(self.out)
            if state.get("config") != self.config.to_json():
                raise RunError(f"{printable(str(self.out / DEMO_JSON))}: a demo of another configuration "
                               f"({state.get('config')}); choose another --out")
            return state
        if self.out.exists() and (not self.out.is_dir() or any(p for p in self.out.iterdir()
                                                                 if not p.name.startswith("."))):
            from tinydrive.storage import describe_contents

            what = describe_contents(self.out) if self.out.is_dir() else "a file"
            raise RunError(f"{printable(str(self.out))}: already holds {what} and no demo run; choose a new --out "
                           "(nothing was written)")
        self.out.mkdir(parents=True, exist_ok=True)
        state = {"format": DEMO_FORMAT, "tinydrive_version": __version__, "config": self.config.to_json(),
                 "stages": {}}
        write_json(self.out / DEMO_JSON, state)
        return state

    def run(self) -> dict[str, Any]:
        """Run every stage not done yet; return the run's state (stages with their seconds)."""
        from tinydrive.storage import claim_folder

        with claim_folder(self.out):
            state = self._state()
            for stage in STAGES:
                done = state["stages"].get(stage)
                if done and done.get("status") == "complete":
                    self.say(f"{stage}: done before ({done['seconds']:.0f} s), skipped")
                    continue
                start = time.perf_counter()
                info = getattr(self, f"_{stage}")(state)
                seconds = time.perf_counter() - start
                state["stages"][stage] = {"status": "complete", "seconds": seconds, **(info or {})}
                state["environment"] = _environment()
                write_json(self.out / DEMO_JSON, state)
                self.say(f"{stage}: done in {seconds:.0f} s")
        return state

    # -- stages --------------------------------------------------------------

    def _loop_config(self):
        from tinydrive.loop.imitation import LoopConfig

        c = self.config
        epochs = c.epochs
        if epochs is None and c.schedule == "paper":
            from tinydrive.train.schedule import preset

            epochs = preset("paper").epochs
        return LoopConfig(models=c.models, deployed="vnn4", seeds=c.seeds, epochs=epochs, cars=c.cars, seed=c.seed)

    def _loop(self, state: dict[str, Any]) -> dict[str, Any]:
        from tinydrive.loop.imitation import LOOP_JSON, ImitationLoop
        from tinydrive.loop.schedule import LoopSchedule

        folder = self.out / "loop"
        ImitationLoop(folder, self._loop_config(), LoopSchedule(), resume=(folder / LOOP_JSON).is_file(),
                      progress=self.progress, on_stage=self.say).run()
        return {}

    def _last_point(self) -> tuple[dict[str, Any], Path]:
        from tinydrive.loop.imitation import read_manifest

        manifest = read_manifest(self.out / "loop")
        points = [p for p in manifest["points"] if p.get("status") == "complete"]
        if not points:
            raise RunError(f"{printable(str(self.out / 'loop'))}: the loop has no complete point")
        return manifest, self.out / "loop" / points[-1]["folder"]

    def _students(self) -> dict[str, Any]:
        from tinydrive.quant.store import load_quantized

        _manifest, folder = self._last_point()
        students = {}
        for model in self.config.models:
            found = load_quantized(folder / f"{model}-int8")
            students[model] = found[sorted(found)[0]]
        return students

    def _deploy(self, state: dict[str, Any]) -> dict[str, Any]:
        import numpy as np

        from tinydrive.data import load_dataset
        from tinydrive.deploy.c_export import export_c
        from tinydrive.progress import epoch_progress
        from tinydrive.quant.engine import run as run_engine
        from tinydrive.targets.firmware import FirmwareConfig, build_firmware
        from tinydrive.targets.memory import firmware_memory
        from tinydrive.targets.qemu import run_firmware

        test = load_dataset(self.out / "loop" / "sets" / "deployment-test").split("test")
        rows = []
        students = self._students()
        with epoch_progress(self.progress, "deploying", total=len(students)) as bar:
            for model, q in students.items():
                folder = self.out / "deploy" / model
                module = export_c(q, folder / "c")
                firmware = build_firmware(q, folder / "firmware", FirmwareConfig(backend="tinydrive"))
                result = run_firmware(firmware, test.lines)
                memory = firmware_memory(firmware, result.stack_bytes)
                host = run_engine(q, test.lines)
                rows.append({"model": model, "scheme": q.scheme, "c_source": str(module.source.relative_to(self.out)),
                             "firmware": str(firmware.elf.relative_to(self.out)), "n": len(test),
                             "accuracy": float((result.logits.argmax(axis=1) == test.states).mean()),
                             "equal_to_host": bool(np.array_equal(result.logits, host)),
                             "rom_bytes": memory.rom_bytes, "ram_bytes": memory.ram_bytes})
                bar.advance()
        write_json(self.out / "deploy" / "deploy.json", rows)
        if not all(r["equal_to_host"] for r in rows):
            bad = [r["model"] for r in rows if not r["equal_to_host"]]
            raise RunError(f"the firmware of {', '.join(bad)} gives logits that differ from the host engine's")
        return {}

    def _targets(self, state: dict[str, Any]) -> dict[str, Any]:
        from tinydrive.progress import epoch_progress
        from tinydrive.targets.constants import MCUS, MCU_BACKENDS, MEASURED_BACKENDS
        from tinydrive.targets.estimate import estimate, estimate_lines
        from tinydrive.targets.paper import check_paper, reference_models
        from tinydrive.targets.pareto import pareto_points, write_pareto

        manifest, _folder = self._last_point()
        last = [p for p in manifest["points"] if p.get("status") == "complete"][-1]
        students = self._students()
        test_lines, _source = estimate_lines(self.out / "loop" / "sets" / "initial")
        builds = len(students) * len({b for m in MCUS for b in MCU_BACKENDS[m]} & set(MEASURED_BACKENDS))
        with epoch_progress(self.progress, "estimating", total=builds + 10) as bar:
            rows = estimate(list(students.values()), lines=test_lines, layers=True, progress=bar.advance)
            reference = estimate(reference_models(), progress=bar.advance)
        accuracies = {(m, q.scheme): last["accuracy"]["sim-1.0"][m]["int8"]["per_seed"][0]
                      for m, q in students.items()}
        points = pareto_points(rows, accuracies)
        folder = self.out / "targets"
        write_pareto(points, folder, title="Fig. 4 (demo): accuracy on the simulated Dset-1.0 test vs latency, "
                                           "balloon area = energy")
        write_json(folder / "estimate.json", rows)
        from tinydrive.targets.cva_c import cva_k64f_ms

        paper = [r.to_json() for r in check_paper(reference, cva_ms=cva_k64f_ms())]
        write_json(folder / "check-paper.json", paper)
        return {}

    def _report(self, state: dict[str, Any]) -> dict[str, Any]:
        from tinydrive.report.document import write_demo_report

        write_demo_report(self.out, state)
        return {}


def read_demo(out: str | Path) -> dict[str, Any]:
    """The state of a demo run (``demo.json``).

    Raises:
        RunError: no demo run there.
    """
    out = Path(out)
    if not (out / DEMO_JSON).is_file():
        raise RunError(f"{printable(str(out))}: no demo run here (no {DEMO_JSON})")
    return _read_state(out)


__all__ = ["DEMO_JSON", "Demo", "DemoConfig", "STAGES", "estimate_seconds", "read_demo"]
