"""Sweeps over networks x seeds x training sets, through one executor interface: local processes or a Ray cluster.

A :class:`SweepTask` is pure: its inputs are the published sets' names (with
the SHA-256 of each archive, checked where the task runs), the network, the
seed and the schedule; its output is the run directory (returned as bytes, so
no shared filesystem is needed) and its accuracy on the test sets. The same
tasks therefore give the same results on any executor:

- :class:`LocalExecutor`: in this process (``workers=1``) or in a pool of
  ``workers`` processes;
- :class:`RayExecutor`: ``ray.init(address)`` (``"local"`` starts a Ray
  instance on this machine, ``"auto"`` joins the cluster this machine belongs
  to, anything else is a cluster address); Ray is the ``tinydrive[ray]`` extra.

``run_sweep(tasks, executor, out)`` writes every task's run under
``out/runs/<task>`` and the results to ``out/sweep.json``; tasks already done
there are not run again.

A sweep folder holds one configuration per task name: a task is skipped only
when its stored record (``results[<task>]["task"]`` in ``sweep.json``) has the
same configuration, that is the same training sets, network and seed (its
name), the same effective epochs (``None`` is the ``fast`` schedule's), the same
augmentation, the same test sets (in any order) and the same data in each set it
uses (the archive's SHA-256; a set read from a folder has no hash, so its path
stands for it). A rerun with another configuration of a task already done is
refused before anything runs, naming the task and every differing field
(``task 2.0+1.5/vnn4/seed-0: stored epochs 3, now 5``): nothing stored is
overwritten and ``sweep.json`` never mixes two configurations; another
configuration goes to another ``out``. A stored result whose task record is
missing or malformed, or whose run folder is gone, is refused the same way
(named), never reused.
"""

from __future__ import annotations

import io
import json
import tarfile
import tempfile
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Callable, Protocol

from tinydrive.errors import ConfigError, DatasetError, RunError
from tinydrive.storage import RunFolder, differences, printable, read_format_json, write_json

SWEEP_JSON = "sweep.json"
SWEEP_FORMAT = "tinydrive-sweep/1"
#: A sweep's folder, as :func:`tinydrive.storage.open_run_folder` opens it.
SWEEP_RUN = RunFolder(SWEEP_JSON, SWEEP_FORMAT, "sweep")
#: Seconds a Ray address may take to answer before it counts as not answering.
RAY_CONNECT_TIMEOUT_S = 30


@dataclass(frozen=True)
class SweepTask:
    """One training and its evaluation: pure inputs, a deterministic result.

    Attributes:
        data: the folder holding the published sets (the same path on every node).
        train_sets: published sets whose training splits are combined.
        model, seed: the network and its seed.
        epochs: override the ``fast`` schedule's epochs (None keeps it).
        augment: line-scan augmentation.
        test_sets: published sets whose test splits are evaluated.
        sha256: the archives' SHA-256 by set name, as the driver read them (checked on the node).
    """

    data: str
    train_sets: tuple[str, ...]
    model: str
    seed: int
    epochs: int | None = None
    augment: bool = True
    test_sets: tuple[str, ...] = ("Dset-1.0",)
    sha256: tuple[tuple[str, str], ...] = ()

    @property
    def name(self) -> str:
        """A stable, filesystem-safe name: ``<sets>/<model>/seed-<n>``."""
        return f"{'+'.join(s.replace('Dset-', '') for s in self.train_sets)}/{self.model}/seed-{self.seed}"

    def to_json(self) -> dict[str, Any]:
        """The task as JSON-ready data."""
        return json.loads(json.dumps(asdict(self)))  # tuples as JSON lists


def _sha256_of(path: Path) -> str:
    from tinydrive.storage import file_sha256

    return file_sha256(path) if path.is_file() else "folder"


def make_tasks(data: str | Path, models: tuple[str, ...], seeds: tuple[int, ...], points: list[tuple[str, ...]],
               test_sets: tuple[str, ...] = ("Dset-1.0",), epochs: int | None = None,
               augment: bool = True) -> list[SweepTask]:
    """Every (training sets, network, seed) task, with the archives' hashes read here.

    Raises:
        DatasetError: a published set is missing (named).
        ConfigError: an unknown network, no point, or epochs the ``fast`` schedule refuses.
    """
    from tinydrive.data.published import published_set
    from tinydrive.nets.models import architecture
    from tinydrive.train.schedule import preset
    from tinydrive.validate import check_seeds

    for model in models:
        architecture(model)
    seeds = check_seeds(seeds)  # refused here, not on every node
    # a bad --epochs is refused here, not on every node; the effective number is stored in every task, so that a
    # later tinydrive with another default is seen as another configuration, not taken for this one
    epochs = preset("fast", epochs=epochs).epochs
    if not points:
        raise ConfigError("points: expected at least one training set")
    names = sorted({n for p in points for n in p} | set(test_sets))
    sha = tuple((n, _sha256_of(published_set(n, data))) for n in names)
    # absolute (symbolic links kept): a folder set is known by its path, which must not depend on the working folder
    root = str(Path(data).absolute())
    return [SweepTask(data=root, train_sets=tuple(p), model=m, seed=s, epochs=epochs, augment=augment,
                      test_sets=tuple(test_sets), sha256=sha) for p in points for m in models for s in seeds]


def _pack(folder: Path) -> bytes:
    buffer = io.BytesIO()
    with tarfile.open(fileobj=buffer, mode="w:gz") as tar:
        for path in sorted(folder.rglob("*")):
            if path.is_file() and not path.name.startswith("."):
                tar.add(path, arcname=str(path.relative_to(folder)))
    return buffer.getvalue()


def _unpack(packed: bytes, folder: Path) -> None:
    """Write a packed run directory into ``folder`` (regular files only, nothing outside it)."""
    folder.mkdir(parents=True, exist_ok=True)
    with tarfile.open(fileobj=io.BytesIO(packed), mode="r:gz") as tar:
        tar.extractall(folder, filter="data")


def run_task(task: SweepTask) -> dict[str, Any]:
    """Train and evaluate one task in a temporary directory; return its result and the run directory packed.

    Raises:
        DatasetError: a published set is missing on this node or differs from the driver's (hash named).
    """
    from tinydrive.data import load_dataset, load_datasets
    from tinydrive.data.published import published_set
    from tinydrive.train.schedule import preset
    from tinydrive.train.trainer import AugmentConfig, TrainConfig, train

    for name, expected in task.sha256:
        path = published_set(name, task.data)
        found = _sha256_of(path)
        if found != expected:
            raise DatasetError(f"{path}: SHA-256 {found[:12]} on this node, {expected[:12]} where the sweep was made")
    start = time.perf_counter()
    data = load_datasets([published_set(n, task.data) for n in task.train_sets])
    schedule = preset("fast", epochs=task.epochs)
    augment = AugmentConfig.preset("line" if task.augment else "none")
    with tempfile.TemporaryDirectory(prefix="tinydrive-task-") as tmp:
        run = train(TrainConfig(model=task.model, seeds=(task.seed,), schedule=schedule, augment=augment), data,
                    Path(tmp) / "run", progress=False)
        net = run.load_models()[task.seed]
        accuracy = {}
        for name in task.test_sets:
            test = load_dataset(published_set(name, task.data)).split("test")
            accuracy[name] = float((net.predict(test.lines) == test.states).mean())
        packed = _pack(Path(tmp) / "run")
    return {"task": task.to_json(), "name": task.name, "accuracy": accuracy, "training_rows": len(data.split(
        "training")), "seconds": time.perf_counter() - start, "run": packed, "worker": _worker()}


def _worker() -> str:
    import os
    import socket

    return f"{socket.gethostname()}:{os.getpid()}"


class Executor(Protocol):
    """Runs a pure function over tasks and returns the results in the tasks' order."""

    name: str

    def map(self, fn: Callable[[SweepTask], dict[str, Any]], tasks: list[SweepTask],
            done: Callable[[dict[str, Any]], None] | None = None) -> list[dict[str, Any]]:
        """Run ``fn`` on every task; call ``done`` with each result as it arrives."""
        ...


class LocalExecutor:
    """This process (``workers=1``) or a pool of ``workers`` processes on this machine."""

    def __init__(self, workers: int = 1):
        if workers < 1:
            raise ConfigError(f"workers = {workers}: expected 1 or more")
        self.workers = workers
        self.name = f"local ({workers} worker{'s' if workers > 1 else ''})"

    def map(self, fn, tasks, done=None):
        """Run ``fn`` on every task here, or in the process pool."""
        if self.workers == 1:
            results = []
            for task in tasks:
                results.append(fn(task))
                if done:
                    done(results[-1])
            return results
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor

        with ProcessPoolExecutor(self.workers, mp_context=multiprocessing.get_context("spawn")) as pool:
            futures = [pool.submit(fn, task) for task in tasks]
            results = []
            for future in futures:
                results.append(future.result())
                if done:
                    done(results[-1])
            return results


class RayExecutor:
    """A Ray cluster: ``address`` ``"local"`` (start one here), ``"auto"`` (this machine's cluster) or an address.

    Raises:
        ConfigError: Ray is not installed (the extra to install named).
        RunError: the address does not answer (named, with the timeout).
    """

    def __init__(self, address: str = "local", num_cpus: int | None = None):
        try:
            import ray
        except ImportError:
            raise ConfigError("Ray is not installed: pip install 'tinydrive[ray]'") from None
        self.ray = ray
        self.address = address
        if not ray.is_initialized():
            kwargs: dict[str, Any] = {"include_dashboard": False, "log_to_driver": False,
                                      "configure_logging": False}
            if address == "local":
                kwargs["num_cpus"] = num_cpus
            else:
                kwargs["address"] = address
                _check_reachable(address)
            try:
                ray.init(**kwargs)
            except (ConnectionError, RuntimeError, ValueError) as exc:
                raise RunError(f"Ray address {address!r} did not answer: {str(exc).splitlines()[0][:200]}") from None
        self.name = f"ray ({address})"

    def map(self, fn, tasks, done=None):
        """Submit every task as a Ray task (one CPU each is not assumed: each training uses the node's cores)."""
        remote = self.ray.remote(num_cpus=1)(fn)
        pending = {remote.remote(task): i for i, task in enumerate(tasks)}
        results: list[dict[str, Any] | None] = [None] * len(tasks)
        while pending:
            ready, _ = self.ray.wait(list(pending), num_returns=1)
            for ref in ready:
                index = pending.pop(ref)
                results[index] = self.ray.get(ref)
                if done:
                    done(results[index])
        return results  # type: ignore[return-value]

    def shutdown(self) -> None:
        """Leave the cluster (stop the local instance if this started it)."""
        self.ray.shutdown()


def _check_reachable(address: str) -> None:
    """Refuse a ``host:port`` (or ``ray://host:port``) address whose port does not accept a TCP connection.

    Raises:
        RunError: nothing answers there within :data:`RAY_CONNECT_TIMEOUT_S` (``auto`` is left to Ray).
    """
    import socket

    if address == "auto":
        return
    hostport = address.split("://", 1)[-1]
    host, _, port = hostport.rpartition(":")
    if not host or not port.isdigit():
        raise RunError(f"Ray address {address!r}: expected HOST:PORT, ray://HOST:PORT, 'auto' or 'local'")
    try:
        with socket.create_connection((host, int(port)), timeout=RAY_CONNECT_TIMEOUT_S):
            pass
    except OSError as exc:
        raise RunError(f"Ray address {address!r} does not answer ({exc.strerror or exc})") from None


def executor_for(ray: str | None, workers: int = 1) -> LocalExecutor | RayExecutor:
    """The executor a command asked for: Ray when ``ray`` is an address (or ``local``/``auto``), else local."""
    return RayExecutor(ray) if ray else LocalExecutor(workers)


def read_sweep(out: str | Path) -> dict[str, Any]:
    """The results of a sweep run (``sweep.json``).

    Raises:
        RunError: no sweep there.
    """
    out = Path(out)
    if not (out / SWEEP_JSON).is_file():
        raise RunError(f"{printable(str(out))}: no sweep here (no {SWEEP_JSON})")
    return read_format_json(out / SWEEP_JSON, SWEEP_FORMAT, "a tinydrive sweep")


_TASK_FIELDS: dict[str, Callable[[Any], bool]] = {
    "data": lambda v: isinstance(v, str),
    "train_sets": lambda v: isinstance(v, list) and bool(v) and all(isinstance(n, str) for n in v),
    "model": lambda v: isinstance(v, str),
    "seed": lambda v: isinstance(v, int) and not isinstance(v, bool),
    "epochs": lambda v: v is None or (isinstance(v, int) and not isinstance(v, bool) and v >= 1),
    "augment": lambda v: isinstance(v, bool),
    "test_sets": lambda v: isinstance(v, list) and all(isinstance(n, str) for n in v),
    "sha256": lambda v: isinstance(v, list) and all(
        isinstance(p, list) and len(p) == 2 and all(isinstance(x, str) for x in p) for p in v),
}


def _configuration(task: SweepTask) -> dict[str, Any]:
    """What a task's result depends on beyond its name, by field: the one place that says when two tasks agree.

    The epochs are the effective ones (``None`` is the ``fast`` schedule's), the test sets a sorted tuple (their
    order changes nothing), and each set the task reads is known by its archive's SHA-256, or by its path when it
    is a folder (no hash): the ``data`` path itself does not matter when the hashes agree.
    """
    from tinydrive.train.schedule import preset

    sha = dict(task.sha256)
    config: dict[str, Any] = {"epochs": preset("fast", epochs=task.epochs).epochs, "augment": task.augment,
                              "test_sets": tuple(sorted(task.test_sets))}
    for name in sorted(set(task.train_sets) | set(task.test_sets)):
        found = sha.get(name)
        config[f"data {name}"] = (f"folder {Path(task.data) / name}" if found == "folder" else
                                  f"sha256 {found}" if found else "unknown")
    return config


def _differences(stored: SweepTask, task: SweepTask, was: str = "stored") -> list[str]:
    """``"stored epochs 3, now 5"`` for every field of :func:`_configuration` in which the two tasks differ."""

    def shown(value: Any) -> str:
        if isinstance(value, (tuple, list)):
            return ",".join(value)
        return value[:19] if str(value).startswith("sha256 ") else str(value)  # 12 digits tell archives apart

    return differences(json.loads(json.dumps(_configuration(stored))), json.loads(json.dumps(_configuration(task))),
                       was=was, show=shown)


def _stored_task(out: Path, name: str, result: Any) -> SweepTask:
    """The task a result of ``sweep.json`` was computed for, checked to be a whole, usable record.

    Raises:
        RunError: the result, its task record or a field of it is missing or of the wrong kind, the record is
            of another task, or its run folder is gone (``sweep.json`` and the task named).
    """
    where = f"{printable(str(out / SWEEP_JSON))}: results[{name!r}]"
    remedy = (f"expected the record tinydrive writes for a finished task; remove this result and runs/{name} "
              "to run the task again, or choose a new --out")
    if not isinstance(result, dict):
        raise RunError(f"{where} is {type(result).__name__}, not a task's result: {remedy}")
    record = result.get("task")
    if not isinstance(record, dict):
        raise RunError(f"{where}: field 'task' is {'missing' if record is None else type(record).__name__}: "
                       f"{remedy}")
    for field, ok in _TASK_FIELDS.items():
        if field not in record:
            raise RunError(f"{where}: field 'task.{field}' is missing: {remedy}")
        if not ok(record[field]):
            raise RunError(f"{where}: field 'task.{field}' is {record[field]!r}: {remedy}")
    unknown = sorted(set(record) - set(_TASK_FIELDS))
    if unknown:
        raise RunError(f"{where}: field 'task.{unknown[0]}' is not a field of a task: {remedy}")
    stored = SweepTask(**{k: tuple(tuple(p) for p in v) if k == "sha256" else tuple(v) if isinstance(v, list)
                          else v for k, v in record.items()})
    if stored.name != name:
        raise RunError(f"{where}: field 'task' is the record of task {stored.name}: {remedy}")
    accuracy = result.get("accuracy")
    missing = [n for n in stored.test_sets if not isinstance(accuracy, dict) or not isinstance(
        accuracy.get(n), (int, float)) or isinstance(accuracy.get(n), bool)]
    if missing:
        raise RunError(f"{where}: field 'accuracy' has no accuracy on {missing[0]}: {remedy}")
    run = result.get("run")
    if not isinstance(run, str) or Path(run) != Path("runs", name) or not (out / run).is_dir():
        raise RunError(f"{where}: field 'run' is {run!r}, not a run folder in {printable(str(out))}: {remedy}")
    return stored


def _tasks_to_run(tasks: list[SweepTask], manifest: dict[str, Any], out: Path) -> list[SweepTask]:
    """The tasks not done yet in ``out``, each once; the others checked against what is stored.

    Raises:
        RunError: two tasks of one name differ, or a task done in ``out`` was done with another configuration
            (each differing field named, for up to three tasks) or its stored result is unusable.
    """
    given: dict[str, SweepTask] = {}
    for task in tasks:
        differences = _differences(given.setdefault(task.name, task), task, was="first")
        if differences:
            raise RunError(f"task {task.name} is given twice with different configurations "
                           f"({'; '.join(differences)}): expected one configuration per task")
    results = manifest.get("results")
    if not isinstance(results, dict):
        raise RunError(f"{printable(str(out / SWEEP_JSON))}: field 'results' is {type(results).__name__}, "
                       "expected the results by task name")
    changed = []
    for name, task in given.items():
        if name in results:
            differences = _differences(_stored_task(out, name, results[name]), task)
            if differences:
                changed.append(f"task {name}: {'; '.join(differences)}")
    if changed:
        more = f" (and {len(changed) - 3} more tasks)" if len(changed) > 3 else ""
        raise RunError(f"{printable(str(out))}: {' | '.join(changed[:3])}{more}: a sweep folder holds one "
                       "configuration per task, nothing was run; choose a new --out for this configuration")
    return [task for name, task in given.items() if name not in results]


def run_sweep(tasks: list[SweepTask], executor, out: str | Path,
              on_result: Callable[[dict[str, Any]], None] | None = None) -> dict[str, Any]:
    """Run the tasks not done yet in ``out`` on ``executor``; write their runs and ``sweep.json``; return it.

    A task already in ``sweep.json`` with the same configuration is not run again; with another one the whole
    sweep is refused before anything runs (see the module docstring).

    Raises:
        RunError: ``out`` holds something that is not a sweep of these tasks: another configuration of a task
            done there (the task and every differing field named), or a stored result that cannot be trusted.
    """
    from tinydrive.storage import claim_folder, open_run_folder

    out = Path(out)
    with claim_folder(out):
        # one configuration per task, not per folder: the tasks' own are compared by _tasks_to_run, before
        # anything is written (a new sweep's sweep.json comes with its first result)
        manifest, _resumed = open_run_folder(out, SWEEP_RUN, {}, read=read_sweep)
        manifest = manifest or {"format": SWEEP_FORMAT, "results": {}}
        todo = _tasks_to_run(tasks, manifest, out)

        def keep(result: dict[str, Any]) -> None:
            folder = out / "runs" / result["name"]
            _unpack(result.pop("run"), folder)
            result["run"] = str(folder.relative_to(out))
            manifest["results"][result["name"]] = result
            manifest["executor"] = executor.name
            write_json(out / SWEEP_JSON, manifest)
            if on_result:
                on_result(result)

        executor.map(run_task, todo, done=keep)
        write_json(out / SWEEP_JSON, manifest)
    return manifest


def sweep(tasks: list[SweepTask], out: str | Path, ray: str | None = None, workers: int = 1,
          on_result: Callable[[dict[str, Any]], None] | None = None) -> tuple[dict[str, Any], str]:
    """:func:`run_sweep` on the executor of :func:`executor_for` (shut down after, whatever happens).

    Returns ``sweep.json``'s content and the executor's name.

    Raises:
        As :func:`executor_for` and :func:`run_sweep`.
    """
    executor = executor_for(ray, workers)
    try:
        return run_sweep(tasks, executor, out, on_result=on_result), executor.name
    finally:
        if hasattr(executor, "shutdown"):
            executor.shutdown()


__all__ = ["Executor", "LocalExecutor", "RayExecutor", "SWEEP_JSON", "SweepTask", "executor_for", "make_tasks",
           "read_sweep", "run_sweep", "run_task", "sweep"]
