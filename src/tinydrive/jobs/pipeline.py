"""The main job, ``tinydrive demo``: the whole flow on the built-in track world, into one run directory.

Stages, each skipped when the run directory says it is done (``demo.json``),
so a rerun finishes at once and an interrupted run continues (once a stage
runs again, the stages after it run too: they read its output):

1. ``loop``: the closed imitation loop (:mod:`tinydrive.loop.imitation`) on the
   default scenario: it generates the simulated Dset-2.0 / 1.5 / 1.0-like sets
   and the deployment test set, trains the VNN family from scratch at every
   point, quantizes every student to int8 and evaluates it (Fig. 3A/3B); the
   loop resumes where it stopped.
2. ``rules``: the same loop for the deployed network alone under each other keep rule (the sets copied from
   the first loop, not generated again): the rules table.
3. ``deploy``: the last point's int8 students (first seed): the C module
   (:mod:`tinydrive.deploy.c_export`) and Cortex-M4 firmware with our DSP kernels,
   booted in QEMU on the deployment test set, every logit compared with the
   host engine's.
4. ``targets``: cycles, latency, energy, ROM and RAM on the STM32L476, the K64F
   and GAP8 (:mod:`tinydrive.targets.estimate`), the Pareto front (the paper's
   Fig. 4, accuracy on the simulated Dset-1.0 test) and ``check-paper``.
5. ``report``: ``report.md`` and a self-contained ``report.html``
   (:mod:`tinydrive.report.document`).

``DemoConfig(full=True)`` is the paper's protocol: all five networks, seeds
0, 1, 2 (``schedule="paper"`` for its 1000 epochs).
"""

from __future__ import annotations

import json
import platform
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Callable

from tinydrive import __version__
from tinydrive.errors import CollectionError, ConfigError, RunError
from tinydrive.nets import MODEL_NAMES
from tinydrive.storage import RunFolder, open_run_folder, printable, read_format_json, write_json
from tinydrive.validate import check_seeds

DEMO_JSON = "demo.json"
DEMO_FORMAT = "tinydrive-demo/1"
STAGES = ("loop", "rules", "deploy", "targets", "report")
VNN_FAMILY = ("vnn1", "vnn2", "vnn3", "vnn4")
#: The default demo's loop stage as measured here (2 cores; ``benchmarks/demo_time.py``, issue 20), to say
#: beforehand how long ``--full`` takes.
DEFAULT_LOOP_SECONDS = 133.0
#: The share of a loop's points a rule loop trains: the two before the first collection are the main loop's, copied.
RULE_LOOP_SHARE = 3 / 5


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
    family = sum(weight[m] for m in VNN_FAMILY)
    work = sum(weight[m] for m in config.models) / family
    from tinydrive.loop.rules import RULES

    work += (len(RULES) - 1) * weight["vnn4"] / family * RULE_LOOP_SHARE  # the rules stage: a VNN4 loop per rule
    seeds = 1.0 + 0.5 * (len(config.seeds) - 1)  # the fused engine trains seeds together
    return DEFAULT_LOOP_SECONDS * work * seeds * epochs / default_epochs + 60.0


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


class _Job:
    """Stages run in order into a run directory, each skipped when its state file says it is done."""

    STATE = DEMO_JSON
    FORMAT = DEMO_FORMAT
    STAGES: tuple[str, ...] = STAGES
    WHAT = "demo"

    def __init__(self, out: str | Path, config: Any, progress: bool = True, say: Callable[[str], None] | None = None):
        self.out = Path(out)
        self.config = config
        self.progress = progress
        self.say = say or (lambda text: None)

    def _state(self) -> dict[str, Any]:
        kind = RunFolder(self.STATE, self.FORMAT, f"{self.WHAT} run")
        state, _resumed = open_run_folder(self.out, kind, {"config": self.config.to_json()},
                                          read=lambda out: _read_job(out, type(self)), initial={"stages": {}})
        return state

    def prerequisites(self):
        """What every stage of this job needs, checked now (:mod:`tinydrive.jobs.prerequisites`)."""
        raise NotImplementedError

    def run(self) -> dict[str, Any]:
        """Check what every stage needs, then run every stage not done yet (:attr:`STAGES`); return the run's
        state (stages with their seconds). After each stage the report so far is written (if the job has one).

        Raises:
            PrerequisiteError: a part a stage needs is missing (before anything is written).
        """
        from tinydrive.storage import claim_folder

        checks = self.checks = self.prerequisites()
        self.say(checks.render())
        checks.require()
        with claim_folder(self.out):
            state = self._state()
            state["prerequisites"] = checks.to_json()
            self._report_so_far(state)
            ran = False  # once a stage runs, the stages after it use its output: they run again too
            for stage in self.STAGES:
                done = state["stages"].get(stage)
                if done and done.get("status") == "complete" and not ran:
                    self.say(f"{stage}: done before ({done['seconds']:.0f} s), skipped")
                    continue
                ran = True
                start = time.perf_counter()
                info = getattr(self, f"_{stage}")(state)
                seconds = time.perf_counter() - start
                state["stages"][stage] = {"status": "complete", "seconds": seconds, **(info or {})}
                state["environment"] = _environment()
                write_json(self.out / self.STATE, state)
                if stage != self.STAGES[-1]:
                    self._report_so_far(state)
                self.say(f"{stage}: done in {seconds:.0f} s")
        return state

    def _report_so_far(self, state: dict[str, Any]) -> None:
        """Write the report of the stages done so far (the page names those still to come); none by default."""

    def _skipped_backends(self) -> tuple[tuple[str, ...] | None, dict[str, Any]]:
        """The backends the targets stage measures (None: all) and, when CMSIS-NN is missing, what is skipped."""
        from tinydrive.targets.estimate import CMSIS_NN_BACKENDS, backends_without_cmsis_nn

        checks = getattr(self, "checks", None) or self.prerequisites()
        if checks.has("CMSIS-NN sources"):
            return None, {}
        cmsis = next(r for r in checks.items if r.name == "CMSIS-NN sources")
        return backends_without_cmsis_nn(), {"skipped": {"backends": list(CMSIS_NN_BACKENDS), "because": cmsis.fix}}

    def _write_targets(self, models: list[Any], accuracies: dict[tuple[str, str], float], lines: Any,
                       cva_ms: float | None, reference_lines: Any = None, title: str = "") -> dict[str, Any]:
        """The targets stage's files: every model on every target (``estimate.json``), Fig. 4 from ``accuracies``
        ((model, scheme) -> accuracy) and ``check-paper.json`` from the paper's reference models; without
        CMSIS-NN its rows (and X-CUBE-AI's) are skipped, and the returned stage info says so."""
        from tinydrive.targets.estimate import estimate_shown
        from tinydrive.targets.paper import check_paper, reference_models
        from tinydrive.targets.pareto import pareto_points, write_pareto

        backends, info = self._skipped_backends()
        rows = estimate_shown(models, self.progress, "estimating", lines=lines, layers=True, backends=backends)
        reference = estimate_shown(reference_models(), self.progress, "estimating the reference models",
                                   lines=reference_lines, backends=backends)
        folder = self.out / "targets"
        write_pareto(pareto_points(rows, accuracies), folder, title=title)
        write_json(folder / "estimate.json", rows)
        write_json(folder / "check-paper.json", [r.to_json() for r in check_paper(reference, cva_ms=cva_ms)])
        return info


class Demo(_Job):
    """Runs the stages of the main job into ``out`` (see the module docstring).

    Raises:
        RunError: ``out`` holds something that is not a demo run, or a demo of another configuration.
    """

    #: Rule loops run side by side in the rules stage (1: one after the other, in this process).
    RULE_WORKERS = 2

    def __init__(self, out: str | Path, config: DemoConfig | None = None, progress: bool = True,
                 say: Callable[[str], None] | None = None):
        super().__init__(out, config or DemoConfig(), progress, say)

    def prerequisites(self):
        """What the demo's stages need: compilers, QEMU, unicorn, CMSIS-NN (optional), disk space."""
        from tinydrive.jobs.prerequisites import check_demo

        return check_demo(self.out)

    def _report_so_far(self, state: dict[str, Any]) -> None:
        from tinydrive.report.document import write_demo_report

        write_demo_report(self.out, state, self.config.models)

    def _rules(self, state: dict[str, Any]) -> dict[str, Any]:
        """The deployed network's loop under each other keep rule, two loops at a time on two cores (a loop
        trains on two threads but gains little from the second: two loops side by side finish sooner, each
        the same as alone)."""
        from dataclasses import replace

        from tinydrive.loop.rules import RULES
        from tinydrive.native import run_parallel
        from tinydrive.progress import epoch_progress

        base = self._loop_config()
        rules = [rule for rule in RULES if rule != base.rule]  # the main loop's is done
        self.say(f"rules: the loops keeping frames by {', '.join(rules)}")
        calls = [(_rule_loop, (self.out / "rules" / rule, replace(base, models=(base.deployed,), rule=rule),
                               self.out / "loop"), {}) for rule in rules]
        with epoch_progress(self.progress, "rule loops", total=len(rules)) as bar:
            def finished(index: int) -> None:
                bar.advance()
                self.say(f"rules: {rules[index]} done")

            outcomes = run_parallel(calls, workers=self.RULE_WORKERS, on_done=finished)
        stopped = {rule: why for rule, why in zip(rules, outcomes) if why is not None}
        for rule, why in stopped.items():
            self.say(f"rules: {rule} stopped: {why}")
        return {"stopped": stopped}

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

    def _students(self, folder: Path) -> dict[str, Any]:
        """The int8 students (first seed) of the loop point in ``folder``, by network."""
        return {model: student for model, (_, student) in self._picked(folder).items()}

    def _picked(self, folder: Path) -> dict[str, tuple[int, Any]]:
        """By network, the int8 student of :func:`~tinydrive.quant.store.pick_seed` (the lowest seed) of the loop
        point in ``folder`` and its place among the run's seeds (the order of the point's ``per_seed`` figures:
        a seed the loop drew again, + 1000, keeps its place)."""
        from tinydrive.quant.store import load_quant_run, pick_seed

        picked = {}
        for model in self.config.models:
            seed, student = pick_seed(folder / f"{model}-int8")
            picked[model] = (load_quant_run(folder / f"{model}-int8").seeds.index(seed), student)
        return picked

    def _deploy(self, state: dict[str, Any]) -> dict[str, Any]:
        from tinydrive.data import load_dataset
        from tinydrive.deploy.c_export import export_c
        from tinydrive.progress import epoch_progress
        from tinydrive.targets.agreement import check_firmware
        from tinydrive.targets.firmware import FirmwareConfig

        test = load_dataset(self.out / "loop" / "sets" / "deployment-test").split("test")
        rows = []
        students = self._students(self._last_point()[1])
        with epoch_progress(self.progress, "deploying", total=len(students)) as bar:
            for model, q in students.items():
                folder = self.out / "deploy" / model
                module = export_c(q, folder / "c")
                check = check_firmware(q, test, FirmwareConfig(backend="tinydrive"), folder / "firmware")
                rows.append({"model": model, "scheme": q.scheme, "c_source": str(module.source.relative_to(self.out)),
                             "firmware": str(check.elf.relative_to(self.out)), "n": check.n,
                             "accuracy": check.accuracy, "equal_to_host": check.equal_to_host,
                             "rom_bytes": check.memory.rom_bytes, "ram_bytes": check.memory.ram_bytes})
                bar.advance()
        write_json(self.out / "deploy" / "deploy.json", rows)
        if not all(r["equal_to_host"] for r in rows):
            bad = [r["model"] for r in rows if not r["equal_to_host"]]
            raise RunError(f"the firmware of {', '.join(bad)} gives logits that differ from the host engine's")
        return {}

    def _targets(self, state: dict[str, Any]) -> dict[str, Any]:
        from tinydrive.targets.cva_c import cva_k64f_ms
        from tinydrive.targets.estimate import estimate_lines

        manifest, folder = self._last_point()
        last = [p for p in manifest["points"] if p.get("status") == "complete"][-1]
        picked = self._picked(folder)
        students = {m: q for m, (_, q) in picked.items()}
        test_lines, _source = estimate_lines(self.out / "loop" / "sets" / "initial")
        accuracies = {(m, q.scheme): last["accuracy"]["sim-1.0"][m]["int8"]["per_seed"][place]
                      for m, (place, q) in picked.items()}
        return self._write_targets(list(students.values()), accuracies, test_lines, cva_k64f_ms(),
                                   title="Fig. 4 (demo): accuracy on the simulated Dset-1.0 test vs latency, balloon "
                                         "area = energy")

    def _report(self, state: dict[str, Any]) -> dict[str, Any]:
        from tinydrive.report.document import write_demo_report

        write_demo_report(self.out, state)
        return {}


def _rule_loop(folder: Path, config: Any, sets_from: Path) -> str | None:
    """One rule loop of the demo's rules stage into ``folder`` (resumed if it is there); None when it finished,
    else why it stopped. A rule that finds too few frames with this student (an undertrained one keeps none by
    low confidence) is a result of the comparison, not a failure of the demo: the table says so."""
    from tinydrive.loop.imitation import LOOP_JSON, ImitationLoop
    from tinydrive.loop.schedule import LoopSchedule

    try:
        ImitationLoop(folder, config, LoopSchedule(), resume=(folder / LOOP_JSON).is_file(), progress=False,
                      sets_from=sets_from).run()
    except CollectionError as exc:
        return str(exc)
    return None


def _read_job(out: str | Path, job: type[_Job]) -> dict[str, Any]:
    out = Path(out)
    if not (out / job.STATE).is_file():
        raise RunError(f"{printable(str(out))}: no {job.WHAT} run here (no {job.STATE})")
    return read_format_json(out / job.STATE, job.FORMAT, f"a tinydrive {job.WHAT} run")


def read_demo(out: str | Path) -> dict[str, Any]:
    """The state of a demo run (``demo.json``).

    Raises:
        RunError: no demo run there.
    """
    return _read_job(out, Demo)




# ---- tinydrive reproduce ------------------------------------------------------------------------------------

REPRODUCE_JSON = "reproduce.json"
REPRODUCE_FORMAT = "tinydrive-reproduce/1"
REPRODUCE_STAGES = ("audit", "train", "quantize", "replay", "link", "targets", "report")
#: The published sets the paper's tables use: the training sets of docs/results.md, and the replay's.
TABLE_SETS = ("Dset-2.0", "Dset-1.5", "Dset-1.0")


@dataclass(frozen=True)
class ReproduceConfig:
    """What ``tinydrive reproduce`` runs on the published recordings.

    Attributes:
        data: the folder holding the published sets (folders or ``.tar.gz``).
        seeds: one network per seed in every training (the documented tables use 0, 1, 2).
        models: the networks (the documented tables use all five).
    """

    data: str
    seeds: tuple[int, ...] = (0, 1, 2)
    models: tuple[str, ...] = tuple(MODEL_NAMES)

    def __post_init__(self) -> None:
        from tinydrive.nets.models import architecture

        for model in self.models:
            architecture(model)
        if not self.models:
            raise ConfigError("reproduce: expected at least one network")
        check_seeds(self.seeds)

    def to_json(self) -> dict[str, Any]:
        """The configuration as JSON-ready data."""
        return {"data": self.data, "seeds": list(self.seeds), "models": list(self.models)}


class Reproduce(_Job):
    """The paper's tables and figures on the published recordings (``tinydrive reproduce``).

    Stages: ``audit`` (every published set), ``train`` (the five networks on the Dset-2.0 + 1.5 + 1.0 training
    sets, as docs/results.md), ``quantize`` (both schemes, calibrated on those training splits, as
    docs/quantization.md), ``replay`` (the closed loop replayed on the authors' grown sets, Fig. 3A on real
    data, as docs/loop.md), ``link`` (simulated Dset-2.0/1.0-like sets to compare with the published ones),
    ``targets`` (the int8 models on every target, Fig. 4 with the Dset-1.0 test
    accuracy, check-paper) and ``report``.

    Raises:
        DatasetError: a published set is missing (named), before anything is written.
        RunError: ``out`` holds something that is not a reproduce run of this configuration.
    """

    STATE = REPRODUCE_JSON
    FORMAT = REPRODUCE_FORMAT
    STAGES = REPRODUCE_STAGES
    WHAT = "reproduce"

    def __init__(self, out: str | Path, config: ReproduceConfig, progress: bool = True,
                 say: Callable[[str], None] | None = None):
        from tinydrive.data.published import published_set
        from tinydrive.loop.replay import REPLAY_TEST_SETS, REPLAY_TRAIN_SETS

        super().__init__(out, config, progress, say)
        names = dict.fromkeys((*TABLE_SETS, *REPLAY_TRAIN_SETS, *REPLAY_TEST_SETS))
        self.paths = {name: published_set(name, config.data) for name in names}

    def prerequisites(self):
        """What the reproduce stages need: the published sets, compilers, unicorn, CMSIS-NN (optional), disk."""
        from tinydrive.jobs.prerequisites import check_reproduce

        return check_reproduce(self.out, self.config.data, tuple(self.paths))

    def _audit(self, state: dict[str, Any]) -> dict[str, Any]:
        from tinydrive.data.audit import audit

        report = audit(list(self.paths.values()))
        write_json(self.out / "audit.json", report.to_json())
        return {}

    def _train(self, state: dict[str, Any]) -> dict[str, Any]:
        from tinydrive.data import load_datasets
        from tinydrive.train import TrainConfig, load_run, train

        data = load_datasets([self.paths[n] for n in TABLE_SETS])
        for model in self.config.models:
            out = self.out / "train" / model
            if (out / "run.json").is_file() and load_run(out).complete:
                continue
            self.say(f"training {model} x {len(self.config.seeds)} seeds on {len(data.split('training'))} lines")
            train(TrainConfig(model=model, seeds=tuple(self.config.seeds)), data, out,
                  resume=(out / "run.json").is_file(), progress=self.progress)
        return {}

    def _quantize(self, state: dict[str, Any]) -> dict[str, Any]:
        import numpy as np

        from tinydrive.data import load_dataset, load_datasets
        from tinydrive.deploy.c_export import arena_plan
        from tinydrive.quant import QuantConfig, quantize
        from tinydrive.train import load_run

        calib = load_datasets([self.paths[n] for n in TABLE_SETS]).split("training")
        tests = {n: load_dataset(self.paths[n]).split("test") for n in TABLE_SETS}
        rows = []
        for model in self.config.models:
            nets = load_run(self.out / "train" / model).load_models()
            float_acc = {n: float(np.mean([(net.predict(t.lines) == t.states).mean() for net in nets.values()]))
                         for n, t in tests.items()}
            for scheme in ("tflite", "pow2"):
                qms = {seed: quantize(net, calib.lines, QuantConfig(scheme=scheme)) for seed, net in nets.items()}
                first = sorted(qms)[0]
                qms[first].save(self.out / "int8" / f"{model}-{scheme}.int8.safetensors")
                per_seed = {n: [float((qms[s].predict(t.lines) == t.states).mean()) for s in sorted(qms)]
                            for n, t in tests.items()}
                int8_acc = {n: float(np.mean(accs)) for n, accs in per_seed.items()}
                int8_first = per_seed["Dset-1.0"][0]
                rows.append({"model": model, "scheme": scheme, "float": float_acc, "int8": int8_acc,
                             "max_loss": max(float_acc[n] - int8_acc[n] for n in TABLE_SETS),
                             "flash_bytes": qms[first].weight_bytes(), "ram_bytes": arena_plan(qms[first])[0],
                             "dset10_int8_first_seed": int8_first})
        write_json(self.out / "quant.json", rows)
        return {}

    def _replay(self, state: dict[str, Any]) -> dict[str, Any]:
        from tinydrive.loop.replay import ReplayConfig, replay

        replay(self.config.data, self.out / "replay", ReplayConfig(models=tuple(self.config.models),
                                                                   seeds=tuple(self.config.seeds)),
               progress=self.progress, on_stage=self.say)
        return {}

    def _link(self, state: dict[str, Any]) -> dict[str, Any]:
        from tinydrive.car.generate import GenerateConfig, generate
        from tinydrive.progress import task_progress

        for name, exposure, seed in (("Dset-2.0", 2.0, 20), ("Dset-1.0", 1.0, 21)):  # as benchmarks/realism.py
            folder = self.out / "link" / name
            if not (folder / "generate.json").is_file():
                with task_progress(self.progress, f"generating the simulated {name}") as update:
                    generate(GenerateConfig(exposure_ms=exposure, seed=seed), folder, on_progress=update)
        return {}

    def _targets(self, state: dict[str, Any]) -> dict[str, Any]:
        from tinydrive.quant.model import QuantModel
        from tinydrive.targets.cva_c import cva_k64f_ms
        from tinydrive.targets.estimate import estimate_lines

        quant = json.loads((self.out / "quant.json").read_text())
        models = [QuantModel.load(self.out / "int8" / f"{r['model']}-{r['scheme']}.int8.safetensors") for r in quant]
        accuracies = {(r["model"], r["scheme"]): r["dset10_int8_first_seed"] for r in quant}
        lines, _source = estimate_lines(self.paths["Dset-1.0"])
        return self._write_targets(models, accuracies, lines, cva_k64f_ms(self.paths["Dset-1.0"]),
                                   reference_lines=lines)

    def _report(self, state: dict[str, Any]) -> dict[str, Any]:
        from tinydrive.report.document import write_reproduce_report

        write_reproduce_report(self.out, state)
        return {}


def read_reproduce(out: str | Path) -> dict[str, Any]:
    """The state of a reproduce run (``reproduce.json``).

    Raises:
        RunError: no reproduce run there.
    """
    return _read_job(out, Reproduce)


__all__ = ["DEMO_JSON", "Demo", "DemoConfig", "REPRODUCE_JSON", "Reproduce", "ReproduceConfig", "STAGES",
           "estimate_seconds", "read_demo", "read_reproduce"]
