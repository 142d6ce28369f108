"""Ray Core as the engine for many machines (optional extra ``ray``, pinned ``ray==2.60.0``).

:func:`run_ray` has the interface of :func:`datagen.generation.workers.run_local`. Every item becomes a
``@ray.remote(num_cpus=1, max_retries=3)`` task running the same job function as the local pool;
a phase-2 task writes its own episode file (atomically) to the output directory, which must be
storage every node sees, and returns a small dict. At most about twice the cluster's CPUs are in
flight (``ray.wait``). ``address``: ``"local"`` starts a private local instance (``num_cpus`` =
this machine's cores, no dashboard); anything else (``"auto"``, ``"ray://host:10001"``, ``host:6379``)
is passed to ``ray.init``. Usage statistics are off (``RAY_USAGE_STATS_ENABLED=0``).

The work unit is whatever the caller submits (``generate``'s phases, ``closed-loop``'s tasks,
``dagger``'s collection rollouts and probes). Input files that workers must read
but that need not live on shared storage (a model checkpoint) travel through the object store:
``files=[path]`` puts each file's bytes once (``ray.put``); on a worker, a positional argument equal to
that path is replaced by a local copy named by the content's SHA-256 under the node's temporary
directory, written once per node and atomically. Results thus depend only on the bytes, never on
which node ran a task. See docs/cluster.md for starting a cluster.
"""

from __future__ import annotations

import hashlib
import os
import tempfile
from collections.abc import Callable, Hashable, Iterable
from pathlib import Path
from typing import Any

from parksim.errors import UserError

RAY_VERSION = "2.60.0"
_REMOTES: dict[Any, Any] = {}


def _ray():
    os.environ["RAY_USAGE_STATS_ENABLED"] = "0"
    try:
        import ray
    except ImportError:
        raise UserError(f"--workers ray:ADDRESS needs Ray: pip install 'parksim[ray]' (ray=={RAY_VERSION})") from None
    if ray.__version__ != RAY_VERSION:
        raise UserError(f"--workers ray:ADDRESS needs ray=={RAY_VERSION}, found {ray.__version__}")
    return ray


def connect(address: str, num_cpus: int | None = None):
    """Initialise Ray once per process for ``address`` and return the module. A private local instance
    (``"local"``) stays on the loopback interface (Ray's single-machine mode)."""
    if address == "local":
        os.environ.setdefault("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")  # read when ray is first imported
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
    _notices_to_stderr()
    return ray


def _notices_to_stderr() -> None:
    """Ray 2.60's driver prints the cluster's notices ("Task ... failed. There are 3 retries remaining")
    on stdout, where they would corrupt a command's ``--json`` output: send them to stderr. Patches the
    module function its listener thread calls (the version is pinned, :data:`RAY_VERSION`)."""
    import ray._private.worker as w

    if getattr(w.print_to_stdstream, "_parksim", False):
        return
    original = w.print_to_stdstream

    def to_stderr(data, ignore_prefix: bool):
        return original({**data, "is_err": True}, ignore_prefix)

    to_stderr._parksim = True
    w.print_to_stdstream = to_stderr


def _remote(ray, fn):
    if fn not in _REMOTES:
        _REMOTES[fn] = ray.remote(num_cpus=1, max_retries=3)(fn)
    return _REMOTES[fn]


def local_copy(digest: str, suffix: str, ref) -> str:
    """On a worker: the path of this node's copy of a shipped file (``digest`` its SHA-256 hex), fetched
    from the object store (``ref``: its bytes) and written atomically on first use."""
    d = Path(tempfile.gettempdir()) / "parksim-ray-files"
    path = d / f"{digest}{suffix}"
    if not path.is_file():
        import ray

        data = ray.get(ref)
        if hashlib.sha256(data).hexdigest() != digest:
            raise RuntimeError(f"shipped file {digest[:12]} arrived corrupted")
        d.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=d, prefix=".part-")
        with os.fdopen(fd, "wb") as f:
            f.write(data)
        os.replace(tmp, path)
    return str(path)


def _with_files(fn: Callable[..., Any], shipped: dict[str, tuple[str, str, Any]], *args):
    """Worker side of ``files=``: swap each positional argument naming a shipped file for the local copy."""
    args = tuple(local_copy(*shipped[a]) if isinstance(a, str) and a in shipped else a for a in args)
    return fn(*args)


def ship_files(ray, paths: Iterable[str]) -> dict[str, tuple[str, str, Any]]:
    """``path -> (sha256, suffix, object ref of the bytes)`` for each file, put into the object store once."""
    out = {}
    for p in paths:
        data = Path(p).read_bytes()
        out[str(p)] = (hashlib.sha256(data).hexdigest(), Path(p).suffix, ray.put(data))
    return out


def run_ray(fn: Callable[..., Any], items: Iterable[tuple[Hashable, tuple]], on_result: Callable[[Hashable, Any], None],
            address: str = "local", crash_result: Callable[[Hashable], Any] | None = None,
            max_in_flight: int | None = None, stop: Callable[[], bool] | None = None,
            files: Iterable[str] = ()) -> dict[str, int]:
    """Run ``fn(*args)`` for every ``(key, args)`` as Ray tasks; ``on_result(key, value)`` per result.

    The contract of :func:`datagen.generation.workers.run_local` (results in completion order, keyed).
    A task whose worker or node dies is retried by Ray (``max_retries=3``); one that still fails gets
    ``crash_result(key)`` (or raises). An exception raised by ``fn`` itself propagates. Once
    ``stop()`` returns true nothing new is submitted; the tasks in flight finish. ``files``: local
    paths shipped through the object store (see the module docstring) instead of shared storage.
    """
    ray = connect(address)
    from ray.exceptions import LocalRayletDiedError, NodeDiedError, ObjectLostError, RayTaskError, WorkerCrashedError

    shipped = ship_files(ray, files)
    if shipped:
        trampoline = _remote(ray, _with_files)

        def submit(args):
            return trampoline.remote(fn, shipped, *args)
    else:
        remote = _remote(ray, fn)

        def submit(args):
            return remote.remote(*args)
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
            inflight[submit(args)] = key
        ready, _ = ray.wait(list(inflight), num_returns=1)
        for ref in ready:
            key = inflight.pop(ref)
            try:
                value = ray.get(ref)
            except RayTaskError as e:
                raise e.as_instanceof_cause() from None
            except (WorkerCrashedError, NodeDiedError, LocalRayletDiedError, ObjectLostError):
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
