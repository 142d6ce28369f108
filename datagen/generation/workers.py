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
    pending = deque(items)
    suspects: deque = deque()
    limit = max_in_flight or 2 * workers
    crashes: Counter = Counter()
    stats = {"done": 0, "pool_restarts": 0, "gave_up": 0}
    pool = _Pool(workers)
    inflight: dict[Future, tuple[Hashable, tuple]] = {}
    try:
        while pending or suspects or inflight:
            if stop is not None and stop():
                pending.clear()
                suspects.clear()
                if not inflight:
                    break
            if suspects:
                if not inflight:
                    key, args = suspects.popleft()
                    inflight[pool.ex.submit(fn, *args)] = (key, args)
            else:
                while pending and len(inflight) < limit:
                    key, args = pending.popleft()
                    inflight[pool.ex.submit(fn, *args)] = (key, args)
            done, _ = wait(list(inflight), return_when=FIRST_COMPLETED)
            alone = len(inflight) == 1
            broken = []
            for fut in done:
                key, args = inflight.pop(fut)
                try:
                    value = fut.result()
                except BrokenProcessPool:
                    broken.append((key, args))
                    continue
                on_result(key, value)
                stats["done"] += 1
            if not broken:
                continue
            for fut, (key, args) in list(inflight.items()):
                if fut.done() and not fut.cancelled() and fut.exception() is None:
                    on_result(key, fut.result())
                    stats["done"] += 1
                else:
                    broken.append((key, args))
            inflight.clear()
            pool.close(broken=True)
            pool = _Pool(workers)
            stats["pool_restarts"] += 1
            for key, args in broken:
                if alone:
                    crashes[key] += 1
                if crashes[key] >= MAX_CRASHES:
                    stats["gave_up"] += 1
                    if crash_result is None:
                        raise RuntimeError(f"task {key} crashed its worker {MAX_CRASHES} times")
                    on_result(key, crash_result(key))
                else:
                    suspects.append((key, args))
    finally:
        pool.close(broken=bool(inflight))
    return stats
