"""The supervised process pool survives a worker killed mid-task."""

import os
import signal
from pathlib import Path

import pytest

from datagen.generation.workers import MAX_CRASHES, run_local


def square_or_die(i: int, marker: str, die_on: int) -> int:
    """Return i * i; the first time item ``die_on`` runs, SIGKILL this worker process."""
    if i == die_on and not os.path.exists(marker):
        Path(marker).write_text("died once")
        os.kill(os.getpid(), signal.SIGKILL)
    return i * i


def always_die(i: int) -> int:
    if i == 3:
        os.kill(os.getpid(), signal.SIGKILL)
    return i


def test_pool_recovers_from_a_killed_worker(tmp_path):
    marker = str(tmp_path / "marker")
    got = {}
    stats = run_local(square_or_die, [(i, (i, marker, 5)) for i in range(12)], 2, got.__setitem__)
    assert got == {i: i * i for i in range(12)}
    assert stats["pool_restarts"] >= 1 and os.path.exists(marker)


def test_pool_gives_up_on_an_item_that_always_crashes():
    got = {}
    stats = run_local(always_die, [(i, (i,)) for i in range(6)], 2, got.__setitem__, crash_result=lambda k: "crashed")
    assert got[3] == "crashed" and all(got[i] == i for i in range(6) if i != 3)
    assert stats["gave_up"] == 1 and stats["pool_restarts"] >= MAX_CRASHES


def test_exceptions_in_tasks_propagate():
    with pytest.raises(ZeroDivisionError):
        run_local(divmod, [(0, (1, 0))], 1, lambda k, v: None)


def test_stop_starts_nothing_new():
    got = {}
    run_local(pow, [(i, (i, 2)) for i in range(100)], 2, got.__setitem__, stop=lambda: len(got) >= 3)
    assert 3 <= len(got) <= 3 + 4 and all(got[k] == k * k for k in got)
