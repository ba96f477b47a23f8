"""Reading and writing the published layout: folders, archives, the cache, combinations."""

from __future__ import annotations

import io
import tarfile

import numpy as np
import pytest
from PIL import Image

from conftest import make_tree
from tinydrive.data import LoadConfig, combine, load_dataset, load_datasets
from tinydrive.data import reader as reader_module
from tinydrive.data.writer import write_dataset
from tinydrive.errors import DatasetError
from tinydrive.states import STATES


def _tar(folder, archive):
    with tarfile.open(archive, "w:gz") as tf:
        tf.add(folder, arcname=folder.name)
    return archive


def test_a_folder_and_its_tar_gz_load_to_the_same_rows(tmp_path):
    root = make_tree(tmp_path / "Dset-1.5", {"training": 4, "test": 2})
    from_folder = load_dataset(root, LoadConfig(cache=False))
    from_archive = load_dataset(_tar(root, tmp_path / "Dset-1.5.tar.gz"), LoadConfig(cache=False))
    for split in ("training", "test"):
        a, b = from_folder.split(split), from_archive.split(split)
        assert a.files == b.files
        np.testing.assert_array_equal(a.lines, b.lines)
        np.testing.assert_array_equal(a.states, b.states)
    assert from_folder.name == from_archive.name == "Dset-1.5"
    assert from_folder.metadata["acquisition_ms"] == 1.5
    assert len(from_folder.split("training")) == 4 * 7
    assert from_folder.split("training").lines.shape == (28, 143)


def test_a_folder_holding_the_root_loads_like_the_root(tmp_path):
    root = make_tree(tmp_path / "outer" / "Dset-2.0", {"training": 2})
    inner = load_dataset(root, LoadConfig(cache=False))
    outer = load_dataset(tmp_path / "outer", LoadConfig(cache=False))
    assert inner.split("training").files == outer.split("training").files
    assert outer.split("training").files[0].startswith("Dset-2.0/training/")


def test_the_misspelled_traning_folder_is_the_training_split(tmp_path):
    root = make_tree(tmp_path / "Dset-2.0+I1", {"traning": 2})
    ds = load_dataset(root, LoadConfig(cache=False))
    assert list(ds.splits) == ["training"]
    assert ds.split("traning") is ds.split("training")
    assert ds.sources[0]["split_folders"] == {"training": "traning"}
    assert ds.metadata["imitation_phase"] == 1 and ds.metadata["acquisition_ms"] == 2.0


def test_files_keep_their_frame_numbers_and_stream_order(tmp_path):
    root = make_tree(tmp_path / "D", {"test": 12})
    split = load_dataset(root, LoadConfig(cache=False)).split("test")
    order = split.stream_order()
    crossing = [split.frames[i] for i in order if split.states[i] == 0]
    assert crossing == list(range(12))  # numeric, not lexical (10 after 9)


def test_written_files_are_published_style_jpegs_and_read_back(tmp_path):
    source = load_dataset(make_tree(tmp_path / "src" / "D", {"training": 3, "test": 2}), LoadConfig(cache=False))
    out = tmp_path / "copy" / "D"
    written = write_dataset(source, out)
    assert len(written) == 7 * 5
    image = Image.open(written[0])
    assert (image.format, image.mode, image.size) == ("JPEG", "L", (143, 1))
    again = load_dataset(out, LoadConfig(cache=False))
    for split in ("training", "test"):
        np.testing.assert_array_equal(again.split(split).states, source.split(split).states)
        # JPEG at quality 75 is lossy; a second round trip stays close to the first.
        diff = np.abs(again.split(split).lines.astype(int) - source.split(split).lines.astype(int))
        assert diff.max() <= 12
    assert [f.rsplit("/", 1)[1] for f in again.split("test").files] == \
           [f.rsplit("/", 1)[1] for f in source.split("test").files]


def test_writing_never_overwrites_what_is_stored(tmp_path):
    source = load_dataset(make_tree(tmp_path / "src" / "D", {"training": 1}), LoadConfig(cache=False))
    out = tmp_path / "out"
    write_dataset(source, out)
    before = {p: p.read_bytes() for p in out.rglob("*.jpeg")}
    with pytest.raises(DatasetError, match="already exist; refusing to overwrite"):
        write_dataset(source, out)
    assert {p: p.read_bytes() for p in out.rglob("*.jpeg")} == before


def test_the_second_load_comes_from_the_content_hash_cache(tmp_path, monkeypatch):
    root = make_tree(tmp_path / "D", {"training": 3})
    config = LoadConfig(cache_dir=tmp_path / "cache")
    first = load_dataset(root, config)

    def no_decoding(data):
        raise AssertionError("decoded although the content is cached")

    monkeypatch.setattr(reader_module, "decode_line", no_decoding)
    second = load_dataset(root, config)
    np.testing.assert_array_equal(first.split("training").lines, second.split("training").lines)
    assert first.split("training").files == second.split("training").files


def test_changed_content_is_not_served_from_the_cache(tmp_path):
    root = make_tree(tmp_path / "D", {"training": 2})
    config = LoadConfig(cache_dir=tmp_path / "cache")
    first = load_dataset(root, config)
    target = root / "training" / "Straight" / "0Image.jpeg"
    buf = io.BytesIO()
    Image.fromarray(np.zeros((1, 143), np.uint8)).save(buf, "JPEG", quality=75)
    target.write_bytes(buf.getvalue())
    second = load_dataset(root, config)
    row = second.split("training").files.index("D/training/Straight/0Image.jpeg")
    assert second.split("training").lines[row].max() < 5
    assert first.sources[0]["sha256"] != second.sources[0]["sha256"]


def test_a_damaged_cache_entry_is_rebuilt(tmp_path):
    root = make_tree(tmp_path / "D", {"training": 2})
    config = LoadConfig(cache_dir=tmp_path / "cache")
    first = load_dataset(root, config)
    for entry in (tmp_path / "cache").glob("*.npz"):
        entry.write_bytes(b"garbage")
    second = load_dataset(root, config)
    np.testing.assert_array_equal(first.split("training").lines, second.split("training").lines)


def test_combining_sets_is_one_call_split_by_split(tmp_path):
    a = make_tree(tmp_path / "Dset-2.0", {"training": 2, "test": 1}, seed=1)
    b = make_tree(tmp_path / "Dset-1.0", {"training": 3, "test": 1}, seed=2)
    both = load_datasets([a, b], LoadConfig(cache=False), name="Dset-All")
    assert both.name == "Dset-All"
    assert len(both.split("training")) == 7 * 5
    assert len(both.split("test")) == 7 * 2
    assert [s["name"] for s in both.sources] == ["Dset-2.0", "Dset-1.0"]
    assert both.split("training").files[0].startswith("Dset-2.0/")
    assert both.split("training").files[-1].startswith("Dset-1.0/")
    assert combine([both]) is both


def test_published_archive_loads_every_row(published):
    ds = load_dataset(published / "Dset-1.0.tar.gz")
    assert len(ds.split("training")) == 7000 and len(ds.split("test")) == 2466
    assert set(ds.split("test").counts()) == set(STATES)
    assert ds.metadata["acquisition_ms"] == 1.0
    assert ds.split("training").lines.dtype == np.uint8


def _raw_tree(root, per_state: int = 3, seed: int = 0):
    """A recording of raw sensor values: a dark floor, a white track whose level spans the table's knee,
    black edge lines (what a car's camera gives before any table)."""
    from tinydrive.data.writer import encode_line

    rng = np.random.default_rng(seed)
    for split in ("training", "test"):
        for state in STATES:
            (root / split / state).mkdir(parents=True, exist_ok=True)
            for n in range(per_state):
                line = np.full(143, 20.0)
                white = rng.uniform(60, 200)
                line[30:110] = np.linspace(white * 0.7, white, 80)
                line[30:34] = line[106:110] = 15
                (root / split / state / f"{n}Image.jpeg").write_bytes(
                    encode_line(np.clip(line + rng.normal(0, 2, 143), 0, 255).astype(np.uint8)))
    return root


def test_a_raw_recording_is_passed_through_the_published_table_and_a_passed_one_is_refused(tmp_path, capsys):
    """`tinydrive data lut RAW --out SET`: every line through apply_published_lut (JPEG's loss aside), states
    and file names kept; a set that looks passed through already, and an existing file, are refused."""
    from test_hardening import run_cli
    from tinydrive.data.lut import apply_published_lut, looks_through_table

    raw = load_dataset(_raw_tree(tmp_path / "raw"), LoadConfig(cache=False))
    assert not looks_through_table(raw.split("training").lines)
    code, out, err = run_cli(capsys, "data", "lut", tmp_path / "raw", "--out", tmp_path / "pub")
    assert code == 0 and "42 lines through the table (training 21, test 21)" in out, err
    passed = load_dataset(tmp_path / "pub", LoadConfig(cache=False))
    for split in ("training", "test"):
        np.testing.assert_array_equal(passed.split(split).states, raw.split(split).states)
        assert [f.split("/", 1)[1] for f in passed.split(split).files] == \
            [f.split("/", 1)[1] for f in raw.split(split).files]
        diff = np.abs(passed.split(split).lines.astype(int) - apply_published_lut(raw.split(split).lines).astype(int))
        assert diff[:, 2:142].max() <= 12  # a second JPEG round trip (quality 75)
    assert looks_through_table(passed.split("training").lines)
    code, _, err = run_cli(capsys, "data", "lut", tmp_path / "pub", "--out", tmp_path / "twice")
    assert code == 1 and "pub: its lines look passed through the table already" in err
    assert not (tmp_path / "twice").exists()
    before = {p: p.read_bytes() for p in (tmp_path / "pub").rglob("*.jpeg")}
    code, _, err = run_cli(capsys, "data", "lut", tmp_path / "raw", "--out", tmp_path / "pub")
    assert code == 1 and "already exist; refusing to overwrite" in err
    assert {p: p.read_bytes() for p in (tmp_path / "pub").rglob("*.jpeg")} == before
