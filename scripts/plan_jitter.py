"""Tick-to-tick disagreement of a planner's plans in closed loop (a diagnostic of plan jitter).

    PYTHONPATH=. python scripts/plan_jitter.py CKPT SLOT:SPAWN [SLOT:SPAWN ...]

Drives each task (seed 100, the default follower, no expert run) and, at every tick, takes the points of the
new plan's current direction run within 1 m (arc length) of the car and their largest distance [m] to the
previous tick's plan (both in ``map``). Prints per task the outcome and the median / p90 / max of that
distance, then over all ticks. Small values (the oracle's harmless ``noise=0.1`` is ~0.1 m) mean the
planner's closed-loop errors are consistent ones, not jitter from tick to tick.
"""
from __future__ import annotations

import math
import sys

import numpy as np
from shapely.geometry import LineString, Point

from model.closed_loop.control import _runs, _smooth_motion, plan_from_prediction
from model.closed_loop.drive import drive
from model.closed_loop.runner import ClosedLoopConfig, ModelPolicy, _planner, task_scene
from model.pretrained import is_pretrained, resolve_checkpoint


class Recording(ModelPolicy):
    """The loop's model policy, keeping each tick's car position and plan in ``map`` (+ its first run)."""

    def __init__(self, planner, scene):
        super().__init__(planner, scene)
        self.plans: list[tuple[np.ndarray, np.ndarray, tuple | None]] = []

    def plan(self, obs):
        pred = self.planner.predict(*self.frame(obs))
        lp = plan_from_prediction(pred.waypoints, pred.motion, pred.valid)
        v = obs.state.vehicle
        c, s = math.cos(v.yaw), math.sin(v.yaw)
        xy = np.asarray(lp.poses)[:, :2]
        mxy = np.c_[v.x + c * xy[:, 0] - s * xy[:, 1], v.y + s * xy[:, 0] + c * xy[:, 1]] if len(xy) else xy
        first = next(iter(_runs(_smooth_motion(lp.motion))), None) if len(xy) else None
        self.plans.append((np.array([v.x, v.y]), mxy, first))
        return lp


def disagreement(plans) -> np.ndarray:
    """Per tick [m]: the farthest of the new first run's points within 1 m of the car from the last plan."""
    dev = []
    for (_, xy0, _), (p1, xy1, r1) in zip(plans, plans[1:]):
        if r1 is None or len(xy0) < 2 or len(xy1) < 2:
            continue
        a, b = r1
        run = np.vstack([p1, xy1[a:b + 1]])
        s = np.cumsum(np.r_[0, np.hypot(*np.diff(run, axis=0).T)])
        pts = run[1:][s[1:] <= 1.0]
        if len(pts):
            line = LineString(xy0)
            dev.append(max(line.distance(Point(*q)) for q in pts))
    return np.asarray(dev)


def main(argv: list[str]) -> int:
    if len(argv) < 2:
        print(__doc__)
        return 2
    ck = argv[0]
    planner = _planner(str(resolve_checkpoint(ck)) if is_pretrained(ck) else ck, "cpu")
    cfg = ClosedLoopConfig(compare_expert=False)
    every = []
    for spec in argv[1:]:
        slot, spawn = spec.split(":")
        scene, _ = task_scene((slot, int(spawn), 100), cfg)
        policy = Recording(planner, scene)
        d = drive(scene, policy, cfg, 100)
        dev = disagreement(policy.plans)
        every += list(dev)
        stats = (f"median {np.median(dev):.3f} p90 {np.percentile(dev, 90):.3f} max {dev.max():.3f} m"
                 if len(dev) else "no ticks")
        print(f"{spec}: {d.outcome} at {d.time_s:.1f} s, {len(policy.plans)} ticks; plan-to-plan {stats}")
    if every:
        print(f"all: median {np.median(every):.3f} p90 {np.percentile(every, 90):.3f} m over {len(every)} ticks")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
