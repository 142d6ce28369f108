"""Running many tasks on the local cores: a supervised process pool.

:func:`run_local` maps a picklable function over ``(key, args)`` items with a
``ProcessPoolExecutor`` (``spawn`` start method: each worker starts clean, which OpenGL contexts
need). At most ``2 * workers`` items are in flight. A worker that dies (SIGKILL, a crash inside a
C library) breaks the whole pool (``BrokenProcessPool``): the pool is recreated and every item
that was in flight is retried, alone, one at a time; an item that crashes alone three times is
given up (``crash_result``). Results are handed to ``on_result`` in completion order; callers must
not depend on that order (``datagen.generation.generate`` keys everything by the item's index).
"""

from __future__ import annotations

import multiprocessing as mp
import os
from collections import Counter, deque
from collections.abc import Callable, Hashable, Iterable
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from typing import Any

from parksim.cli_args import default_workers  # noqa: F401  (re-exported: all the cores this process may use)

MAX_CRASHES = 3
WORKER_ENV = {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "NUMBA_NUM_THREADS": "1",
              "LP_NUM_THREADS": "0"}


def _init_worker() -> None:
    for k, v in WORKER_ENV.items():
        os.environ.setdefault(k, v)


class _Pool:
    def __init__(self, workers: int):
        # the environment is inherited at spawn time; set it before the children start
        for k, v in WORKER_ENV.items():
            os.environ.setdefault(k, v)
        self.ex = ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("spawn"),
                                      initializer=_init_worker)

    def close(self, broken: bool = False) -> None:
        self.ex.shutdown(wait=not broken, cancel_futures=True)


class _Supervisor:
    """One :func:`run_local` call's state: the items still to start, the suspects (items that were in
    flight when a worker died; they run alone), crash counts, the pool and the items in flight."""

    def __init__(self, fn: Callable[..., Any], items: Iterable[tuple[Hashable, tuple]], workers: int,
                 on_result: Callable[[Hashable, Any], None], crash_result: Callable[[Hashable], Any] | None,
                 limit: int):
        self.fn, self.workers, self.on_result, self.crash_result, self.limit = fn, workers, on_result, crash_result, limit
        self.pending = deque(items)
        self.suspects: deque = deque()
        self.crashes: Counter = Counter()
        self.stats = {"done": 0, "pool_restarts": 0, "gave_up": 0}
        self.pool = _Pool(workers)
        self.inflight: dict[Future, tuple[Hashable, tuple]] = {}

    def busy(self) -> bool:
        return bool(self.pending or self.suspects or self.inflight)

    def drop_unstarted(self) -> None:
        self.pending.clear()
        self.suspects.clear()

    def _start(self, key: Hashable, args: tuple) -> None:
        self.inflight[self.pool.ex.submit(self.fn, *args)] = (key, args)

    def submit(self) -> None:
        """Start one suspect when nothing is in flight, otherwise (no suspects) fill up to ``limit``."""
        if self.suspects:
            if not self.inflight:
                self._start(*self.suspects.popleft())
        else:
            while self.pending and len(self.inflight) < self.limit:
                self._start(*self.pending.popleft())

    def _deliver(self, key: Hashable, value: Any) -> None:
        self.on_result(key, value)
        self.stats["done"] += 1

    def collect(self, done) -> list[tuple[Hashable, tuple]]:
        """Hand on the results of the finished futures ``done``; returns the items a broken pool lost."""
        broken = []
        for fut in done:
            key, args = self.inflight.pop(fut)
            try:
                value = fut.result()
            except BrokenProcessPool:
                broken.append((key, args))
                continue
            self._deliver(key, value)
        return broken

    def restart(self, broken: list[tuple[Hashable, tuple]], alone: bool) -> None:
        """After a worker died: keep what finished, recreate the pool, count a crash against an item that
        ran ``alone`` and make every lost item a suspect, or give it up after :data:`MAX_CRASHES`."""
        for fut, (key, args) in list(self.inflight.items()):
            if fut.done() and not fut.cancelled() and fut.exception() is None:
                self._deliver(key, fut.result())
            else:
                broken.append((key, args))
        self.inflight.clear()
        self.pool.close(broken=True)
        self.pool = _Pool(self.workers)
        self.stats["pool_restarts"] += 1
        for key, args in broken:
            if alone:
                self.crashes[key] += 1
            if self.crashes[key] >= MAX_CRASHES:
                self.stats["gave_up"] += 1
                if self.crash_result is None:
                    raise RuntimeError(f"task {key} crashed its worker {MAX_CRASHES} times")
                self.on_result(key, self.crash_result(key))
            else:
                self.suspects.append((key, args))


def run_local(fn: Callable[..., Any], items: Iterable[tuple[Hashable, tuple]], workers: int,
              on_result: Callable[[Hashable, Any], None], crash_result: Callable[[Hashable], Any] | None = None,
              max_in_flight: int | None = None, stop: Callable[[], bool] | None = None) -> dict[str, int]:
    """Run ``fn(*args)`` for every ``(key, args)`` on ``workers`` processes.

    ``on_result(key, value)`` gets each return value. An exception raised by ``fn`` propagates
    (after the pool is shut down): it is a bug, not bad luck. When a worker dies, the items that
    were in flight become suspects and run one at a time until each has finished or has crashed
    alone :data:`MAX_CRASHES` times; such an item gets ``crash_result(key)`` (or ``RuntimeError``
    when ``crash_result`` is ``None``). Once ``stop()`` returns true nothing new is started; the
    items in flight finish. Returns counters: ``done``, ``pool_restarts``, ``gave_up``.
    """
    if workers < 1:
        raise ValueError("workers must be at least 1")
    sup = _Supervisor(fn, items, workers, on_result, crash_result, max_in_flight or 2 * workers)
    try:
        while sup.busy():
            if stop is not None and stop():
                sup.drop_unstarted()
                if not sup.inflight:
                    break
            sup.submit()
            done, _ = wait(list(sup.inflight), return_when=FIRST_COMPLETED)
            alone = len(sup.inflight) == 1
            broken = sup.collect(done)
            if broken:
                sup.restart(broken, alone)
    finally:
        sup.pool.close(broken=bool(sup.inflight))
    return sup.stats
