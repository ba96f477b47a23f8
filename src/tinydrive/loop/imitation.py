"""The closed imitation loop (the paper's Section III-D/E, Fig. 2 and 3A).

1. Train students from scratch on the initial set (and, as a second point, on
   simulated Dset-2.0 + 1.5 + 1.0).
2. Deploy the last point's int8 student to a fleet in the deployment
   environment; the expert drives (or the student, or a DAgger mix:
   ``LoopConfig.driver``) and labels; keep the frames a rule picks (the paper:
   where student and expert disagree) until the samples reach a target
   fraction of the initial set.
3. Retrain from scratch on the initial set + everything kept so far (+ a
   rehearsal buffer of earlier conditions, ``LoopConfig.rehearsal``); push; repeat.

The schedule (:class:`~tinydrive.loop.schedule.LoopSchedule`) and the keep rule
(:mod:`tinydrive.loop.rules`) are swappable objects. The run directory::

    RUN/
      loop.json                 manifest: configuration, schedule, per point its status, the
                                time of each stage, frames visited and kept, accuracies
      samples.sqlite            every kept frame (tinydrive.loop.store), committed per batch together
                                with where the collection stands; made with the run, never remade
      sets/initial/             the initial set (1.0 ms; published layout, generated once): its
                                test split is the simulated Dset-1.0 test
      sets/sim-2.0/, sim-1.5/   the same session at 2.0 and 1.5 ms (the paper's lab sets; with
                                the initial set, the dset-all point's training data)
      sets/deployment-test/     the deployment test set: its own sessions and seeds,
                                labelled by the map, fixed before the loop starts
      points/NN-NAME/MODEL/     each point's float run per network (a training run directory)
      points/NN-NAME/MODEL-int8/  its int8 models (a quantized run directory)
      points/NN-NAME/MODEL-at-chance/  a first training in which some seed ended at chance, kept when
                                that seed was drawn again (LoopConfig.redraw_at_chance)
      wheel.json                the test drives of ``tinydrive loop wheel`` (tinydrive.loop.wheel)
      fig3a.png, fig3b.png, report.md   written by ``tinydrive loop report``

``--resume`` continues from it: a finished point is never redone, a training
resumes from its checkpoint, a collection continues from the position
committed with its last batch (its session driven again, only the frames
after that position looked at), so that a run killed at any moment and
resumed ends with the samples (every column of every row) and the weights of
an uninterrupted run. A collection whose rate so far cannot reach its target
within ``LoopConfig.max_visits_per_sample`` frames per sample stops before
its next session and says so (:class:`~tinydrive.errors.CollectionError`).
"""

from __future__ import annotations

import json
import os
import logging
import time
from dataclasses import asdict, dataclass, fields as dataclass_fields, replace
from pathlib import Path
from typing import Any, Callable

import numpy as np

from tinydrive.data import LoadConfig, combine, load_dataset
from tinydrive.data.dataset import Dataset
from tinydrive.data.lut import apply_published_lut
from tinydrive.deploy.host import int8_predictor
from tinydrive.errors import CollectionError, ConfigError, RunError, TinydriveError, printable
from tinydrive.car.drive import DriveConfig, DriveStep, drive_for
from tinydrive.car.drivers import Driver, check_probability, driver, who_drove
from tinydrive.car.generate import GenerateConfig, generate
from tinydrive.car.firmware import RULES as DEVICE_RULES
from tinydrive.expert.cva import CVAConfig
from tinydrive.loop.rules import MAX_VISITS_PER_SAMPLE, KeepRule, keep_rule, int8_margin
from tinydrive.loop.schedule import POINT_KINDS, LoopSchedule, Point, schedule_from_json
from tinydrive.loop.store import CollectPosition, SampleBatch, SampleStore, samples_batch
from tinydrive.nets.models import MODEL_NAMES, architecture
from tinydrive.native import run_parallel
from tinydrive.progress import epoch_progress, task_progress
from tinydrive.states import NUM_STATES
from tinydrive.quant.quantize import QuantConfig
from tinydrive.quant.store import load_quant_run, pick_seed, quantize_run
from tinydrive.sim.world import VectorWorld, WorldConfig
from tinydrive.storage import RunFolder, claim_folder, open_run_folder, read_format_json, write_json
from tinydrive.train import AugmentConfig, Schedule, TrainConfig, Trainer, load_run
from tinydrive.train.run import Run
from tinydrive.train.evaluate import seed_summary
from tinydrive.train.trainer import same_training
from tinydrive.validate import MAX_SEED, Fields, check_int, check_seed, check_seeds, finite_number

log = logging.getLogger("tinydrive")

LOOP_FORMAT = "tinydrive-loop/1"
LOOP_JSON = "loop.json"
#: A loop's run folder, as :func:`tinydrive.storage.open_run_folder` opens it.
LOOP_RUN = RunFolder(LOOP_JSON, LOOP_FORMAT, "loop run")
SAMPLES = "samples.sqlite"
#: Fleet steps between new sessions during a collection (fresh cars, light and sensors).
SESSION_STEPS = 1500
#: The LoopConfig fields that bound a collection (when it gives up), which ``--resume`` may change.
STOP_BOUNDS = ("max_collect_steps", "max_visits_per_sample")
#: What a student seed whose training ended at chance becomes when it is drawn again (LoopConfig.redraw_at_chance).
REDRAW_OFFSET = 1000
#: What a loop started before a LoopConfig field existed did, where that is not the field's default: resumed, it
#: goes on doing it (a loop's points are trained one way).
BEFORE_THE_FIELD = {"redraw_at_chance": False}
#: The folder beside a point's ``<model>`` run that keeps a first training which ended at chance.
AT_CHANCE_SUFFIX = "-at-chance"
#: A collection may always look at this many frames before its rate is judged (one session of 16 cars,
#: stride 4, so that a small fleet's first session is never cut short).
MIN_VISITS_BOUND = 6000
#: Where the collections drive (``LoopConfig.car``).
CARS = ("process", "qemu")


@dataclass(frozen=True)
class LoopConfig:
    """How the loop trains, deploys and collects.

    Attributes:
        models: the networks trained and evaluated at every point.
        deployed: the network whose int8 model drives the collection.
        seeds: one student per seed at every point.
        augment: line-scan augmentation in every training.
        epochs: override the default schedule's epochs (None keeps it).
        cars: fleet size while collecting.
        stride: look at every n-th frame of a car (5 ms frames are nearly identical).
        rule: which frames to keep (:data:`tinydrive.loop.rules.RULES`).
        driver: who drives the collection (:data:`tinydrive.car.drivers.DRIVERS`): the expert
            (the paper), the deployed student, or DAgger (the expert acts with probability
            ``dagger_beta ** k`` at the k-th collection, the student otherwise); resolved once
            into :attr:`driver_policy`.
        dagger_beta: DAgger's beta decay (the first collection's share of expert actions).
        safety_px: when the student or DAgger drives, the expert takes the wheel while it sees
            the track centre further than this from the image centre (40 px: above the
            99.9th percentile, 38.5 px, of what it sees driving the initial session itself).
        rehearsal: a class-balanced buffer of this many earlier-condition samples (the
            simulated Dset-2.0 and 1.5 training splits of the dset-all point) joins every
            retraining after a collection (0: none, the paper).
        test_per_class: frames per state of the deployment test set.
        seed: every session's seed derives from it.
        max_collect_steps: fleet steps a collection may take before it gives up.
        max_visits_per_sample: the frames a collection may look at per sample it wants; it gives
            up (before its next session) once its rate so far says it needs more
            (:data:`tinydrive.loop.rules.MAX_VISITS_PER_SAMPLE`). ``--resume`` may change it and
            ``max_collect_steps``: they decide when a collection stops, not what it keeps.
        redraw_at_chance: a student seed whose training ended at chance (its run's
            :meth:`~tinydrive.train.run.Run.seeds_at_chance`: it never learned, or collapsed) is drawn
            once more as seed + :data:`REDRAW_OFFSET` and that network is trained again, before its
            point is quantized and evaluated; the first training is kept beside it
            (``<model>-at-chance``) and the point's record says so (``redrawn``). No person is there
            to see the warning between two trainings of the loop, and the car would be given a
            network that guesses. False: keep and evaluate it as trained (its point is then named
            in the loop's report).
        car: where the collections drive: ``"process"`` (the in-process fleet) or ``"qemu"`` (one car
            of two emulated boards, :mod:`tinydrive.car.qemu`: the controller and accelerator firmware,
            the samples received over the link, the student pushed over it before every collection;
            one car, the expert driving, a rule the device applies).
        expert: the expert that labels the collections and drives the wheel test, both on
            Cam-CVA and as the student's centre finder (raw lines; for example a team's
            calibration, ``tinydrive expert calibrate --raw``): the in-process fleet's and the
            emulated car's controller firmware alike. Its flat field is measured on the white
            target when a drive starts, as the car measures it. None: the default expert. The
            simulated sets the loop starts from are labelled by the default expert whatever
            this is (they stand for the published recordings).
    """

    models: tuple[str, ...] = MODEL_NAMES
    deployed: str = "vnn4"
    seeds: tuple[int, ...] = (0, 1, 2)
    augment: bool = True
    epochs: int | None = None
    cars: int = 64
    stride: int = 4
    rule: str = "disagreement"
    driver: str = "expert"
    dagger_beta: float = 0.5
    safety_px: float = 40.0
    rehearsal: int = 0
    test_per_class: int = 300
    seed: int = 0
    max_collect_steps: int = 200_000
    max_visits_per_sample: int = MAX_VISITS_PER_SAMPLE
    redraw_at_chance: bool = True
    car: str = "process"
    expert: CVAConfig | None = None

    def __post_init__(self) -> None:
        for name in self.models:
            architecture(name)
        architecture(self.deployed)
        if self.deployed not in self.models:
            given = "" if self.deployed != LoopConfig.deployed else " (the default; --deploy)"
            raise ConfigError(f"deployed model {self.deployed!r}{given}: expected one of the models trained "
                              f"({', '.join(self.models)})")
        check_seeds(self.seeds)
        check_seed(self.seed, "seed")
        check_int(self.cars, "cars", 1, 4096)
        check_int(self.stride, "stride", 1, 1000)
        check_int(self.test_per_class, "test_per_class", 1, 100_000)
        if self.epochs is not None:
            check_int(self.epochs, "epochs", 1, 100_000)
        keep_rule(self.rule)
        check_probability(self.dagger_beta, "dagger_beta")  # whoever drives: loop.json keeps it
        object.__setattr__(self, "_driver_policy", driver(self.driver, beta=self.dagger_beta))
        if not self.safety_px > 0:
            raise ConfigError(f"safety_px = {self.safety_px!r}: expected a positive number of pixels")
        check_int(self.rehearsal, "rehearsal", 0, 1_000_000)
        check_int(self.max_collect_steps, "max_collect_steps", 1, 100_000_000)
        check_int(self.max_visits_per_sample, "max_visits_per_sample", 1, 1_000_000)
        if self.car not in CARS:
            raise ConfigError(f"car = {self.car!r}: expected one of {', '.join(CARS)}")
        if self.car == "qemu":
            if self.cars != 1:
                raise ConfigError(f"cars = {self.cars}: the emulated car (car = 'qemu') is one car; use --cars 1")
            if self.driver != "expert":
                raise ConfigError(f"driver = {self.driver!r}: the emulated car collects with the expert driving "
                                  "(the paper's set-up)")
            if self.rule not in DEVICE_RULES:
                raise ConfigError(f"rule = {self.rule!r}: the emulated car's controller applies "
                                  f"{', '.join(DEVICE_RULES)} (the random rule needs the PC's generator)")
        if self.expert is not None and self.expert.input != "raw":
            raise ConfigError(f"expert.input = {self.expert.input!r}: the loop's expert reads the car's raw lines "
                              "(a calibration fitted with --raw)")

    @property
    def drive(self) -> DriveConfig:
        """How the collections' and the wheel test's expert drives: :attr:`expert` (or the default) under
        the default auto-exposure."""
        return DriveConfig() if self.expert is None else DriveConfig(cva=self.expert)

    @property
    def driver_policy(self) -> Driver:
        """The driver object that ``driver`` and ``dagger_beta`` name (:mod:`tinydrive.car.drivers`)."""
        return self._driver_policy

    def to_json(self) -> dict[str, Any]:
        """Return the configuration as JSON-ready data."""
        return json.loads(json.dumps(asdict(self)))


@dataclass
class _Run:
    """What every point of a run reads: the manifest and sample store, the generated sets and tests, the initial set."""

    manifest: dict[str, Any]
    store: SampleStore
    sets: dict[str, Path]
    tests: dict[str, Any]
    initial: Dataset


@dataclass
class _Collection:
    """One collection between its steps: what it is given, and where it stands (``stored``: the store's count)."""

    index: int  # the point's index in the schedule
    point: Point
    store: SampleStore
    target: int  # the store's count at which the collection ends
    deployed: Callable[[np.ndarray], np.ndarray]  # the deployed student's int8 logits
    rule: KeepRule
    world_config: WorldConfig
    number: int  # the run's k-th collection (1 for the first): DAgger's share
    policy: Driver
    position: CollectPosition
    stored: int
    earlier: int  # the samples of the points before this one
    wanted: int  # this point's share of the target
    bound: int  # the frames it may visit (max_visits_per_sample per wanted sample)
    update: Callable[..., None] = lambda *args: None  # the progress bar


def _slug(index: int, point: Point) -> str:
    safe = "".join(c if c.isalnum() or c in "-_" else "" for c in point.name.replace("+", "plus-").replace("%", "pc"))
    return f"{index:02d}-{safe or 'point'}"


class ImitationLoop:
    """Runs a :class:`LoopSchedule` into a run directory (see the module docstring).

    Raises:
        RunError: ``out`` holds something else, or (``resume``) no loop run or
            one made with another configuration (the differences named).
    """

    def __init__(self, out: str | Path, config: LoopConfig | None = None, schedule: LoopSchedule | None = None,
                 resume: bool = False, data: list[Path] | None = None, progress: bool = True,
                 on_stage: Callable[[str], None] | None = None, sets_from: str | Path | None = None):
        self.out = Path(out)
        # another loop run of the same scenario (schedule, seed, test size): its generated sets are copied
        # instead of generated again (they would be the same: generation is deterministic in these)
        self.sets_from = Path(sets_from) if sets_from is not None else None
        self.config = config or LoopConfig()
        self.schedule = schedule or LoopSchedule()
        self.data = [Path(p) for p in (data or [])]
        self.progress = progress
        self.on_stage = on_stage or (lambda text: log.info("%s", text))
        self.resume = resume
        self._car = None  # the emulated car (car = "qemu"), booted at the first collection

    # -- the manifest ------------------------------------------------------

    def _start_manifest(self) -> dict[str, Any]:
        mine = {"config": self.config.to_json(), "schedule": self.schedule.to_json(),
                "data": [str(p) for p in self.data]}
        manifest, _resumed = open_run_folder(self.out, LOOP_RUN, mine, resume=self.resume, read=self._read_stored,
                                             initial={"points": [], "expert": {}})
        return manifest

    def _read_stored(self, out: Path) -> dict[str, Any]:
        """The stored manifest, its configuration as this tinydrive compares it: a field added since the run was
        started is its default, and the bounds on a collection are this run's (they decide only when it gives
        up, never which samples it keeps: a resume may raise them, and a stopped collection goes on)."""
        manifest = read_manifest(out)
        manifest["config"] = stored_config(manifest, out).to_json()
        manifest["config"].update({k: self.config.to_json()[k] for k in STOP_BOUNDS})
        return manifest

    def _save(self, manifest: dict[str, Any]) -> None:
        write_json(self.out / LOOP_JSON, manifest)

    # -- sets --------------------------------------------------------------

    def _copied(self, config: GenerateConfig, out: Path) -> bool:
        """Copy the set of the same configuration from ``sets_from``, if it holds one; return whether it did."""
        if self.sets_from is None:
            return False
        source = self.sets_from / "sets" / out.name
        stored = json.loads((source / "generate.json").read_text()) if (source / "generate.json").is_file() \
            else {}
        if stored.get("config") != json.loads(json.dumps(asdict(config))):  # as generate() records it
            return False
        _copy_set(source, out)
        return True

    def _generate_all(self, sets: dict[Path, GenerateConfig]) -> None:
        """Generate ``sets`` (folder -> configuration), two at a time on a machine of two cores or more: a
        set's generation runs on one core, and each set depends only on its configuration."""
        if len(sets) <= 1 or (os.cpu_count() or 1) < 2:
            for out, config in sets.items():
                with task_progress(self.progress, f"generating {out.name}") as update:
                    generate(config, out, on_progress=update)
            return
        with epoch_progress(self.progress, f"generating {len(sets)} sets, two at a time", total=len(sets)) as bar:
            run_parallel([(_generate_once, (config, out), {}) for out, config in sets.items()], workers=2,
                         on_done=lambda _index: bar.advance())

    def _sets(self) -> dict[str, Path]:
        sch, cfg = self.schedule, self.config
        initial_world = sch.initial.world()
        wanted = {
            "initial": ("the initial set", GenerateConfig(
                exposure_ms=sch.initial_exposure_ms, per_class=sch.initial_per_class,
                test_per_class=cfg.test_per_class, seed=cfg.seed + 1, world=initial_world)),
            "deployment-test": ("the deployment test set", GenerateConfig(
                exposure_ms=sch.initial_exposure_ms, per_class=1, test_per_class=cfg.test_per_class,
                seed=cfg.seed + 2, world=sch.deployment.world())),
            # The paper's Dset-2.0 and Dset-1.5 were recorded in the same lab as Dset-1.0: so are these.
            **{name: (f"the initial session's {exposure} ms set", GenerateConfig(
                exposure_ms=exposure, per_class=sch.initial_per_class, test_per_class=cfg.test_per_class,
                seed=cfg.seed + offset, world=initial_world))
               for name, exposure, offset in (("sim-2.0", 2.0, 3), ("sim-1.5", 1.5, 4))},
        }
        paths = {name: self.out / "sets" / name for name in wanted}
        missing = {name: config for name, (what, config) in wanted.items()
                   if not (paths[name] / "generate.json").is_file() and not self._copied(config, paths[name])}
        for name in missing:
            self.on_stage(f"generating {wanted[name][0]}")
        self._generate_all({paths[name]: config for name, config in missing.items()})
        paths["sim-1.0"] = paths["initial"]
        return paths

    def _tests(self, sets: dict[str, Path]) -> dict[str, Any]:
        quiet = LoadConfig(cache=False)
        tests = {"deployment": load_dataset(sets["deployment-test"], quiet).split("test"),
                 "sim-1.0": load_dataset(sets["sim-1.0"], quiet).split("test"),
                 "sim-2.0": load_dataset(sets["sim-2.0"], quiet).split("test")}
        for path in self.data:
            dataset = load_dataset(path)
            tests[dataset.name] = dataset.split("test")
        return tests

    # -- one point ---------------------------------------------------------

    def _train(self, dataset: Dataset, folder: Path, record: dict[str, Any] | None = None) -> dict[str, float]:
        cfg = self.config
        seconds = {"train": 0.0, "quantize": 0.0}
        schedule = Schedule() if cfg.epochs is None else Schedule(epochs=cfg.epochs)
        calibration = Dataset(dataset.name, {"training": dataset.split("training")}, dataset.sources)
        for model in cfg.models:
            run_dir, int8_dir = folder / model, folder / f"{model}-int8"
            start = time.perf_counter()
            train_config = TrainConfig(model=model, seeds=cfg.seeds, schedule=schedule,
                                       augment=AugmentConfig.preset("line" if cfg.augment else "none"))
            first = folder / f"{model}{AT_CHANCE_SUFFIX}"
            if cfg.redraw_at_chance and not first.is_dir() and not run_dir.exists():
                self._trained_before(first, train_config, dataset)  # the source loop's own first training
            # this point's first training, when it ended at chance: its seeds at chance
            first_chance = load_run(first).seeds_at_chance() if first.is_dir() else None
            if first_chance is not None:
                train_config = replace(train_config, seeds=_redrawn(cfg.seeds, first_chance))
            run = self._fit(run_dir, train_config, dataset)
            if cfg.redraw_at_chance and first_chance is None and (chance := run.seeds_at_chance()):
                seeds = _redrawn(cfg.seeds, chance)
                self.on_stage(f"{folder.name}/{model}: seed(s) {', '.join(map(str, chance))} ended the training at "
                              f"chance; training again with seeds {', '.join(map(str, seeds))} (the first training "
                              f"kept in {first.name})")
                run_dir.rename(first)
                first_chance = chance
                run = self._fit(run_dir, replace(train_config, seeds=seeds), dataset)
            if first_chance is not None and record is not None:
                record.setdefault("redrawn", {})[model] = {
                    "seeds_at_chance": {str(k): v for k, v in first_chance.items()},
                    "seeds": list(run.seeds), "still_at_chance": sorted(run.seeds_at_chance())}
            seconds["train"] += time.perf_counter() - start
            start = time.perf_counter()
            if not (int8_dir / "quant.json").is_file():
                quantize_run(run, calibration, QuantConfig(scheme="tflite"), int8_dir)
            elif load_quant_run(int8_dir).seeds != run.seeds:
                raise RunError(f"{printable(str(int8_dir))}: quantizes seeds {load_quant_run(int8_dir).seeds}, not "
                               f"the seeds {run.seeds} of {printable(str(run_dir))}; remove it and resume")
            seconds["quantize"] += time.perf_counter() - start
        return seconds

    def _fit(self, run_dir: Path, config: TrainConfig, dataset: Dataset) -> Run:
        """The training ``config`` in ``run_dir``: as it is when complete, copied from the source loop when that
        holds the same training, resumed when interrupted, else trained."""
        if (run_dir / "run.json").is_file() and load_run(run_dir).complete:
            run = load_run(run_dir)
            if run.seeds != list(config.seeds):
                raise RunError(f"{printable(str(run_dir))}: a training of seeds {run.seeds}, where this point trains "
                               f"seeds {list(config.seeds)}; remove it and resume")
            return run
        if not run_dir.exists() and self._trained_before(run_dir, config, dataset):
            return load_run(run_dir)
        return Trainer(config, dataset, run_dir, resume=(run_dir / "run.json").is_file(),
                       progress=self.progress).fit()

    def _trained_before(self, run_dir: Path, config: TrainConfig, dataset: Dataset) -> bool:
        """Copy the same training from the loop the sets came from (``sets_from``), if it holds one
        (:func:`~tinydrive.train.trainer.same_training`); return whether it did. The demo's rule loops so
        take the points before their first collection from the main loop instead of training them again."""
        if self.sets_from is None:
            return False
        source = self.sets_from / run_dir.relative_to(self.out)
        if not same_training(source, config, dataset):
            return False
        _copy_set(source, run_dir, hard_links=False)
        self.on_stage(f"{run_dir.parent.name}/{run_dir.name}: the same training as {printable(str(source))}, copied")
        return True

    def _evaluate(self, folder: Path, tests: dict[str, Any]) -> dict[str, Any]:
        accuracy: dict[str, dict[str, Any]] = {name: {} for name in tests}
        for model in self.config.models:
            floats = load_run(folder / model).load_models()
            int8 = load_quant_run(folder / f"{model}-int8").load_models()
            # the int8 students through their generated C compiled for the host: the engine's logits, bit for
            # bit (tinydrive.deploy.host), several times faster on these test sets
            predictors = {"float": [m.predict for m in floats.values()],
                          "int8": [_predict_states(int8_predictor(m)) for m in int8.values()]}
            for name, split in tests.items():
                accuracy[name][model] = {
                    kind: seed_summary([float((predict(split.lines) == split.states).mean()) for predict in ps])
                    for kind, ps in predictors.items()}
        return accuracy

    def _collect(self, index: int, point: Point, store: SampleStore, target: int, deployed_dir: Path,
                 record: dict[str, Any], manifest: dict[str, Any]) -> None:
        """Keep frames until the store holds ``target`` samples, from where the store says the collection stands.

        Every batch is committed with the position it brings the collection to
        (:class:`~tinydrive.loop.store.CollectPosition`). Sessions are deterministic in their seed, so
        a resumed collection drives its session again from the start, looks again only at the frames
        after the committed position, and ends with the samples, in the order and with the counts, of
        an uninterrupted one.

        Raises:
            CollectionError: the rate so far cannot reach the target within the bound of
                ``max_visits_per_sample`` frames per wanted sample, or ``max_collect_steps``.
            RunError: the store holds samples of this point but no position (an older run).
        """
        collection = self._start_collection(index, point, store, target, deployed_dir, record)
        if collection is None:
            return
        with task_progress(self.progress, "collecting") as bar:
            collection.update = bar or collection.update
            collection.update(point.name, collection.stored, target)
            while collection.stored < target:
                self._drive_session(collection)
                self._publish(collection, record)
                self._save(manifest)
        self._publish(collection, record)

    def _start_collection(self, index: int, point: Point, store: SampleStore, target: int, deployed_dir: Path,
                          record: dict[str, Any]) -> _Collection | None:
        """Return the collection of ``point`` where the store says it stands; None if an older tinydrive finished it.

        Raises:
            RunError: the store holds samples of this point but no position (an older run).
        """
        cfg, sch = self.config, self.schedule
        model = pick_seed(deployed_dir)[1]  # the first seed's
        deployed = int8_predictor(model)  # bit for bit the engine's logits
        rule = keep_rule(cfg.rule)
        world_config = replace(sch.environment_of(point).world(), student_exposure_ms=sch.initial_exposure_ms)
        number = 1 + sum(p.kind == "collect" for p in sch.points[:index])
        policy = cfg.driver_policy
        record["driver"], record["beta"] = policy.name, policy.beta_at(number)
        if cfg.car == "qemu":
            self._deploy_to_car(model, number, record)
        mine = store.count([point.name])
        position = store.position(point.name)
        if position is None and mine and store.count() >= target:
            record["kept"] = mine
            return None  # collected to the end by an older tinydrive (no position kept): nothing left to do
        if position is None:
            if mine:
                raise RunError(f"{printable(str(store.path))}: {mine} samples of point {point.name!r} but no "
                               "record of where their collection stopped (a run of an older tinydrive); it cannot "
                               "be resumed exactly: start a new run")
            position = CollectPosition()
        stored = store.count()  # counted once, then kept in the collection: no query per fleet step
        earlier = stored - mine  # the samples of the points before this one
        wanted = max(0, target - earlier)  # this point's share of the target
        return _Collection(index=index, point=point, store=store, target=target, deployed=deployed, rule=rule,
                           world_config=world_config, number=number, policy=policy, position=position,
                           stored=stored, earlier=earlier, wanted=wanted,
                           bound=max(cfg.max_visits_per_sample * wanted, MIN_VISITS_BOUND))

    def _deploy_to_car(self, model, version: int, record: dict[str, Any]) -> None:
        """Boot the emulated car with ``model`` (the first time) or push ``model`` over the link into the
        accelerator's inactive slot as ``version``; record the transfer and the accelerator's STATUS.

        Raises:
            CollectionError: the accelerator refused the model or the car did not boot (the reason recorded
                in the point's record as ``car.refused``: the phase is not pushed, nothing is collected).
        """
        from tinydrive.car.firmware import ControllerSettings
        from tinydrive.car.qemu import QemuCar

        cfg = self.config
        try:
            if self._car is None:
                settings = ControllerSettings(driver="expert", rule=cfg.rule, stride=cfg.stride, drive=cfg.drive)
                self._car = QemuCar(model, settings, version=version).__enter__()
                transfer = self._car.transfers[-1]
            else:
                transfer = self._car.push(model, version)
            status = self._car.status()
        except TinydriveError as exc:
            record["car"] = {"pushed": False, "version": version, "refused": str(exc)}
            raise CollectionError(f"the emulated car: the student of this phase was not deployed: {exc}") from None
        record["car"] = {"pushed": True, "version": version, "transfer": transfer.to_json(),
                         "status": {"active_slot": status.active_slot, "active_version": status.active_version,
                                    "other_version": status.other_version}}
        if status.active_version != version:
            record["car"]["pushed"] = False
            raise CollectionError(f"the emulated car runs version {status.active_version} after the update to "
                                  f"{version}")

    def _publish(self, collection: _Collection, record: dict[str, Any]) -> None:
        """Copy where the collection stands into its point's record (the manifest is saved by the caller)."""
        position = collection.position
        record["visited"], record["off_track"] = position.visited, position.off_track
        if collection.policy.needs_student:
            record["student_frames"] = position.student_frames
        record["collect_sessions"] = position.sessions
        record["kept"] = collection.store.count([collection.point.name])

    def _drive_session(self, collection: _Collection) -> None:
        """Drive the session the collection stands at, from its start, and look at its frames not looked at yet.

        Raises:
            CollectionError: judged before a fresh session, the collection cannot reach its target in bound.
        """
        cfg, position = self.config, collection.position
        if position.frame < 0:  # judged where an uninterrupted run judges it: before a session
            self._check_bounds(collection)
        session = position.session
        seed = int(cfg.seed * 1_000_003 + collection.index * 10_007 + session)
        world = VectorWorld(cfg.cars, collection.world_config, seed=seed)
        if cfg.car == "qemu":
            from tinydrive.car.qemu import QemuDrive

            drive = QemuDrive(self._car, world)
        else:
            drive = drive_for(collection.policy, world, collection.deployed, collection.number,
                              safety_px=cfg.safety_px, seed=seed, config=cfg.drive)
        step = drive.reset()
        looked = position.frame  # a resumed session: the frames up to here are counted and stored
        for t in range(SESSION_STEPS):
            if collection.stored >= collection.target:
                break
            if t % cfg.stride == 0 and t > looked:
                if cfg.car == "qemu":
                    self._look_car(collection, drive, step, seed, t)
                else:
                    self._look(collection, step, session, seed, t)
            step = drive.step()
        if collection.stored < collection.target:  # the session ran to its end: the next one starts afresh
            position.session, position.frame = session + 1, -1
            collection.store.save_position(collection.point.name, position)

    def _look(self, collection: _Collection, step: DriveStep, session: int, seed: int, t: int) -> None:
        """Look at frame ``t`` of the session: count it, and store the frames the rule keeps (up to the target)."""
        cfg, position, frame = self.config, collection.position, step.frame
        if step.student_logits is None:  # the expert drives: the student is asked here
            lines = apply_published_lut(frame.student)
            logits = collection.deployed(lines)
        else:  # the student was asked while driving
            lines, logits = step.student_lines, step.student_logits
        student = logits.argmax(axis=1)
        driver_names = who_drove(step.expert_drives, cfg.cars)
        if step.expert_drives is not None:
            position.student_frames += int((~step.expert_drives).sum())
        position.off_track += int(frame.off_track.sum())
        margin = int8_margin(logits)
        # one generator per frame: a resumed session draws what an uninterrupted one drew
        rng = np.random.default_rng([cfg.seed, collection.index, session, t])
        keep = collection.rule(student, step.expert_state, margin, rng) & ~frame.off_track
        position.visited += int((~frame.off_track).sum())
        position.frame = t
        chosen = np.flatnonzero(keep)[:max(0, collection.target - collection.stored)]
        if not chosen.size:
            return
        batch = SampleBatch(lines=lines, expert_state=step.expert_state, student_state=student, truth=frame.truth,
                            confidence=margin.astype(np.float64), driver=driver_names, car=np.arange(cfg.cars),
                            step=np.full(cfg.cars, t), exposure_ms=frame.student_exposure_ms,
                            expert_exposure_ms=frame.expert_exposure_ms, light_dn_per_ms=frame.light_dn_per_ms)
        collection.stored += collection.store.add(collection.point.name, seed, batch.select(chosen), position)
        collection.update(collection.point.name, collection.stored, collection.target)

    def _look_car(self, collection: _Collection, drive, step: DriveStep, seed: int, t: int) -> None:
        """Frame ``t`` of the emulated car's session: count it, and store the SAMPLEs its controller sent for
        it (kept on the device by the rule; the world adds what only it knows), up to the target."""
        position, frame = collection.position, step.frame
        received = [r for r in drive.samples if r.step == t]
        drive.samples = [r for r in drive.samples if r.step > t]
        position.off_track += int(frame.off_track.sum())
        position.visited += int((~frame.off_track).sum())
        position.frame = t
        kept = [r for r in received if not r.off_track][:max(0, collection.target - collection.stored)]
        if not kept:
            return
        batch = samples_batch(kept)
        collection.stored += collection.store.add(collection.point.name, seed, batch, position)
        collection.update(collection.point.name, collection.stored, collection.target)

    def _check_bounds(self, collection: _Collection) -> None:
        """Give up, before another session, on a collection past ``max_collect_steps`` or whose rate cannot reach it.

        Raises:
            CollectionError: naming the point and the bound.
        """
        cfg, point, position = self.config, collection.point, collection.position
        self._check_rate(point, position, collection.stored - collection.earlier, collection.wanted,
                         collection.bound)
        if position.session * SESSION_STEPS >= cfg.max_collect_steps:
            raise CollectionError(f"point {point.name!r}: {collection.stored} of {collection.target} samples after "
                                  f"{position.session * SESSION_STEPS} fleet steps, the bound "
                                  f"(max_collect_steps = {cfg.max_collect_steps})")

    def _check_rate(self, point: Point, position: CollectPosition, kept: int, wanted: int, bound: int) -> None:
        """Give up, before another session, on a collection whose rate so far cannot reach its target in bound.

        Raises:
            CollectionError: naming the point, the frames visited and kept, the rate and the bound.
        """
        if position.visited == 0 or kept >= wanted:
            return
        rate = kept / position.visited
        needed = position.visited + (wanted - kept) / rate if rate > 0 else float("inf")
        if position.visited < bound and needed <= bound:
            return
        at_rate = f"need about {needed:,.0f} frames visited" if rate > 0 else "are never reached"
        raise CollectionError(
            f"point {point.name!r}: the rule {self.config.rule!r} kept {kept:,} of {position.visited:,} frames "
            f"visited in {position.sessions} session(s) (rate {100 * rate:.3f} %): at this rate the {wanted:,} "
            f"samples wanted {at_rate}, and the bound is {bound:,} (max_visits_per_sample = "
            f"{self.config.max_visits_per_sample} frames per sample wanted); the deployed student and this rule do "
            "not find enough frames here: another rule or a longer training would, or a larger bound "
            "(`tinydrive loop --resume RUN --max-visits-per-sample N` continues from here)")

    # -- the whole loop ----------------------------------------------------

    def run(self) -> dict[str, Any]:
        """Run (or continue) every point; return the manifest (also in ``loop.json``)."""
        with claim_folder(self.out):
            manifest = self._start_manifest()
            # The store is made with the run, before anything else: missing later, it was lost (every
            # collected sample was in it), and an empty one in its place would quietly start over.
            made = bool(manifest.get("samples_created")) or any(p.get("kind") == "collect"
                                                                  for p in manifest["points"])
            with SampleStore(self.out / SAMPLES, create=not made) as store:
                self._check_store(manifest, store)
                try:
                    return self._run(manifest, store)
                finally:
                    if self._car is not None:
                        self._car.__exit__()
                        self._car = None

    def _check_store(self, manifest: dict[str, Any], store: SampleStore) -> None:
        """Check the run's sample store, and record in the manifest that it was made.

        Raises:
            RunError: the store is damaged (the file named).
        """
        store.check()
        if not manifest.get("samples_created"):
            manifest["samples_created"] = True
            self._save(manifest)

    def _run(self, manifest: dict[str, Any], store: SampleStore) -> dict[str, Any]:
        """Every point of the schedule not complete yet, with the run's store open."""
        sets = self._sets()
        tests = self._tests(sets)
        manifest["expert"] = {name: json.loads((sets[folder] / "generate.json").read_text())["expert_agreement"]["test"]
                              for name, folder in (("deployment", "deployment-test"), ("sim-1.0", "sim-1.0"),
                                                   ("sim-2.0", "sim-2.0"))}
        self._save(manifest)
        run = _Run(manifest, store, sets, tests, load_dataset(sets["initial"], LoadConfig(cache=False)))
        by_name = {p["name"]: p for p in manifest["points"]}
        previous: Path | None = None  # the last point's deployed int8 models
        for index, point in enumerate(self.schedule.points):
            folder = self.out / "points" / _slug(index, point)
            record = self._point_record(manifest, by_name, point, folder)
            if record["status"] != "complete":
                dataset = self._training_set(run, index, point, record, previous)
                self._train_point(run, point, record, dataset, folder)
            previous = folder / f"{self.config.deployed}-int8"
        return manifest

    def _point_record(self, manifest: dict[str, Any], by_name: dict[str, dict[str, Any]], point: Point,
                      folder: Path) -> dict[str, Any]:
        """Return the point's record in the manifest, added (and saved) if the point had not started."""
        record = by_name.get(point.name)
        if record is None:
            record = {"name": point.name, "kind": point.kind, "folder": str(folder.relative_to(self.out)),
                      "status": "running", "seconds": {}, "visited": 0, "kept": 0}
            manifest["points"].append(record)
            by_name[point.name] = record
            self._save(manifest)  # the point is known from its start (loop export reads it)
        return record

    def _training_set(self, run: _Run, index: int, point: Point, record: dict[str, Any],
                      previous: Path | None) -> Dataset:
        """Return what the point trains on; a collection point collects its samples first.

        Raises:
            RunError: a collection point with no earlier point's student to deploy.
            CollectionError: the collection stopped (recorded in the point's record).
        """
        if point.kind == "initial":
            return run.initial
        if point.kind == "dset-all":
            return combine([load_dataset(run.sets[k], LoadConfig(cache=False))
                            for k in ("sim-2.0", "sim-1.5", "sim-1.0")], "sim-Dset-All")
        if previous is None:
            raise RunError(f"point {point.name!r}: no earlier point trained a student to deploy")
        self._collect_point(run, index, point, record, previous)
        parts = [run.initial, run.store.dataset(name="loop-samples")]
        if self.config.rehearsal:
            parts.append(rehearsal_buffer([load_dataset(run.sets[k], LoadConfig(cache=False))
                                           for k in ("sim-2.0", "sim-1.5")],
                                          self.config.rehearsal, self.config.seed))
            record["rehearsal"] = self.config.rehearsal
        return combine(parts, f"initial+{point.name}")

    def _collect_point(self, run: _Run, index: int, point: Point, record: dict[str, Any], previous: Path) -> None:
        """Collect the point's samples with ``previous``'s student deployed, timed, and record their label accuracy.

        Raises:
            CollectionError: the collection stopped (the point recorded as stopped, and why).
        """
        seconds, store = record["seconds"], run.store
        target = round(point.target * len(run.initial.split("training")))
        self.on_stage(f"{point.name}: collecting to {target} samples "
                      f"({store.count()} so far; rule {self.config.rule})")
        start = time.perf_counter()
        try:
            self._collect(index, point, store, target, previous, record, run.manifest)
        except CollectionError as exc:  # recorded, so that reports can say which point stopped and why
            record["status"], record["stopped"] = "stopped", str(exc)
            seconds["collect"] = seconds.get("collect", 0.0) + time.perf_counter() - start
            self._save(run.manifest)
            raise
        record.pop("stopped", None)
        record["status"] = "running"
        seconds["collect"] = seconds.get("collect", 0.0) + time.perf_counter() - start
        if self._car is not None and isinstance(record.get("car"), dict):
            # the controller's own counters since the car booted: frames lost to its watchdog, refusals by reason
            record["car"]["controller"] = self._car.controller_status()
        mine = store.read([point.name])
        # how often the expert's label (what the student learns) is the map's truth
        record["label_accuracy"] = float((mine.expert_state == mine.truth).mean()) if len(mine) else None

    def _train_point(self, run: _Run, point: Point, record: dict[str, Any], dataset: Dataset, folder: Path) -> None:
        """Train, quantize and evaluate the point's students on ``dataset``; the point is then complete."""
        cfg, seconds = self.config, record["seconds"]
        record["training_rows"] = len(dataset.split("training"))
        self._save(run.manifest)
        self.on_stage(f"{point.name}: training {', '.join(cfg.models)} x "
                      f"{len(cfg.seeds)} seeds on {record['training_rows']} lines")
        seconds.update(self._train(dataset, folder, record))
        start = time.perf_counter()
        record["accuracy"] = self._evaluate(folder, run.tests)
        seconds["evaluate"] = time.perf_counter() - start
        record["discovery_rate"] = record["kept"] / record["visited"] if record.get("visited") else None
        record["status"] = "complete"
        self._save(run.manifest)
        deployed = record["accuracy"]["deployment"][cfg.deployed]["int8"]
        self.on_stage(f"{point.name}: done in {sum(seconds.values()):.0f} s ("
                      + ", ".join(f"{k} {v:.0f} s" for k, v in seconds.items())
                      + f"); {cfg.deployed} int8 on the deployment test "
                      f"{100 * deployed['mean']:.1f} +- {100 * deployed['std']:.1f} % ("
                      f"{'the default expert' if cfg.expert is not None else 'expert'} "
                      f"{100 * run.manifest['expert']['deployment']:.1f} %)")

def _redrawn(seeds: tuple[int, ...], at_chance: dict[int, Any]) -> tuple[int, ...]:
    """``seeds`` with each seed of ``at_chance`` drawn again: + :data:`REDRAW_OFFSET` (again, until it is
    not one of the others), modulo the seeds' range."""
    out: list[int] = []
    for seed in seeds:
        if seed in at_chance:
            seed = (seed + REDRAW_OFFSET) % (MAX_SEED + 1)
            while seed in seeds or seed in out:
                seed = (seed + REDRAW_OFFSET) % (MAX_SEED + 1)
        out.append(seed)
    return tuple(out)


def _generate_once(config: GenerateConfig, out: Path) -> None:
    """:func:`generate` ``out``, unless it is there already (a worker finished it before its pool broke)."""
    if not (out / "generate.json").is_file():
        generate(config, out)


def _predict_states(logits_of: Callable[[np.ndarray], np.ndarray]) -> Callable[[np.ndarray], np.ndarray]:
    """The states (argmax, the engine's first-maximum rule) of a logits function."""
    return lambda lines: logits_of(lines).argmax(axis=1)


def _copy_set(source: Path, out: Path, hard_links: bool = True) -> None:
    """Copy a generated set or a run (hard links where the filesystem allows, unless not ``hard_links``) through
    the staged writer that :func:`generate` uses: killed half-way, what is left is refused by the reader and
    removed by a rerun."""
    import os
    import shutil

    from tinydrive.storage import staged_directory

    def link(src: str, dst: str) -> None:
        try:
            os.link(src, dst)
        except OSError:
            shutil.copy2(src, dst)

    with staged_directory(out) as staged:
        shutil.copytree(source, staged, copy_function=link if hard_links else shutil.copy2, dirs_exist_ok=True)


def rehearsal_buffer(datasets: list[Dataset], size: int, seed: int = 0) -> Dataset:
    """Return a class-balanced draw of ``size`` training rows from ``datasets`` (the rehearsal buffer).

    Each state gets ``size // 7`` rows (the first ``size % 7`` states one more),
    drawn without replacement; a state with fewer rows gives all it has.
    """
    merged = combine(datasets, "rehearsal")
    pool = merged.split("training")
    rng = np.random.default_rng([seed, size])
    picked = []
    for state in range(NUM_STATES):
        rows = np.flatnonzero(pool.states == state)
        want = size // NUM_STATES + (1 if state < size % NUM_STATES else 0)
        picked.append(rng.choice(rows, size=min(want, len(rows)), replace=False))
    chosen = np.sort(np.concatenate(picked))
    return Dataset("rehearsal", {"training": pool.select(chosen)},
                   [{**source, "rehearsal_rows": int(chosen.size)} for source in merged.sources])


def read_manifest(out: str | Path) -> dict[str, Any]:
    """Return the checked ``loop.json`` of a loop run directory.

    Every field a reader uses (``loop --resume``, ``loop report``, ``loop export``, ``loop wheel``, the demo's
    report) is checked once here: the configuration is a valid :class:`LoopConfig`, the schedule a valid
    :class:`~tinydrive.loop.schedule.LoopSchedule`, ``points`` a list of point records (name, kind, status,
    folder inside the run, counts, seconds, rates) and every complete point's accuracy table nested as the
    report reads it (test set -> network -> float/int8 -> mean, std, per_seed).

    Raises:
        RunError: missing, not JSON, not a loop run, or a field of the wrong type or out of range (file and
            field named).
    """
    path = Path(out) / LOOP_JSON
    where = printable(str(path))
    manifest = read_format_json(path, LOOP_FORMAT, f"{printable(str(out))}: no {LOOP_JSON}; not a directory "
                                "written by `tinydrive loop`")
    top = Fields(manifest, where, RunError)
    config = _manifest_config(top)
    try:
        schedule_from_json(top.get("schedule", {}), f"{where}: schedule")
    except ConfigError as exc:
        raise RunError(str(exc)) from None
    if "samples_created" in manifest and not isinstance(manifest["samples_created"], bool):
        raise top.fail("samples_created", manifest["samples_created"], "true or false")
    data = top.items("data", default=[])
    if not all(isinstance(p, str) for p in data):
        raise top.fail("data", data, "a list of dataset paths")
    expert = top.mapping("expert", default={})
    for test in expert.data:
        expert.number(test, 0.0, 1.0)
    names = []
    for i, record in enumerate(top.items("points")):
        names.append(_check_point(Fields(record, where, RunError, f"points[{i}]"), config))
    if len(set(names)) != len(names):
        raise top.fail("points", names, "points of distinct names")
    return manifest


#: The test sets every point of a loop is scored on (``ImitationLoop._tests``; ``--data`` adds more).
_LOOP_TESTS = ("deployment", "sim-1.0", "sim-2.0")


def stored_config(manifest: dict[str, Any], out: str | Path) -> LoopConfig:
    """The configuration of a loop run's manifest (:func:`read_manifest`'s, of the run in ``out``): its fields,
    and for a field added since the run was started the default, or what a loop did before the field
    (:data:`BEFORE_THE_FIELD`).

    Raises:
        RunError: a field of the wrong type or out of range (file and field named).
    """
    return _manifest_config(Fields(manifest, printable(str(Path(out) / LOOP_JSON)), RunError))


def _manifest_config(top: Fields) -> LoopConfig:
    """Return loop.json's ``config`` as a :class:`LoopConfig` (absent fields: the defaults, or what a loop did
    before the field, :data:`BEFORE_THE_FIELD`), types checked."""
    stored = top.mapping("config")
    kinds = {f.name: f.type for f in dataclass_fields(LoopConfig)}
    values: dict[str, Any] = {}
    for key, value in stored.data.items():
        kind = kinds.get(key)
        if kind is None:
            raise RunError(f"{top.where}: unknown field {printable(repr('config.' + str(key)))[:80]}; expected one of "
                           f"{', '.join(kinds)}")
        if kind.startswith("tuple["):
            item = str if "str" in kind else int
            if not isinstance(value, list) or not all(isinstance(v, item) and not isinstance(v, bool) for v in value):
                raise stored.fail(key, value, f"a list of {'names' if item is str else 'integers'}")
            value = tuple(value)
        elif kind == "bool":
            if not isinstance(value, bool):
                raise stored.fail(key, value, "true or false")
        elif kind == "str":
            value = stored.text(key)
        elif kind == "float":
            value = stored.number(key)
        elif kind == "CVAConfig | None":
            value = None if value is None else _stored_expert(value, top.where)
        elif value is not None or "None" not in kind:
            value = stored.integer(key)
        values[key] = value
    try:
        return LoopConfig(**{**BEFORE_THE_FIELD, **values})
    except TinydriveError as exc:
        raise RunError(f"{top.where}: field 'config': {exc}") from None


def _stored_expert(value: Any, where: str) -> CVAConfig:
    """loop.json's ``config.expert``: a CVA configuration (:meth:`CVAConfig.to_json`), an object of its fields
    (never a path: the run's expert is kept in the run, not read from a file beside it)."""
    if not isinstance(value, dict) or "cva" in value:
        shown = json.dumps(value)
        shown = printable(shown) if len(shown) <= 200 else f"a {type(value).__name__} of {len(shown)} characters"
        raise RunError(f"{where}: field 'config.expert' = {shown}: expected an object of the expert's fields "
                       "(CVAConfig) or null")
    try:
        return CVAConfig.from_json(value, f"{where}: field 'config.expert'")
    except ConfigError as exc:
        raise RunError(str(exc)) from None


def _check_point(point: Fields, config: LoopConfig) -> str:
    """Check one record of loop.json's ``points`` (what the loop, its report and export read); return its name."""
    name = point.text("name")
    point.text("kind", POINT_KINDS)
    status = point.text("status", ("running", "complete", "stopped"))
    if status == "stopped":
        point.text("stopped")  # why the collection stopped (CollectionError)
    folder = point.text("folder")
    if Path(folder).is_absolute() or ".." in Path(folder).parts:
        raise point.fail("folder", folder, "a folder inside the run (points/NN-NAME)")
    seconds = point.mapping("seconds")
    for stage in seconds.data:
        seconds.number(stage, 0.0)
    for key in ("visited", "kept", "training_rows", "collect_sessions", "student_frames", "off_track", "rehearsal"):
        if key in point.data:
            point.integer(key, 0)
    for key, high in (("discovery_rate", None), ("label_accuracy", 1.0), ("beta", 1.0)):
        if point.data.get(key) is not None:  # discovery_rate: above 1 in runs resumed by tinydrive before issue 19
            point.number(key, 0.0, high)
    if "driver" in point.data:
        point.text("driver")
    if status == "complete" or "accuracy" in point.data:
        accuracy = point.mapping("accuracy")
        for test in (*_LOOP_TESTS, *(t for t in accuracy.data if t not in _LOOP_TESTS)):
            by_model = accuracy.mapping(test)
            for model in (*config.models, *(m for m in by_model.data if m not in config.models)):
                cell = by_model.mapping(model)
                for kind in ("float", "int8"):
                    summary = cell.mapping(kind)
                    summary.number("mean", 0.0, 1.0)
                    summary.number("std", 0.0, 1.0)
                    per_seed = summary.items("per_seed")
                    if not per_seed or not all(finite_number(v, 0.0, 1.0) for v in per_seed):
                        raise summary.fail("per_seed", per_seed, "a non-empty list of accuracies from 0 to 1")
    return name


def report(manifest: dict[str, Any]) -> dict[str, Any]:
    """Return the figures' data: ``{"points": [{name, visited, kept, seconds, accuracy}], "expert": {...}}``."""
    return {"points": [{k: p.get(k) for k in ("name", "visited", "kept", "discovery_rate", "label_accuracy",
                                              "seconds", "accuracy")}
                       for p in manifest["points"]],
            "expert": manifest.get("expert", {})}


__all__ = ["ImitationLoop", "LoopConfig", "read_manifest", "rehearsal_buffer", "report"]
