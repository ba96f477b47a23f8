"""Bad input: every damaged file or folder gives a clear error naming it; --skip-bad loads the rest.

Nothing is dropped silently: with skip_bad every skipped file is listed with
its reason, and every good file is loaded.
"""

from __future__ import annotations

import io
import json
import subprocess
import sys
import tarfile

import numpy as np
import pytest
from PIL import Image

from conftest import make_tree
from tinydrive.data import LoadConfig, load_dataset
from tinydrive.data.audit import audit
from tinydrive.data.writer import encode_line
from tinydrive.errors import DatasetError

NO_CACHE = LoadConfig(cache=False)
SKIP = LoadConfig(cache=False, skip_bad=True)


def _jpeg(array: np.ndarray, mode: str = "L") -> bytes:
    buf = io.BytesIO()
    Image.fromarray(array, mode=mode).save(buf, "JPEG", quality=75)
    return buf.getvalue()


def _good() -> bytes:
    return encode_line(np.linspace(0, 255, 143).astype(np.uint8))


def _corrupt() -> bytes:
    data = bytearray(_good())
    data[100:140] = b"\xaa" * 40  # inside the entropy-coded data
    return bytes(data)


BAD_FILES = {
    "corrupt": (_corrupt, "corrupt or truncated JPEG"),
    "truncated": (lambda: _good()[:-40], "corrupt or truncated JPEG"),
    "zero-byte": (lambda: b"", "empty file (0 bytes)"),
    "wrong width": (lambda: _jpeg(np.zeros((1, 142), np.uint8)), "size 142x1 (width x height): expected 143x1"),
    "RGB": (lambda: _jpeg(np.zeros((1, 143, 3), np.uint8), "RGB"), "mode RGB (3 channels): expected 8-bit grayscale"),
    "2-row": (lambda: _jpeg(np.zeros((2, 143), np.uint8)), "size 143x2 (width x height): expected 143x1"),
    "non-image": (lambda: b"frame,state\n1,Straight\n", "not an image file"),
    "PNG": (lambda: (lambda b: (Image.fromarray(np.zeros((1, 143), np.uint8)).save(b, "PNG"), b.getvalue())[1])(
        io.BytesIO()), "PNG image: expected an 8-bit grayscale 143x1 JPEG"),
}


@pytest.mark.parametrize("case", sorted(BAD_FILES))
def test_a_bad_file_is_named_with_its_reason_and_skip_bad_loads_the_rest(tmp_path, case):
    make_bytes, reason = BAD_FILES[case]
    root = make_tree(tmp_path / "D", {"training": 3, "test": 2})
    bad = root / "test" / "LeftTurn" / "99Image.jpeg"
    bad.write_bytes(make_bytes())

    with pytest.raises(DatasetError) as error:
        load_dataset(root, NO_CACHE)
    assert str(bad) in str(error.value)
    assert reason in str(error.value)
    assert "--skip-bad" in str(error.value)
    assert [p.file for p in error.value.problems] == [str(bad)]

    ds = load_dataset(root, SKIP)
    assert [(p.file, reason in p.reason) for p in ds.skipped] == [(str(bad), True)]
    assert len(ds.split("training")) == 21 and len(ds.split("test")) == 14  # every good file loaded


def test_every_bad_file_is_listed_not_only_the_first(tmp_path):
    root = make_tree(tmp_path / "D", {"training": 2, "test": 2})
    bad = []
    for i, (case, (make_bytes, _)) in enumerate(sorted(BAD_FILES.items())):
        path = root / "training" / "Straight" / f"{100 + i}Image.jpeg"
        path.write_bytes(make_bytes())
        bad.append(str(path))
    with pytest.raises(DatasetError) as error:
        load_dataset(root, NO_CACHE)
    assert sorted(p.file for p in error.value.problems) == sorted(bad)
    ds = load_dataset(root, SKIP)
    assert sorted(p.file for p in ds.skipped) == sorted(bad)
    assert len(ds.split("training")) == 14


def test_an_unknown_state_folder_is_named_and_expected_states_listed(tmp_path):
    root = make_tree(tmp_path / "D", {"training": 2, "test": 1})
    stray = root / "training" / "Parking"
    stray.mkdir()
    (stray / "0Image.jpeg").write_bytes(_good())
    (stray / "1Image.jpeg").write_bytes(_good())
    with pytest.raises(DatasetError) as error:
        load_dataset(root, NO_CACHE)
    text = str(error.value)
    assert "unknown state folder 'Parking'" in text and "Crossing, EndSpeedLimit" in text
    assert str(stray / "0Image.jpeg") in text and str(stray / "1Image.jpeg") in text
    ds = load_dataset(root, SKIP)
    assert len(ds.skipped) == 2 and len(ds.split("training")) == 14


def test_a_state_missing_from_one_split_is_an_error_even_with_skip_bad(tmp_path):
    root = make_tree(tmp_path / "D", {"training": 2, "test": 1})
    for f in (root / "test" / "FinishLine").iterdir():
        f.unlink()
    (root / "test" / "FinishLine").rmdir()
    for config in (NO_CACHE, SKIP):
        with pytest.raises(DatasetError) as error:
            load_dataset(root, config)
        text = str(error.value)
        assert str(root / "test" / "FinishLine") in text
        assert "state FinishLine has no images in split test but 2 in training" in text


def test_train_and_test_with_different_state_sets_name_each_difference(tmp_path):
    root = tmp_path / "D"
    make_tree(root, {"training": 2}, states=["Crossing", "LeftTurn", "RightTurn"])
    make_tree(root, {"test": 2}, states=["Crossing", "Straight"])
    with pytest.raises(DatasetError) as error:
        load_dataset(root, NO_CACHE)
    text = str(error.value)
    assert "state LeftTurn has no images in split test" in text
    assert "state RightTurn has no images in split test" in text
    assert "state Straight has no images in split training" in text


def test_a_file_outside_a_state_folder_and_an_unknown_split_are_named(tmp_path):
    root = make_tree(tmp_path / "D", {"training": 1})
    (root / "training" / "notes.txt").write_text("hello")
    (root / "valid2" / "Straight").mkdir(parents=True)
    (root / "valid2" / "Straight" / "0Image.jpeg").write_bytes(_good())
    with pytest.raises(DatasetError) as error:
        load_dataset(root, NO_CACHE)
    reasons = {p.file: p.reason for p in error.value.problems}
    assert "file outside a state folder" in reasons[str(root / "training" / "notes.txt")]
    assert "unknown split folder 'valid2'" in reasons[str(root / "valid2" / "Straight" / "0Image.jpeg")]


def test_bad_files_inside_an_archive_are_named_archive_colon_member(tmp_path):
    root = make_tree(tmp_path / "D", {"training": 1})
    (root / "training" / "Straight" / "7Image.jpeg").write_bytes(b"")
    archive = tmp_path / "D.tar.gz"
    with tarfile.open(archive, "w:gz") as tf:
        tf.add(root, arcname="D")
    with pytest.raises(DatasetError, match=r"D\.tar\.gz:D/training/Straight/7Image\.jpeg: empty file"):
        load_dataset(archive, NO_CACHE)


def test_a_truncated_archive_is_a_clear_error(tmp_path):
    root = make_tree(tmp_path / "D", {"training": 2})
    archive = tmp_path / "D.tar.gz"
    with tarfile.open(archive, "w:gz") as tf:
        tf.add(root, arcname="D")
    archive.write_bytes(archive.read_bytes()[:300])
    with pytest.raises(DatasetError, match="the archive is corrupt or truncated"):
        load_dataset(archive, NO_CACHE)


def test_paths_that_are_not_datasets_say_what_was_expected(tmp_path):
    with pytest.raises(DatasetError, match="no such file or folder"):
        load_dataset(tmp_path / "nowhere", NO_CACHE)
    (tmp_path / "notes.txt").write_text("x")
    with pytest.raises(DatasetError, match=r"neither a folder nor a \.tar"):
        load_dataset(tmp_path / "notes.txt", NO_CACHE)
    (tmp_path / "empty").mkdir()
    with pytest.raises(DatasetError, match="holds no files"):
        load_dataset(tmp_path / "empty", NO_CACHE)
    (tmp_path / "two" / "a").mkdir(parents=True)
    (tmp_path / "two" / "a" / "x.jpeg").write_bytes(_good())
    with pytest.raises(DatasetError, match=r"no split folder \(training, traning or test\) found"):
        load_dataset(tmp_path / "two", NO_CACHE)


def test_audit_lists_every_bad_file_and_exits_nonzero(tmp_path):
    root = make_tree(tmp_path / "D", {"training": 2, "test": 1})
    (root / "test" / "Straight" / "5Image.jpeg").write_bytes(b"")
    (root / "training" / "Crossing" / "9Image.jpeg").write_bytes(_jpeg(np.zeros((2, 143), np.uint8)))
    report = audit([root])
    assert sorted(p.file for p in report.bad_files) == sorted(
        [str(root / "test" / "Straight" / "5Image.jpeg"), str(root / "training" / "Crossing" / "9Image.jpeg")])
    assert report.datasets[0].splits["training"]["total"] == 14  # the good files are still counted

    result = subprocess.run([sys.executable, "-m", "tinydrive.cli", "data", "audit", str(root), "--json"],
                            capture_output=True, text=True)
    assert result.returncode == 1
    shown = json.loads(result.stdout)
    assert {b["file"] for b in shown["bad_files"]} == {p.file for p in report.bad_files}
    assert all(b["reason"] for b in shown["bad_files"])


def test_cli_errors_are_one_message_on_stderr_without_traceback(tmp_path):
    root = make_tree(tmp_path / "D", {"training": 1})
    (root / "training" / "Straight" / "5Image.jpeg").write_bytes(b"")
    result = subprocess.run([sys.executable, "-m", "tinydrive.cli", "train", "--data", str(root), "--out",
                             str(tmp_path / "run"), "--epochs", "1", "--quiet"], capture_output=True, text=True)
    assert result.returncode != 0
    assert "error:" in result.stderr and "5Image.jpeg: empty file" in result.stderr
    assert "Traceback" not in result.stderr
    debug = subprocess.run([sys.executable, "-m", "tinydrive.cli", "--debug", "train", "--data", str(root),
                            "--out", str(tmp_path / "run"), "--epochs", "1", "--quiet"], capture_output=True,
                           text=True)
    assert "Traceback" in debug.stderr
    assert not (tmp_path / "run").exists()  # nothing half-written


def test_skip_bad_on_the_cli_lists_each_skipped_file(tmp_path):
    root = make_tree(tmp_path / "D", {"training": 2})
    (root / "training" / "Straight" / "5Image.jpeg").write_bytes(b"")
    result = subprocess.run([sys.executable, "-m", "tinydrive.cli", "train", "--data", str(root), "--out",
                             str(tmp_path / "run"), "--epochs", "1", "--seeds", "0", "--quiet", "--skip-bad",
                             "--model", "vnn1"], capture_output=True, text=True)
    assert result.returncode == 0, result.stderr
    assert f"skipped {root / 'training' / 'Straight' / '5Image.jpeg'}: empty file" in result.stderr
    meta = json.loads((tmp_path / "run" / "run.json").read_text())
    assert meta["data"]["rows"] == 14
    assert meta["data"]["skipped_files"][0]["reason"].startswith("empty file")
