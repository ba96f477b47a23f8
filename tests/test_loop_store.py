"""The loop's sample store: one transaction per batch, nothing committed is lost, damage is named."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from tinydrive.errors import RunError
from tinydrive.loop.store import SampleBatch, SampleStore
from tinydrive.states import LINE_WIDTH


def _batch(n: int, seed: int = 0, state: int | None = None) -> SampleBatch:
    rng = np.random.default_rng(seed)
    states = rng.integers(0, 7, n) if state is None else np.full(n, state)
    return SampleBatch(lines=rng.integers(0, 256, (n, LINE_WIDTH), dtype=np.uint8), expert_state=states,
                       student_state=rng.integers(0, 7, n), truth=states, confidence=rng.random(n),
                       driver=np.array(["expert"] * n), car=np.arange(n), step=np.full(n, 3),
                       exposure_ms=np.ones(n), expert_exposure_ms=np.full(n, 2.5), light_dn_per_ms=np.full(n, 99.0))


def test_samples_come_back_as_stored_per_phase_and_as_an_expert_labelled_dataset(tmp_path):
    a, b = _batch(5, 1), _batch(3, 2)
    with SampleStore(tmp_path / "s.sqlite") as store:
        assert store.add("+25%", 7, a) == 5 and store.add("+50%", 8, b) == 3
        assert store.count() == 8 and store.counts() == {"+25%": 5, "+50%": 3}
        first = store.read(["+25%"])
        assert np.array_equal(first.lines, a.lines) and np.array_equal(first.expert_state, a.expert_state)
        both = store.dataset().split("training")
        assert np.array_equal(both.lines, np.concatenate([a.lines, b.lines]))
        assert np.array_equal(both.states, np.concatenate([a.expert_state, b.expert_state]))
        assert store.count([]) == 0 and len(store.read([])) == 0
    with SampleStore(tmp_path / "s.sqlite") as again:  # reopened: still there
        again.check()
        assert again.count() == 8


def test_a_batch_with_a_bad_value_is_refused_whole(tmp_path):
    with SampleStore(tmp_path / "s.sqlite") as store:
        store.add("+25%", 0, _batch(4))
        bad = _batch(6)
        bad.expert_state[5] = 9
        with pytest.raises(RunError, match=r"s\.sqlite: refused a sample batch of phase '\+25%'.*nothing"):
            store.add("+25%", 0, bad)
        assert store.count() == 4


def test_a_file_that_is_not_a_store_or_is_damaged_is_named(tmp_path):
    junk = tmp_path / "junk.sqlite"
    junk.write_bytes(b"this is not a database" * 100)
    with pytest.raises(RunError, match="junk.sqlite: not a readable sample store"):
        SampleStore(junk)
    path = tmp_path / "s.sqlite"
    with SampleStore(path) as store:
        for i in range(40):
            store.add("+25%", 0, _batch(50, i))
        store._db.execute("PRAGMA wal_checkpoint(TRUNCATE)")
    data = bytearray(path.read_bytes())
    data[len(data) // 2:len(data) // 2 + 4096] = b"\xff" * 4096  # a damaged page in the middle
    path.write_bytes(bytes(data))
    with pytest.raises(RunError, match="s.sqlite: .*(damaged|not a readable)"):
        store = SampleStore(path)
        store.check()
        store.read()


WRITER = r"""
import sys, numpy as np
sys.path.insert(0, sys.argv[2])
from test_loop_store import _batch
from tinydrive.loop.store import SampleStore
store = SampleStore(sys.argv[1])
i = 0
while True:
    store.add("+25%", i, _batch(100, i, state=i % 7))
    print(i, flush=True)
    i += 1
"""


def test_a_kill_during_collection_loses_no_committed_batch_and_leaves_no_partial_one(tmp_path):
    path = tmp_path / "s.sqlite"
    proc = subprocess.Popen([sys.executable, "-c", WRITER, str(path), os.path.dirname(__file__)],
                            stdout=subprocess.PIPE, text=True)
    committed = -1
    deadline = time.time() + 60
    while committed < 20 and time.time() < deadline:
        committed = int(proc.stdout.readline())
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    with SampleStore(path) as store:
        store.check()
        samples = store.read()
        n = len(samples)
        assert n % 100 == 0 and n >= 100 * (committed + 1)
        for k in range(n // 100):  # every batch whole and in order: state k % 7, lines as written
            assert np.array_equal(samples.lines[100 * k:100 * (k + 1)], _batch(100, k, state=k % 7).lines)
            assert (samples.expert_state[100 * k:100 * (k + 1)] == k % 7).all()
