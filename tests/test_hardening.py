"""The faults a new user meets: nothing silently dropped, nothing half-written, no traceback, no unbounded read.

One test (or a few) per case of issue 9; the case number is in each test's
docstring. Commands run in-process through ``tinydrive.cli.main`` (the real
entry point: its exit codes and one-line errors) unless the case needs a
process of its own (a umask, a file-size limit, a read-only mount, a library
loaded at start-up).
"""

from __future__ import annotations

import json
import os
import resource
import shutil
import stat
import subprocess
import sys
import tarfile
import time
from pathlib import Path

import numpy as np
import pytest
from safetensors import safe_open
from safetensors.numpy import load_file, save_file

from conftest import make_tree
from tinydrive.data import LoadConfig, load_dataset
from tinydrive.data.audit import audit
from tinydrive.errors import ConfigError, DatasetError, StorageError
from tinydrive.states import STATES

NO_CACHE = LoadConfig(cache=False)
CLI = [sys.executable, "-m", "tinydrive.cli"]


def run_cli(capsys, *args) -> tuple[int, str, str]:
    """Run ``tinydrive ARGS`` through the console script's entry point; return (exit code, stdout, stderr)."""
    import tinydrive.cli as cli

    saved = sys.argv
    sys.argv = ["tinydrive", *map(str, args)]
    try:
        cli.main()
        code = 0
    except SystemExit as exc:
        code = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)
    finally:
        sys.argv = saved
    out, err = capsys.readouterr()
    return code, out, err


def one_line_error(code: int, err: str, *needles: str) -> str:
    """Assert a failure reported as exactly one ``error:`` line holding every needle; return that line."""
    assert code == 1, err
    assert "Traceback" not in err, err
    lines = [line for line in err.splitlines() if line.startswith("error:")]
    assert len(lines) == 1, err
    for needle in needles:
        assert needle in lines[0], (needle, lines[0])
    return lines[0]


def files_under(root: Path) -> list[str]:
    return sorted(p.relative_to(root).as_posix() for p in root.rglob("*"))


@pytest.fixture(scope="module")
def toy(tmp_path_factory) -> Path:
    """A small seven-state set (20 training and 5 test lines per state)."""
    return make_tree(tmp_path_factory.mktemp("toy") / "Toy", {"training": 20, "test": 5})


@pytest.fixture(scope="module")
def runs(toy, tmp_path_factory):
    """A trained run and its quantized run (vnn1, one seed, two epochs)."""
    from tinydrive.quant.quantize import QuantConfig
    from tinydrive.quant.store import quantize_run
    from tinydrive.train import TrainConfig, preset, train

    root = tmp_path_factory.mktemp("runs")
    data = load_dataset(toy, NO_CACHE)
    run = train(TrainConfig(model="vnn1", seeds=(0,), schedule=preset("fast", epochs=2)), data, root / "run",
                progress=False)
    quantize_run(run, data, QuantConfig(), root / "q")
    return root / "run", root / "q"


def _copy(src: Path, dst: Path) -> Path:
    shutil.copytree(src, dst)
    return dst


# ---------------------------------------------------------------------------------------------------------
# silent data loss


def test_symlinked_state_folders_are_read_like_folders(toy, tmp_path, capsys):
    """Case 1: training/Crossing and test/Crossing as symlinks are loaded, audited and trained on."""
    root = _copy(toy, tmp_path / "Linked")
    for split in ("training", "test"):
        real = tmp_path / f"real-{split}-Crossing"
        (root / split / "Crossing").rename(real)
        (root / split / "Crossing").symlink_to(real, target_is_directory=True)
    data = load_dataset(root, NO_CACHE)
    assert data.split("training").counts()["Crossing"] == 20 and data.split("test").counts()["Crossing"] == 5
    report = audit([root], NO_CACHE)
    assert report.ok and report.datasets[0].splits["training"]["states"]["Crossing"] == 20
    code, _, err = run_cli(capsys, "train", "--data", root, "--model", "vnn1", "--epochs", "1", "--seeds", "0",
                           "--out", tmp_path / "run", "-q")
    assert code == 0, err
    assert json.loads((tmp_path / "run" / "run.json").read_text())["data"]["states"]["Crossing"] == 20


def test_a_directory_symlink_loop_is_reported_by_name_even_with_skip_bad(toy, tmp_path):
    """Case 1: a link back to an ancestor is a named problem, never an endless walk or a silent skip."""
    root = _copy(toy, tmp_path / "Loop")
    loop = root / "training" / "Straight" / "again"
    loop.symlink_to(root / "training", target_is_directory=True)
    for config in (NO_CACHE, LoadConfig(cache=False, skip_bad=True)):
        with pytest.raises(DatasetError) as error:
            load_dataset(root, config)
        assert f"{loop}: symbolic link loop: leads back to {root / 'training'}" in str(error.value)
    assert [p.file for p in audit([root], NO_CACHE).bad_files] == [str(loop)]


def test_a_dangling_symlink_is_a_bad_file_named_with_its_target(toy, tmp_path):
    """Case 1: a link to nothing is listed like any other bad file."""
    root = _copy(toy, tmp_path / "Dangling")
    link = root / "test" / "Straight" / "77Image.jpeg"
    link.symlink_to(tmp_path / "gone.jpeg")
    with pytest.raises(DatasetError, match=r"77Image\.jpeg: symbolic link to .*gone\.jpeg, which does not exist"):
        load_dataset(root, NO_CACHE)
    assert len(load_dataset(root, LoadConfig(cache=False, skip_bad=True)).skipped) == 1


def test_a_set_lacking_states_is_refused_naming_them_unless_allowed(tmp_path, capsys):
    """Case 2: 3 of 7 states is an error naming the missing four, with or without --skip-bad."""
    root = make_tree(tmp_path / "Part", {"training": 10, "test": 3}, states=["Crossing", "LeftTurn", "Straight"])
    missing = ["EndSpeedLimit", "FinishLine", "RightTurn", "StartSpeedLimit"]
    for config in (NO_CACHE, LoadConfig(cache=False, skip_bad=True)):
        with pytest.raises(DatasetError) as error:
            load_dataset(root, config)
        for state in missing:
            assert f"{root / 'training' / state}: state {state} has no images in split training" in str(error.value)
        assert "--allow-missing-states" in str(error.value)
    for extra in ([], ["--skip-bad"]):
        code, _, err = run_cli(capsys, "train", "--data", root, "--model", "vnn1", "--epochs", "1", "--out",
                               tmp_path / "refused", "-q", *extra)
        assert code == 1 and "state RightTurn has no images in split training" in err and "Traceback" not in err
    assert not (tmp_path / "refused").exists()
    assert not audit([root], NO_CACHE).ok

    code, _, err = run_cli(capsys, "train", "--data", root, "--model", "vnn1", "--epochs", "1", "--seeds", "0",
                           "--out", tmp_path / "run", "-q", "--allow-missing-states")
    assert code == 0, err
    assert "split training has no images of EndSpeedLimit, FinishLine, RightTurn, StartSpeedLimit" in err
    meta = json.loads((tmp_path / "run" / "run.json").read_text())
    assert meta["config"]["allow_missing_states"] is True
    assert meta["data"]["missing_states"] == missing
    assert meta["data"]["sources"][0]["missing_states"]["training"] == missing


def test_the_trainer_refuses_a_training_split_without_every_state(toy, tmp_path):
    """Case 2: a Dataset assembled in Python that lacks a state is refused by the trainer as well."""
    from tinydrive.data import Dataset
    from tinydrive.train import TrainConfig, Trainer

    full = load_dataset(toy, NO_CACHE)
    split = full.split("training")
    partial = Dataset("NoCrossing", {"training": split.select(split.states != STATES.index("Crossing"))})
    with pytest.raises(ConfigError, match="no images of Crossing.*--allow-missing-states"):
        Trainer(TrainConfig(model="vnn1", seeds=(0,)), partial, tmp_path / "run", progress=False)
    assert not (tmp_path / "run").exists()


def _small_generate(out: Path, seed: int = 3) -> list[str]:
    return ["sim", "generate", "--per-class", "4", "--test-per-class", "2", "--cars", "8", "--seed", str(seed),
            "--out", str(out), "-q"]


def test_generate_leaves_nothing_at_out_when_it_fails_before_the_end(tmp_path, monkeypatch):
    """Case 3: a failure while writing (here the last file) leaves neither the set nor a partial folder."""
    import tinydrive.car.generate as record
    from tinydrive.car.generate import GenerateConfig, generate

    def full_disk(path, data):
        raise StorageError(f"{path}: cannot write (no space left on device)")

    monkeypatch.setattr(record, "write_json", full_disk)
    out = tmp_path / "sets" / "Dset-1.0"
    with pytest.raises(StorageError, match="no space left"):
        generate(GenerateConfig(per_class=4, test_per_class=2, cars=8), out)
    assert files_under(tmp_path / "sets") == []


def test_an_incomplete_set_is_refused_by_the_reader(toy, tmp_path):
    """Case 3: a folder still carrying the staged-writer's marker never loads as a dataset."""
    from tinydrive.storage import INCOMPLETE_MARKER

    root = _copy(toy, tmp_path / ".Toy.partial")
    (root / INCOMPLETE_MARKER).write_bytes(b"")
    with pytest.raises(DatasetError, match="an incomplete set"):
        load_dataset(root, NO_CACHE)
    with tarfile.open(tmp_path / "partial.tar.gz", "w:gz") as tf:
        tf.add(root, arcname="Toy")
    with pytest.raises(DatasetError, match="an incomplete set"):
        load_dataset(tmp_path / "partial.tar.gz", NO_CACHE)


def test_a_rerun_after_a_killed_generate_cleans_up_and_says_so(tmp_path, capsys):
    """Case 3: the partial folder a dead run left is removed (and said so); the rerun's set is complete."""
    from tinydrive.storage import INCOMPLETE_MARKER

    out = tmp_path / "Dset-1.0"
    dead = tmp_path / ".Dset-1.0.partial"
    (dead / "training" / "Straight").mkdir(parents=True)
    (dead / "training" / "Straight" / "0Image.jpeg").write_bytes(b"half")
    (dead / INCOMPLETE_MARKER).write_bytes(b"")
    code, _, err = run_cli(capsys, *_small_generate(out))
    assert code == 0, err
    assert f"{dead}: removing the incomplete output an interrupted run left behind" in err
    assert not dead.exists()
    assert load_dataset(out, NO_CACHE).split("training").counts() == {s: 4 for s in STATES}
    reference = tmp_path / "ref" / "Dset-1.0"
    assert run_cli(capsys, *_small_generate(reference))[0] == 0
    for name in files_under(reference):
        if (reference / name).is_file():
            assert (out / name).read_bytes() == (reference / name).read_bytes(), name


def _wait_for(path: Path, proc: subprocess.Popen, seconds: float = 60.0) -> None:
    end = time.time() + seconds
    while not path.exists():
        assert proc.poll() is None, proc.communicate()
        assert time.time() < end, f"{path} never appeared"
        time.sleep(0.02)


def test_a_second_training_into_the_same_out_fails_at_once_and_the_first_wins(toy, tmp_path):
    """Case 4: two trainings into one --out: the second gets a one-line error, the first's weights stay."""
    out = tmp_path / "run"
    first = subprocess.Popen(CLI + ["train", "--data", str(toy), "--model", "lenet5", "--epochs", "400", "--seeds",
                                    "0", "--out", str(out), "-q"], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                             text=True)
    _wait_for(out / "run.json", first)
    second = subprocess.run(CLI + ["train", "--data", str(toy), "--model", "vnn1", "--epochs", "1", "--seeds", "0",
                                   "--out", str(out), "-q"], capture_output=True, text=True)
    assert first.poll() is None, "the first training ended before the second tried: the test proves nothing"
    one_line_error(second.returncode, second.stderr, str(out), "another tinydrive command (pid", "is writing it")
    _, err = first.communicate(timeout=300)
    assert first.returncode == 0, err
    meta = json.loads((out / "run.json").read_text())
    assert meta["model"] == "lenet5" and meta["status"] == "complete" and meta["epochs_done"] == 400


def test_a_second_generate_into_the_same_out_fails_at_once(tmp_path):
    """Case 4: sim generate claims --out before it simulates."""
    out = tmp_path / "Dset-1.0"
    first = subprocess.Popen(CLI + ["sim", "generate", "--per-class", "60", "--test-per-class", "10", "--cars", "4",
                                    "--out", str(out), "-q"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    _wait_for(tmp_path / ".Dset-1.0.partial", first)
    start = time.time()
    second = subprocess.run(CLI + _small_generate(out), capture_output=True, text=True)
    assert first.poll() is None, "the first generate ended before the second tried: the test proves nothing"
    one_line_error(second.returncode, second.stderr, str(out), "another tinydrive command (pid")
    assert time.time() - start < 30
    _, err = first.communicate(timeout=300)
    assert first.returncode == 0, err
    assert load_dataset(out, NO_CACHE).split("training").counts() == {s: 60 for s in STATES}


_HOLD = """
import sys, time
from pathlib import Path
from tinydrive.storage import claim_folder, staged_directory
out = Path(sys.argv[2])
if sys.argv[1] == "staged":
    with staged_directory(out):
        print("held", flush=True); time.sleep(60)
else:
    with claim_folder(out):
        print("held", flush=True); time.sleep(60)
"""


@pytest.mark.parametrize("command", ["quantize", "export"])
def test_quantize_and_export_refuse_an_output_another_command_is_writing(runs, tmp_path, capsys, command):
    """Case 4: every command that writes an output folder takes the same claim."""
    run, quantized = runs
    out = tmp_path / "out"
    holder = subprocess.Popen([sys.executable, "-c", _HOLD, "staged" if command == "quantize" else "folder",
                               str(out)], stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "held"
        args = ["quantize", run, "--data", _toy_of(run)] if command == "quantize" else ["export", quantized]
        code, _, err = run_cli(capsys, *args, "--out", out)
        one_line_error(code, err, str(out), f"another tinydrive command (pid {holder.pid}) is writing it")
    finally:
        holder.kill()
        holder.wait()


def _toy_of(run: Path) -> Path:
    return Path(json.loads((run / "run.json").read_text())["data"]["sources"][0]["path"])


def test_a_failed_write_leaves_no_temporary_file_and_the_old_file_intact(tmp_path, monkeypatch):
    """Case 5: a write that fails half-way (a full disk) removes its temporary file; the old file stays."""
    import tinydrive.storage as storage

    target = tmp_path / "run.json"
    storage.write_json(target, {"epochs_done": 1})
    real_write = os.write

    def full_after_some_bytes(fd, data):
        real_write(fd, bytes(data)[:3])
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(storage.os, "write", full_after_some_bytes)
    with pytest.raises(StorageError, match=r"run\.json: cannot write \(no space left on device\)"):
        storage.write_json(target, {"epochs_done": 2})
    monkeypatch.undo()
    assert files_under(tmp_path) == ["run.json"]
    assert json.loads(target.read_text()) == {"epochs_done": 1}


def test_a_crash_between_checkpoint_and_run_json_loses_no_history(toy, tmp_path, monkeypatch):
    """Case 5: killed after the epoch-3 checkpoint but before run.json: resume ends with all 4 epochs, bit-identical."""
    import tinydrive.train.trainer as trainer
    from tinydrive.train import AugmentConfig, Schedule, TrainConfig, load_run, train

    config = TrainConfig(model="vnn1", seeds=(0, 1), schedule=Schedule(epochs=4, batch_size=32, warmup_epochs=0.5),
                         augment=AugmentConfig(p_mirror=0.0))
    data = load_dataset(toy, NO_CACHE)
    straight = train(config, data, tmp_path / "straight", progress=False).load_models()

    real_write_json = trainer.write_json
    writes = {"n": 0}

    class Killed(BaseException):
        pass

    def dies_at_epoch_3(path, meta):
        if meta.get("epochs_done") == 3:
            raise Killed  # the checkpoint of epoch 3 is on disk, run.json still says 2
        real_write_json(path, meta)
        writes["n"] += 1

    monkeypatch.setattr(trainer, "write_json", dies_at_epoch_3)
    with pytest.raises(Killed):
        train(config, data, tmp_path / "resumed", progress=False)
    monkeypatch.undo()
    stored = load_run(tmp_path / "resumed").meta
    assert stored["epochs_done"] == 2 and stored["checkpoint"]["file"] == "checkpoint-2.safetensors"
    assert (tmp_path / "resumed" / "checkpoint-2.safetensors").is_file()  # what run.json names exists
    resumed = train(config, data, tmp_path / "resumed", resume=True, progress=False)
    assert len(resumed.meta["history"]) == 4 and resumed.meta["epochs_done"] == 4
    assert sorted(p.name for p in (tmp_path / "resumed").glob("checkpoint*")) == ["checkpoint-4.safetensors"]
    for seed, net in resumed.load_models().items():
        for key, value in net.state_dict().items():
            assert np.array_equal(value.numpy(), straight[seed].state_dict()[key].numpy()), (seed, key)


def test_a_full_disk_during_training_is_one_line_and_run_json_matches_the_files(toy, tmp_path):
    """Case 5 and 9: a file-size limit makes the checkpoint write fail: one line, no temp file, run.json consistent."""
    out = tmp_path / "run"
    limit = 64 * 1024  # run.json and train-rows fit; a LeNet5 checkpoint (~0.6 MB per seed) does not

    def small_files():
        import signal

        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # a write past the limit then fails with EFBIG
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))

    proc = subprocess.run(CLI + ["train", "--data", str(toy), "--model", "lenet5", "--epochs", "3", "--seeds", "0",
                                 "--out", str(out), "-q"], capture_output=True, text=True, preexec_fn=small_files)
    one_line_error(proc.returncode, proc.stderr, "checkpoint-1.safetensors: cannot write")
    assert files_under(out) == ["run.json", "train-rows.safetensors"]
    meta = json.loads((out / "run.json").read_text())
    assert meta["status"] == "running" and meta["epochs_done"] == 0 and meta["checkpoint"] is None
    resumed = subprocess.run(CLI + ["train", "--out", str(out), "--resume", "-q"], capture_output=True, text=True)
    assert resumed.returncode == 0, resumed.stderr
    assert json.loads((out / "run.json").read_text())["status"] == "complete"


def test_quantize_into_a_training_run_is_refused_and_the_run_is_untouched(runs, tmp_path, capsys):
    """Case 6: --out holding any run is refused; eval of the run still evaluates the float models."""
    run, quantized = runs
    copy = _copy(run, tmp_path / "run")
    before = {name: (copy / name).read_bytes() for name in files_under(copy)}
    code, _, err = run_cli(capsys, "quantize", copy, "--data", _toy_of(run), "--out", copy)
    one_line_error(code, err, str(copy), "already holds a training run (run.json)")
    assert {name: (copy / name).read_bytes() for name in files_under(copy)} == before
    code, _, err = run_cli(capsys, "quantize", copy, "--data", _toy_of(run), "--out", quantized)
    one_line_error(code, err, "already holds a quantized run (quant.json)")
    # A folder holding both (made by hand, or by an older version) is ambiguous: refused, not guessed.
    shutil.copy(quantized / "quant.json", copy / "quant.json")
    code, _, err = run_cli(capsys, "eval", copy, "--data", _toy_of(run))
    one_line_error(code, err, "holds both a training run (run.json) and a quantized run (quant.json)")


# ---------------------------------------------------------------------------------------------------------
# crashes instead of errors


def test_a_truncated_scan_cache_entry_is_rebuilt(toy, tmp_path):
    """Case 7: a cut .npz is detected by its recorded size and hash, rebuilt, and the load is unchanged."""
    config = LoadConfig(cache_dir=tmp_path / "cache")
    first = load_dataset(toy, config)
    (entry,) = (tmp_path / "cache").glob("scan-*.npz")
    entry.write_bytes(entry.read_bytes()[: entry.stat().st_size // 2])
    again = load_dataset(toy, config)
    assert np.array_equal(again.split("training").lines, first.split("training").lines)
    from tinydrive.storage import verified

    assert verified(entry)  # rebuilt in place
    entry.write_bytes(b"PK\x03\x04" + b"\0" * 50)  # same name, garbage content: never trusted
    assert np.array_equal(load_dataset(toy, config).split("test").lines, first.split("test").lines)


_KERNELS = "from tinydrive.train import kernels; assert kernels.available(), kernels.unavailable_reason(); print('ok')"


def test_a_truncated_compiled_kernel_is_rebuilt_not_loaded(tmp_path):
    """Case 7: a cut .so in the cache (a bus error when loaded) is refused by its hash and recompiled."""
    env = dict(os.environ, TINYDRIVE_CACHE=str(tmp_path / "cache"))
    assert subprocess.run([sys.executable, "-c", _KERNELS], env=env, capture_output=True, text=True).returncode == 0
    (library,) = (tmp_path / "cache" / "kernels").glob("kernels-*.so")
    size = library.stat().st_size
    library.write_bytes(library.read_bytes()[: size // 2])
    proc = subprocess.run([sys.executable, "-c", _KERNELS], env=env, capture_output=True, text=True)
    assert proc.returncode == 0 and proc.stdout.strip() == "ok", proc.stderr
    assert library.stat().st_size == size


def test_kernels_load_only_from_a_private_folder_of_this_user(tmp_path):
    """Case 7: the kernel cache is mode 0700; a library others could have replaced is rebuilt, not loaded."""
    env = dict(os.environ, TINYDRIVE_CACHE=str(tmp_path / "cache"))
    assert subprocess.run([sys.executable, "-c", _KERNELS], env=env).returncode == 0
    folder = tmp_path / "cache" / "kernels"
    assert stat.S_IMODE(folder.stat().st_mode) == 0o700 and folder.stat().st_uid == os.geteuid()
    (library,) = folder.glob("kernels-*.so")
    folder.chmod(0o777)
    library.chmod(0o666)  # writable by anyone: whatever is in it now may not be ours
    planted = library.stat().st_mtime_ns
    time.sleep(0.01)
    assert subprocess.run([sys.executable, "-c", _KERNELS], env=env).returncode == 0
    assert stat.S_IMODE(folder.stat().st_mode) == 0o700
    assert library.stat().st_mtime_ns != planted and not library.stat().st_mode & 0o022  # rebuilt


def test_an_unusable_kernel_cache_compiles_privately_and_says_so(toy, tmp_path):
    """Case 7 and 12: never a shared /tmp/tinydrive; the fused engine still runs, and the terminal says why."""
    blocker = tmp_path / "not-a-folder"
    blocker.write_text("x")
    env = dict(os.environ, TINYDRIVE_CACHE=str(blocker / "cache"))
    shared = Path("/tmp/tinydrive")
    before = shared.exists() and sorted(p.name for p in shared.iterdir())
    proc = subprocess.run(CLI + ["train", "--data", str(toy), "--model", "vnn1", "--epochs", "1", "--seeds", "0",
                                 "--out", str(tmp_path / "run"), "-q"], env=env, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    assert "is not usable (read-only, full or not this user's): compiling the training kernels into" in proc.stderr
    assert "for this run only" in proc.stderr
    assert json.loads((tmp_path / "run" / "run.json").read_text())["engine"] == "fused"
    assert (shared.exists() and sorted(p.name for p in shared.iterdir())) == before


def test_the_slow_engine_fallback_is_said_on_the_terminal_and_in_run_json(toy, tmp_path):
    """Case 12: falling back to the torch engine is never silent."""
    env = dict(os.environ, TINYDRIVE_NO_KERNELS="1")
    proc = subprocess.run(CLI + ["train", "--data", str(toy), "--model", "vnn1", "--epochs", "1", "--seeds", "0",
                                 "--out", str(tmp_path / "run"), "-q"], env=env, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    assert "training with the slower torch engine: the fused C kernels are unavailable (disabled by " \
           "TINYDRIVE_NO_KERNELS)" in proc.stderr
    meta = json.loads((tmp_path / "run" / "run.json").read_text())
    assert meta["engine"] == "torch" and "unavailable" in meta["engine_reason"]


class _Zeros:
    """A file object of ``size`` zero bytes, for a huge archive member without the memory."""

    def __init__(self, size: int):
        self.left = size

    def read(self, n: int = -1) -> bytes:
        n = self.left if n < 0 else min(n, self.left)
        self.left -= n
        return bytes(n)


def test_a_huge_archive_member_is_refused_by_name_before_it_is_read(toy, tmp_path):
    """Case 8: a 256 MiB member of a small .tar.gz is named with its size; the audit stays small in memory."""
    archive = tmp_path / "Big.tar.gz"
    size = 256 << 20
    with tarfile.open(archive, "w:gz", compresslevel=1) as tf:
        tf.add(toy, arcname="Toy")
        member = tarfile.TarInfo("Toy/test/Straight/999Image.jpeg")
        member.size = size
        tf.addfile(member, _Zeros(size))
    assert archive.stat().st_size < 2 << 20
    # The peak resident memory of this process image (VmHWM; ru_maxrss would include the forking pytest's).
    probe = ("import sys\nfrom tinydrive.data.audit import audit\nfrom tinydrive.data import LoadConfig\n"
             "r = audit([sys.argv[1]], LoadConfig(cache=False))\n"
             "hwm = [l for l in open('/proc/self/status') if l.startswith('VmHWM')][0].split()[1]\n"
             "print(int(hwm) // 1024)\nprint([str(p) for p in r.bad_files])")
    proc = subprocess.run([sys.executable, "-c", probe, str(archive)], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    peak_mib, bad = proc.stdout.splitlines()
    assert f"{archive}:Toy/test/Straight/999Image.jpeg: 268,435,456 bytes: larger than the 1,048,576 bytes" in bad
    assert int(peak_mib) < 200, f"{peak_mib} MiB resident: the member was read"


def test_a_huge_file_in_a_folder_is_refused_by_its_size(toy, tmp_path):
    """Case 8: the same cap for folders (a sparse 64 MiB file is never read)."""
    root = _copy(toy, tmp_path / "Big")
    big = root / "training" / "Straight" / "999Image.jpeg"
    with open(big, "wb") as fh:
        fh.truncate(64 << 20)
    with pytest.raises(DatasetError, match=r"999Image\.jpeg: 67,108,864 bytes: larger than the 1,048,576"):
        load_dataset(root, NO_CACHE)


def test_a_file_name_that_is_not_utf8_is_a_named_bad_file(toy, tmp_path, capsys):
    """Case 9: no UnicodeEncodeError: the name is shown with \\xNN escapes; --skip-bad loads the rest."""
    root = _copy(toy, tmp_path / "Names")
    os.rename(root / "test" / "Straight" / "0Image.jpeg", os.fsencode(root / "test" / "Straight") + b"/\xff0Image.jpeg")
    shown = f"{root / 'test' / 'Straight'}/\\xff0Image.jpeg: file name is not valid UTF-8"
    code, out, err = run_cli(capsys, "data", "audit", root)
    assert code == 1 and "Traceback" not in err and shown in out
    code, out, err = run_cli(capsys, "train", "--data", root, "--model", "vnn1", "--epochs", "1", "--out",
                             tmp_path / "run", "-q")
    assert code == 1 and shown in err and "Traceback" not in err
    data = load_dataset(root, LoadConfig(cache=False, skip_bad=True))
    assert len(data.skipped) == 1 and len(data.split("test")) == 34


def test_folders_whose_names_are_not_utf8_work_end_to_end(toy, tmp_path, capsys):
    """Case 9: --data and --out whose names are not UTF-8: train, eval, quantize and export work, shown escaped."""
    base = os.fsencode(tmp_path)
    data, run, quantized, c = (Path(os.fsdecode(base + name)) for name in (b"/d\xff", b"/r\xff", b"/q\xff",
                                                                            b"/c\xff"))
    shutil.copytree(toy, data)
    steps = (["train", "--data", data, "--model", "vnn1", "--epochs", "1", "--seeds", "0", "--out", run, "-q"],
             ["eval", run, "--data", data], ["quantize", run, "--data", data, "--out", quantized],
             ["export", quantized, "--out", c], ["eval", quantized, "--data", data])
    for argv in steps:
        code, out, err = run_cli(capsys, *argv)
        assert code == 0 and "Traceback" not in err, (argv, err)
    assert "r\\xff" in out or "q\\xff" in out
    assert sorted(p.name for p in c.iterdir()) == ["tinydrive_vnn1.c", "tinydrive_vnn1.h"]


@pytest.mark.parametrize("seeds", ["-1", "123456789012345678901", "1.5"])
def test_bad_seeds_are_one_line_errors(toy, tmp_path, capsys, seeds):
    """Case 9: --seeds -1 or a 20-digit seed: one line naming the option, exit 1, nothing created."""
    code, _, err = run_cli(capsys, "train", "--data", toy, "--seeds", seeds, "--out", tmp_path / "run", "-q")
    one_line_error(code, err, "--seeds" if seeds != "0,0" else "distinct")
    assert not (tmp_path / "run").exists()


def test_generate_with_a_negative_seed_is_a_one_line_error(tmp_path, capsys):
    """Case 9: sim generate --seed -1."""
    code, _, err = run_cli(capsys, "sim", "generate", "--seed", "-1", "--out", tmp_path / "set", "-q")
    one_line_error(code, err, "seed = -1: expected an integer from 0 to 4294967295")


@pytest.mark.parametrize("command", ["train", "quantize", "export"])
def test_an_out_that_is_a_file_or_under_a_file_is_a_one_line_error(runs, tmp_path, capsys, command):
    """Case 9: --out that is a file, or lies under one, for train, quantize and export."""
    run, quantized = runs
    a_file = tmp_path / "a-file"
    a_file.write_text("mine")
    base = {"train": ["train", "--data", _toy_of(run), "--epochs", "1", "-q"],
            "quantize": ["quantize", run, "--data", _toy_of(run)], "export": ["export", quantized]}[command]
    code, _, err = run_cli(capsys, *base, "--out", a_file)
    one_line_error(code, err, f"--out {a_file}: exists and is not a folder")
    code, _, err = run_cli(capsys, *base, "--out", a_file / "sub")
    one_line_error(code, err, f"{a_file} is a file, not a folder")
    assert a_file.read_text() == "mine"


def _readonly(folder: Path, argv: list[str], env=None) -> subprocess.CompletedProcess:
    """Run ``argv`` with ``folder`` read-only: by its mode for a normal user, a read-only bind mount for root."""
    if os.geteuid() != 0:
        folder.chmod(0o555)
        try:
            return subprocess.run(argv, capture_output=True, text=True, env=env)
        finally:
            folder.chmod(0o755)
    script = 'mount --bind "$0" "$0" && mount -o remount,bind,ro "$0" && exec "$@"'
    probe = subprocess.run(["unshare", "-m", "sh", "-c", script, str(folder), "true"], capture_output=True, text=True) \
        if shutil.which("unshare") else None
    if probe is None or probe.returncode != 0:
        pytest.skip("running as root, where file modes do not stop writes, and a read-only bind mount is not "
                    f"allowed here ({probe.stderr.strip() if probe else 'no unshare'})")
    return subprocess.run(["unshare", "-m", "sh", "-c", script, str(folder), *argv], capture_output=True, text=True,
                          env=env)


def test_a_read_only_disk_is_a_one_line_error_for_every_writer(runs, tmp_path):
    """Case 9: train, quantize, export, sim generate and sim show into a read-only folder."""
    run, quantized = runs
    folder = tmp_path / "ro"
    folder.mkdir()
    for argv in (["train", "--data", str(_toy_of(run)), "--model", "vnn1", "--epochs", "1", "--out",
                  str(folder / "run"), "-q"],
                 ["quantize", str(run), "--data", str(_toy_of(run)), "--out", str(folder / "q")],
                 ["export", str(quantized), "--out", str(folder / "c")],
                 _small_generate(folder / "set"),
                 ["sim", "show", "--frames", "20", "--out", str(folder / "show.png")]):
        proc = _readonly(folder, CLI + argv)
        one_line_error(proc.returncode, proc.stderr, "read-only file system" if os.geteuid() == 0 else "permission")
    assert files_under(folder) == []


def test_invalid_run_json_is_a_one_line_error_naming_file_and_field(runs, tmp_path, capsys):
    """Case 9 and 10: run.json that is not JSON, lacks a key, or holds bad seeds, classes or epochs."""
    run, _ = runs
    stored = json.loads((run / "run.json").read_text())
    cases = [
        ("{", "not valid JSON"),
        ({k: v for k, v in stored.items() if k != "model"}, "missing field 'model'"),
        (stored | {"seeds": ["zero"]}, "field 'seeds' = ['zero']: expected a non-empty list of distinct integer"),
        (stored | {"seeds": [0.5]}, "field 'seeds' = [0.5]"),
        (stored | {"classes": ["Straight", "Turn"]}, "field 'classes' = ['Straight', 'Turn']: expected the seven"),
        (stored | {"epochs_done": -5}, "field 'epochs_done' = -5: expected an integer >= 0"),
        (stored | {"status": "done?"}, "field 'status' = 'done?': expected one of running, complete"),
        (stored | {"model": "resnet"}, "field 'model' = 'resnet'"),
    ]
    for content, message in cases:
        copy = tmp_path / f"run-{len(list(tmp_path.iterdir()))}"
        shutil.copytree(run, copy)
        (copy / "run.json").write_text(content if isinstance(content, str) else json.dumps(content))
        for argv in (["eval", copy, "--data", _toy_of(run)], ["train", "--out", copy, "--resume", "-q"]):
            code, _, err = run_cli(capsys, *argv)
            one_line_error(code, err, f"{copy / 'run.json'}", message)


def test_invalid_quant_json_and_int8_metadata_are_one_line_errors(runs, tmp_path, capsys):
    """Case 9 and 10: quant.json not JSON or without a key; an unknown scheme in quant.json or in the int8 file."""
    _, quantized = runs
    stored = json.loads((quantized / "quant.json").read_text())
    for content, message in (("[", "not valid JSON"),
                             ({k: v for k, v in stored.items() if k != "files"}, "missing field 'files'"),
                             (stored | {"scheme": "fp4"}, "field 'scheme' = 'fp4': expected one of pow2, tflite"),
                             (stored | {"classes": STATES[::-1]}, "field 'classes'")):
        copy = tmp_path / f"q-{len(list(tmp_path.iterdir()))}"
        shutil.copytree(quantized, copy)
        (copy / "quant.json").write_text(content if isinstance(content, str) else json.dumps(content))
        for argv in (["eval", copy], ["export", copy, "--out", tmp_path / "c"]):
            code, _, err = run_cli(capsys, *argv)
            one_line_error(code, err, f"{copy / 'quant.json'}", message)
    model = quantized / "seed-0.int8.safetensors"
    with safe_open(str(model), "numpy") as fh:
        meta = dict(fh.metadata())
    for change, message in (({"structure": None}, "missing field 'metadata.structure'"),
                            ({"scheme": "fp4"}, "field 'metadata.scheme' = 'fp4': expected one of pow2, tflite"),
                            ({"structure": meta["structure"][:-9]}, "metadata field 'structure': not valid JSON"),
                            ({"classes": "[1, 2"}, "metadata field 'classes': not valid JSON"),
                            ({"classes": json.dumps(STATES[:6])}, "field 'metadata.classes'")):
        copy = tmp_path / f"q-{len(list(tmp_path.iterdir()))}"
        shutil.copytree(quantized, copy)
        changed = {k: v for k, v in (meta | change).items() if v is not None}
        save_file(load_file(str(model)), str(copy / model.name), metadata=changed)
        for argv in (["eval", copy, "--data", _toy_of(runs[0])], ["export", copy / model.name, "--out",
                                                                   tmp_path / "c"]):
            code, _, err = run_cli(capsys, *argv)
            one_line_error(code, err, f"{copy / model.name}", message)


def test_a_checkpoint_epoch_that_does_not_fit_is_refused_on_resume(toy, tmp_path, capsys):
    """Case 10: `epoch: -5` in the checkpoint no longer trains 59 epochs of a 40-epoch schedule."""
    out = tmp_path / "run"
    code, _, err = run_cli(capsys, "train", "--data", toy, "--model", "vnn1", "--epochs", "3", "--seeds", "0",
                           "--out", out, "-q")
    assert code == 0, err
    meta = json.loads((out / "run.json").read_text())
    (out / "run.json").write_text(json.dumps(meta | {"status": "running", "weights": {}}))
    checkpoint = out / "checkpoint-3.safetensors"
    with safe_open(str(checkpoint), "numpy") as fh:
        stored = dict(fh.metadata())
    for epoch, message in (("-5", "field 'metadata.epoch' = -5: expected an integer from 1 to 3"),
                           ("2", "field 'metadata.epoch' = 2: expected the epoch run.json names (3)"),
                           ("x", "metadata 'epoch': not valid JSON")):
        save_file(load_file(str(checkpoint)), str(checkpoint), metadata=stored | {"epoch": epoch})
        code, _, err = run_cli(capsys, "train", "--out", out, "--resume", "-q")
        one_line_error(code, err, str(checkpoint), message)


def test_weights_whose_classes_are_not_the_seven_states_are_refused(runs, tmp_path):
    """Case 10: classes in a weights file's metadata that are not the seven states, or not JSON."""
    from tinydrive.errors import ModelError
    from tinydrive.nets.io import load_weights

    run, _ = runs
    weights = run / "seed-0.safetensors"
    with safe_open(str(weights), "pt") as fh:
        meta = dict(fh.metadata())
    for classes, message in ((json.dumps(["Go", "Stop"]), "field 'metadata.classes'"), ("[", "not valid JSON")):
        copy = tmp_path / "w.safetensors"
        save_file(load_file(str(weights)), str(copy), metadata=meta | {"classes": classes})
        with pytest.raises(ModelError, match=message):
            load_weights(copy)


def test_cars_and_other_sizes_have_upper_bounds_checked_at_once(tmp_path, capsys):
    """Case 9 and 11: --cars 2000000 and friends fail in well under a second instead of a memory error."""
    for argv, message in ((["sim", "generate", "--cars", "2000000", "--out", tmp_path / "a", "-q"],
                           "cars = 2000000: expected an integer from 1 to 4,096"),
                          (["sim", "generate", "--per-class", "10000000", "--out", tmp_path / "b", "-q"],
                           "per_class = 10000000"),
                          (["expert", "stream", "--cars", "2000000", "--frames", "10"], "num_cars (--cars) = 2000000"),
                          (["expert", "stream", "--frames", "-1"], "frames = -1: expected an integer from 1"),
                          (["sim", "show", "--frames", "100000000", "--out", tmp_path / "x.png"], "frames = 100000000")):
        start = time.perf_counter()
        code, _, err = run_cli(capsys, *argv)
        one_line_error(code, err, message)
        assert time.perf_counter() - start < 5
    assert files_under(tmp_path) == []


def test_sim_show_refuses_a_folder_or_an_unknown_format_before_simulating(tmp_path, capsys):
    """Case 9 and 12: sim show --out DIR, --out x.xyz; --out without a suffix prints the .png it wrote."""
    start = time.perf_counter()
    code, _, err = run_cli(capsys, "sim", "show", "--out", tmp_path)
    one_line_error(code, err, f"--out {tmp_path}: is a folder")
    code, _, err = run_cli(capsys, "sim", "show", "--out", tmp_path / "map.xyz")
    one_line_error(code, err, "unknown picture format '.xyz'", ".png", ".pdf")
    assert time.perf_counter() - start < 5  # refused before 3,000 frames were simulated
    code, out, err = run_cli(capsys, "sim", "show", "--frames", "20", "--out", tmp_path / "map")
    assert code == 0, err
    assert out.strip() == str(tmp_path / "map.png") and (tmp_path / "map.png").is_file()
    assert not (tmp_path / "map").exists()


def test_an_unexpected_exception_is_one_line_and_the_traceback_only_with_debug(tmp_path):
    """Case 9: a bug (simulated by breaking a library function) says "internal error ... --debug"."""
    broken = ("import sys, tinydrive.nets as nets\n"
              "def boom(name):\n    raise RuntimeError('deliberately broken for the test')\n"
              "nets.model_cost = boom\nfrom tinydrive.cli import main\nsys.argv = ['tinydrive'] + sys.argv[1:]\nmain()")
    proc = subprocess.run([sys.executable, "-c", broken, "models"], capture_output=True, text=True)
    assert proc.returncode == 70 and "Traceback" not in proc.stderr
    assert proc.stderr.strip() == ("internal error (RuntimeError: deliberately broken for the test); rerun with "
                                   "--debug for the traceback and report it")
    debug = subprocess.run([sys.executable, "-c", broken, "--debug", "models"], capture_output=True, text=True)
    assert debug.returncode != 0 and "Traceback" in debug.stderr and "deliberately broken" in debug.stderr


def test_option_parse_errors_are_one_line(capsys):
    """Case 9: click's usage errors are one line too (no box), naming the option."""
    code, _, err = run_cli(capsys, "train", "--epochs", "many")
    assert code == 2 and "Traceback" not in err
    (line,) = [line for line in err.splitlines() if line.strip()]
    assert line.startswith("error:") and "--epochs" in line and "tinydrive train --help" in line


# ---------------------------------------------------------------------------------------------------------
# validation


def _circuit(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "c.yaml"
    path.write_text(text)
    return path


SQUARE = """name: sq
pieces:
  - {{type: straight, length_m: {length}}}
  - {{type: left_arc, radius_m: 0.6, angle_deg: 90}}
  - {{type: straight, length_m: {length}}}
  - {{type: left_arc, radius_m: 0.6, angle_deg: 90}}
  - {{type: straight, length_m: {length}}}
  - {{type: left_arc, radius_m: 0.6, angle_deg: 90}}
  - {{type: straight, length_m: {length}}}
  - {{type: left_arc, radius_m: 0.6, angle_deg: 90}}
"""


def test_yaml_numbers_in_exponent_notation_are_numbers(tmp_path):
    """Case 11: `1e12` and `5e-1` are numbers (PyYAML alone reads them as strings)."""
    from tinydrive.errors import TrackError
    from tinydrive.sim.track import load_circuit

    circuit = load_circuit(_circuit(tmp_path, SQUARE.format(length="15e-1")))
    assert circuit.pieces[0].length_m == 1.5
    with pytest.raises(TrackError, match=r"piece 0 \(straight\): field 'length_m' = 1e\+12 is out of range"):
        load_circuit(_circuit(tmp_path, SQUARE.format(length="1e12")))


def test_circuit_sizes_are_bounded_with_the_field_named(tmp_path):
    """Case 11: too many pieces, or a circuit too large to rasterise, is refused at once."""
    from tinydrive.errors import TrackError
    from tinydrive.sim.track import MAX_PIECES, load_circuit

    start = time.perf_counter()
    with pytest.raises(TrackError, match=r"spans .* m x .* m .*expected at most 20 m a side"):
        load_circuit(_circuit(tmp_path, SQUARE.format(length="30")))
    many = "pieces:\n" + "  - {type: straight, length_m: 0.01}\n" * (MAX_PIECES + 1)
    with pytest.raises(TrackError, match=f"field 'pieces' holds {MAX_PIECES + 1:,} pieces: expected at most"):
        load_circuit(_circuit(tmp_path, many))
    assert time.perf_counter() - start < 10


# ---------------------------------------------------------------------------------------------------------
# umask


@pytest.mark.parametrize("umask", [0o022, 0o077])
def test_run_files_get_the_users_umask(runs, tmp_path, umask):
    """Case 13: every file a command writes has mode 0666 & ~umask (not mkstemp's 0600)."""
    run, quantized = runs
    toy = _toy_of(run)
    expected = 0o666 & ~umask
    commands = [["train", "--data", str(toy), "--model", "vnn1", "--epochs", "1", "--seeds", "0", "--out",
                 str(tmp_path / "run"), "-q"],
                ["quantize", str(tmp_path / "run"), "--data", str(toy), "--out", str(tmp_path / "q")],
                ["export", str(tmp_path / "q"), "--out", str(tmp_path / "c")],
                _small_generate(tmp_path / "set"),
                ["sim", "show", "--frames", "20", "--out", str(tmp_path / "show.png")]]
    for argv in commands:
        proc = subprocess.run(CLI + argv, capture_output=True, text=True, preexec_fn=lambda: os.umask(umask))
        assert proc.returncode == 0, proc.stderr
    files = [p for p in tmp_path.rglob("*") if p.is_file()]
    assert len(files) > 20
    wrong = {str(p): oct(stat.S_IMODE(p.stat().st_mode)) for p in files if stat.S_IMODE(p.stat().st_mode) != expected}
    assert not wrong, (oct(expected), wrong)


def test_ctrl_c_says_interrupted_in_one_line_exits_130_and_leaves_nothing_at_out(tmp_path):
    """SIGINT (Ctrl-C) mid-command: typer turned it into a silent exit 130; the user is told, and the staged output
    is gone (a rerun starts clean)."""
    import signal

    out = tmp_path / "set"
    partial = tmp_path / f".{out.name}.partial"
    proc = subprocess.Popen([sys.executable, "-m", "tinydrive.cli", "sim", "generate", "--per-class", "2000",
                             "--out", str(out), "-q"], stderr=subprocess.PIPE, text=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    deadline = time.time() + 120
    while proc.poll() is None and not partial.exists() and time.time() < deadline:
        time.sleep(0.01)
    time.sleep(0.5)
    assert proc.poll() is None, "the command ended before it could be interrupted"
    proc.send_signal(signal.SIGINT)
    err = proc.communicate(timeout=60)[1]
    assert proc.returncode == 130 and err.strip().splitlines()[-1] == "interrupted", err
    assert "Traceback" not in err and not out.exists()
