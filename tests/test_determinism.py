"""Episodes depend on the seeds alone, not on the clock: a raw task drives the same episode in a
fresh process with an empty numba cache (the first solve waits for the JIT), again warm in that
process, and in another process on a busy CPU; a clock that runs out mid-search gives a reported
planner failure, never a different route."""

import hashlib
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from datagen.driving import route as driver_planning
from datagen.driving.episode import run_episode
from datagen.generation import job
from datagen.generation.generate import raw_spec
from datagen.planning import hybrid_astar
from parksim.tasks import Task, make_scene

ROOT = Path(__file__).resolve().parent.parent
FIELDS = ("t", "state", "gear", "controls", "control_gear", "clearance", "contact", "phase", "plan_index")

# Drives raw task 0 of generation seed 0 (as `parksim generate` makes it) sys.argv[1] times in this
# process and prints one JSON line per episode: outcome, frames, shots and a hash of every array.
CHILD = """
import hashlib, json, sys
import numpy as np
from datagen.generation import job
from datagen.driving.episode import run_episode
from datagen.generation.generate import raw_spec
from parksim.tasks import Task, make_scene

spec = raw_spec(0, 0, job.driver_names())
for _ in range(int(sys.argv[1])):
    r = run_episode(make_scene(Task(spec.slot, spec.spawn, spec.seed)), spec.driver, spec.driver_seed)
    h = hashlib.sha256((r.outcome + r.reason).encode())
    for f in %r:
        h.update(np.ascontiguousarray(getattr(r, f)).tobytes())
    for p in r.plans:
        h.update(np.ascontiguousarray(p.rows()).tobytes())
    print(json.dumps({"outcome": r.outcome, "frames": len(r.t), "shots": r.n_shots, "hash": h.hexdigest(),
                      "plans": [{k: i.get(k) for k in ("success", "reason", "expansions", "staging", "margin_scale")}
                                for i in r.plan_info], "wall_s": r.wall_time_s}), flush=True)
""".replace("%r", repr(FIELDS))


def _episodes(cache_dir: Path, runs: int) -> list[dict]:
    env = {**os.environ, "NUMBA_CACHE_DIR": str(cache_dir), "PYTHONPATH": str(ROOT)}
    env.pop("NUMBA_DISABLE_JIT", None)
    r = subprocess.run([sys.executable, "-c", CHILD, str(runs)], cwd=ROOT, env=env, capture_output=True, text=True,
                       timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    return [json.loads(line) for line in r.stdout.splitlines() if line.startswith("{")]


def _same(a: dict, b: dict) -> bool:
    return {k: v for k, v in a.items() if k != "wall_s"} == {k: v for k, v in b.items() if k != "wall_s"}


@pytest.mark.slow
def test_raw_task_is_the_same_cold_warm_and_on_a_busy_cpu(tmp_path):
    cache = tmp_path / "numba"  # empty: every kernel compiles during the first episode
    cold, warm = _episodes(cache, 2)
    assert cold["outcome"] == "success", cold
    assert cold["wall_s"] > warm["wall_s"] + 1.0, (cold, warm)  # the first episode really waited for the JIT
    assert _same(cold, warm), (cold, warm)
    n_busy = max(2, len(os.sched_getaffinity(0)))  # a busy-loop process per core
    busy = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(n_busy)]
    try:
        (loaded,) = _episodes(cache, 1)  # a fresh process, the cache now filled, sharing the cores
    finally:
        for p in busy:
            p.kill()
            p.wait()
    assert _same(loaded, cold), (loaded, cold)


class _JumpingClock:
    """``time`` as the planner sees it, but from the ``at``-th reading on, ``jump`` seconds later:
    the machine stalled in the middle of a search."""

    def __init__(self, at: int, jump: float = 1e4):
        self.at, self.jump, self.calls = at, jump, 0

    def perf_counter(self) -> float:
        self.calls += 1
        return time.perf_counter() + (self.jump if self.calls >= self.at else 0.0)


def _digest(r) -> str:
    h = hashlib.sha256()
    for f in FIELDS:
        h.update(np.ascontiguousarray(getattr(r, f)).tobytes())
    return h.hexdigest()


def test_a_clock_that_runs_out_is_a_reported_failure_not_another_route(monkeypatch):
    spec = raw_spec(0, 0, job.driver_names())
    scene = make_scene(Task(spec.slot, spec.spawn, spec.seed))
    ref = run_episode(scene, spec.driver, spec.driver_seed)
    assert ref.outcome == "success" and ref.plan_info[0]["expansions"] > 32  # the clock is read during the search
    # the third reading is the search's first look at the clock (after 32 expansions)
    monkeypatch.setattr(hybrid_astar, "time", _JumpingClock(at=3))
    r = run_episode(scene, spec.driver, spec.driver_seed)
    assert r.outcome == "planner_failure" and "time limit" in r.reason, r.reason
    assert r.plans == () and len(r.t) == 1
    # and a plan that stays within its safety net is not affected by the clock at all
    monkeypatch.setattr(hybrid_astar, "time", _JumpingClock(at=3, jump=driver_planning.TIME_LIMIT_S / 2))
    again = run_episode(scene, spec.driver, spec.driver_seed)
    assert again.outcome == "success" and _digest(again) == _digest(ref)


def test_expansion_budget_bounds_the_driver_planning():
    from datagen.driving.drivers import get_profile
    from datagen.planning.scenario import Scenario
    from parksim.tasks import scenario_dict

    spec = raw_spec(0, 0, job.driver_names())
    scn = Scenario.from_dict(scenario_dict(make_scene(Task(spec.slot, spec.spawn, spec.seed))))
    prof = get_profile(spec.driver)
    full = driver_planning.plan_for_driver(scn, prof)
    assert full.success and not full.timed_out and 0 < full.expansions < 1000
    tight = driver_planning.plan_for_driver(scn, prof, max_expansions=5)
    assert not tight.success and not tight.timed_out and tight.expansions <= 5
    assert "5 expansions" in tight.reason
    assert driver_planning.plan_for_driver(scn, prof, max_expansions=5).reason == tight.reason
