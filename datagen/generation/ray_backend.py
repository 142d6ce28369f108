"""Ray Core as the engine for many machines (optional extra ``ray``, pinned ``ray==2.60.0``).

:func:`run_ray` has the interface of :func:`datagen.generation.workers.run_local`. Every item becomes a
``@ray.remote(num_cpus=1, max_retries=3)`` task running the same job function as the local pool;
a phase-2 task writes its own episode file (atomically) to the output directory, which must be
storage every node sees, and returns a small dict. At most about twice the cluster's CPUs are in
flight (``ray.wait``). ``address``: ``"local"`` starts a private local instance (``num_cpus`` =
this machine's cores, no dashboard); anything else (``"auto"``, ``"ray://host:10001"``, ``host:6379``)
is passed to ``ray.init``. Usage statistics are off (``RAY_USAGE_STATS_ENABLED=0``).
"""

from __future__ import annotations

import os
from typing import Any, Callable, Hashable, Iterable

from parksim.errors import UserError

RAY_VERSION = "2.60.0"
_REMOTES: dict[Any, Any] = {}


def _ray():
    os.environ["RAY_USAGE_STATS_ENABLED"] = "0"
    try:
        import ray
    except ImportError:
        raise UserError(f"--ray needs Ray: pip install 'parksim[ray]' (ray=={RAY_VERSION})") from None
    if ray.__version__ != RAY_VERSION:
        raise UserError(f"--ray needs ray=={RAY_VERSION}, found {ray.__version__}")
    return ray


def connect(address: str, num_cpus: int | None = None):
    """Initialise Ray once per process for ``address`` and return the module."""
    ray = _ray()
    if ray.is_initialized():
        return ray
    from datagen.generation.workers import WORKER_ENV, default_workers

    env = {"env_vars": {**WORKER_ENV, "RAY_USAGE_STATS_ENABLED": "0"}}
    try:
        if address == "local":
            ray.init(num_cpus=num_cpus or default_workers(), include_dashboard=False, log_to_driver=False,
                     runtime_env=env, configure_logging=False)
        else:
            ray.init(address=address, log_to_driver=False, runtime_env=env, configure_logging=False)
    except ConnectionError as e:
        raise UserError(f"cannot connect to the Ray cluster at {address!r}: {e}") from None
    return ray


def _remote(ray, fn):
    if fn not in _REMOTES:
        _REMOTES[fn] = ray.remote(num_cpus=1, max_retries=3)(fn)
    return _REMOTES[fn]


def run_ray(fn: Callable[..., Any], items: Iterable[tuple[Hashable, tuple]], on_result: Callable[[Hashable, Any], None],
            address: str = "local", crash_result: Callable[[Hashable], Any] | None = None,
            max_in_flight: int | None = None, stop: Callable[[], bool] | None = None) -> dict[str, int]:
    """Run ``fn(*args)`` for every ``(key, args)`` as Ray tasks; ``on_result(key, value)`` per result.

    A task whose worker dies is retried by Ray (``max_retries=3``); one that still fails gets
    ``crash_result(key)`` (or raises). An exception raised by ``fn`` itself propagates. Once
    ``stop()`` returns true nothing new is submitted; the tasks in flight finish.
    """
    ray = connect(address)
    from ray.exceptions import RayTaskError, WorkerCrashedError

    remote = _remote(ray, fn)
    limit = max_in_flight or max(2, 2 * int(ray.cluster_resources().get("CPU", 1)))
    pending = list(items)[::-1]
    inflight: dict[Any, Hashable] = {}
    stats = {"done": 0, "pool_restarts": 0, "gave_up": 0}
    while pending or inflight:
        if stop is not None and stop():
            pending.clear()
            if not inflight:
                break
        while pending and len(inflight) < limit:
            key, args = pending.pop()
            inflight[remote.remote(*args)] = key
        ready, _ = ray.wait(list(inflight), num_returns=1)
        for ref in ready:
            key = inflight.pop(ref)
            try:
                value = ray.get(ref)
            except RayTaskError as e:
                raise e.as_instanceof_cause() from None
            except WorkerCrashedError:
                stats["gave_up"] += 1
                if crash_result is None:
                    raise RuntimeError(f"task {key} crashed its Ray worker repeatedly") from None
                value = crash_result(key)
            on_result(key, value)
            stats["done"] += 1
    return stats


def shutdown() -> None:
    """Stop this process's Ray connection (and a local instance started by it)."""
    try:
        import ray
    except ImportError:
        return
    if ray.is_initialized():
        ray.shutdown()
    _REMOTES.clear()
