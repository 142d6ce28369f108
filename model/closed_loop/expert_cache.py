"""The expert's comparison runs, kept on disk by task, settings and code version.

Every model task of ``parksim closed-loop`` (without ``--no-expert``) also drives the Hybrid A* expert on the
same task, for the gear-shift comparison. That run is a function of the task, the loop's episode and expert
settings and the code alone -- not of the planner being evaluated -- so a second evaluation of another
planner on the same tasks reads it back instead of driving the expert again.

The key (:func:`run_key`) is the SHA-256 of the task, every setting the expert's drive reads (the episode's
limits, the simulator preset, the driver, the expert's re-plan rule and timeouts, the follower it drives
with, the lot and the look when not ``plain``: ``varied`` places clutter the expert drives around) and :func:`code_digest`, a hash of the source of every module the drive runs (``parksim``,
``datagen`` and ``model/closed_loop``): a change anywhere in that code is another key. A run whose
expert planner failed is not kept (its solve is bounded by a wall-clock safety net). Files are written
atomically (``.tmp`` + rename), one per run, ``<dir>/<key[:2]>/<key>.json``; the default directory is
``$PARKSIM_CACHE_DIR/expert_runs`` (``~/.cache/parksim/expert_runs`` when the variable is unset).
"""

from __future__ import annotations

import hashlib
import json
import os
from dataclasses import asdict
from functools import lru_cache
from pathlib import Path

from model.closed_loop.results import ExpertRun

ROOT = Path(__file__).resolve().parents[2]
SOURCES = ("parksim", "datagen", "model/closed_loop")


@lru_cache(maxsize=1)
def code_digest() -> str:
    """SHA-256 (hex) over the path and bytes of every ``.py`` file under :data:`SOURCES`, in sorted order."""
    h = hashlib.sha256()
    for sub in SOURCES:
        for p in sorted((ROOT / sub).rglob("*.py")):
            h.update(str(p.relative_to(ROOT)).encode())
            h.update(b"\0")
            h.update(p.read_bytes())
    return h.hexdigest()


def default_dir() -> Path:
    """``$PARKSIM_CACHE_DIR/expert_runs``, or ``~/.cache/parksim/expert_runs``."""
    base = os.environ.get("PARKSIM_CACHE_DIR") or os.path.join(os.path.expanduser("~"), ".cache", "parksim")
    return Path(base) / "expert_runs"


def run_key(task: tuple, cfg) -> str:
    """The key of the expert's run of ``task`` ``(slot, spawn, seed)`` under ``cfg`` (a ClosedLoopConfig)."""
    what = {"task": [str(task[0]), int(task[1]), int(task[2])], "max_time": cfg.max_time,
            "settle_time": cfg.settle_time, "outbound_radius": cfg.outbound_radius, "sim_preset": cfg.sim_preset,
            "driver": cfg.driver, "min_segment": cfg.min_segment, "expert_plan_timeout": cfg.expert_plan_timeout,
            "expert_max_replans": cfg.expert_max_replans, "follower": cfg.expert_follower().to_dict(),
            "code": code_digest()}
    if getattr(cfg, "lot", None) is not None:
        what["lot"] = cfg.lot
    if getattr(cfg, "visual", "plain") != "plain":  # a look may hold clutter, which the expert avoids
        what["visual"] = cfg.visual
    return hashlib.sha256(json.dumps(what, sort_keys=True).encode()).hexdigest()


class ExpertRunCache:
    """The runs under ``root`` (see the module docstring): :meth:`get` / :meth:`put` by key."""

    def __init__(self, root: str | Path | None = None):
        self.root = Path(root) if root is not None else default_dir()

    def _path(self, key: str) -> Path:
        return self.root / key[:2] / f"{key}.json"

    def get(self, key: str) -> ExpertRun | None:
        """The kept run, or None (none kept, or an unreadable file: the run is driven again)."""
        try:
            return ExpertRun(**json.loads(self._path(key).read_text()))
        except (OSError, ValueError, TypeError):
            return None

    def put(self, key: str, run: ExpertRun) -> None:
        """Keep ``run`` (not a planner failure); a cache that cannot be written is passed over."""
        if run.outcome == "planner_failure":
            return
        path = self._path(key)
        tmp = path.with_name(f"{path.name}.{os.getpid()}.tmp")
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            tmp.write_text(json.dumps(asdict(run)))
            os.replace(tmp, path)
        except OSError:
            tmp.unlink(missing_ok=True)
