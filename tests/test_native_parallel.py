"""Independent calls run two at a time in worker processes, in order, with their errors; here when they cannot."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

from tinydrive.errors import ConfigError
from tinydrive.native import run_parallel


def _pid_and_square(x: int) -> tuple[int, int]:
    return os.getpid(), x * x


def _refuse(x: int) -> int:
    raise ConfigError(f"value {x}: refused")


def test_calls_run_in_worker_processes_and_come_back_in_order():
    done = []
    results = run_parallel([(_pid_and_square, (x,), {}) for x in range(6)], workers=2, on_done=done.append)
    assert [r[1] for r in results] == [x * x for x in range(6)]
    assert sorted(done) == list(range(6))
    if (os.cpu_count() or 1) >= 2:
        assert os.getpid() not in {pid for pid, _ in results}


def test_the_first_error_of_a_call_is_raised_with_its_type_and_message():
    with pytest.raises(ConfigError, match="value 3: refused"):
        run_parallel([(_pid_and_square, (1,), {}), (_refuse, (3,), {}), (_pid_and_square, (2,), {})], workers=2)


def test_a_program_read_from_stdin_runs_the_calls_here_with_a_warning():
    program = ("from tinydrive.native import run_parallel\n"
               "import operator\n"
               "print(run_parallel([(operator.mul, (x, x), {}) for x in range(4)], workers=2))\n")
    result = subprocess.run([sys.executable, "-"], input=program, capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr[-2000:]
    assert result.stdout.strip() == "[0, 1, 4, 9]"
    if (os.cpu_count() or 1) >= 2:
        assert "running the remaining 4 of 4 here" in result.stderr


def _sleep(seconds: float) -> float:
    import time

    time.sleep(seconds)
    return seconds


def test_an_error_stops_the_running_calls_and_drops_those_not_started():
    import time

    start = time.perf_counter()
    with pytest.raises(ConfigError):
        run_parallel([(_refuse, (1,), {}), (_sleep, (30,), {}), (_sleep, (30,), {}), (_sleep, (30,), {})],
                     workers=2)
    assert time.perf_counter() - start < 20  # the sleeping worker terminated, the others never started
