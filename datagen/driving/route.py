"""How a driver turns the task into a route: the planner run with that person's preferences.

The driver's clearance to parked cars, share of full lock, gear-switch and reverse costs become
the :class:`~datagen.planning.hybrid_astar.PlannerConfig`. A driver with ``entry_straight > 0`` wants to
be lined up with the slot before backing in: the planner is asked for the *staging pose*
``entry_straight`` metres out of the slot along its axis, and the path continues with a straight
reverse from there to the goal. If no staging route exists the plain goal is planned instead and
the result says so (``stats["staging"]``). If neither exists with the driver's clearance, the
driver accepts a tighter squeeze: clearance x 0.6, then x 0.3 (``stats["margin_scale"]``). A
failure of all of these is reported as a failure.
"""

from __future__ import annotations

import dataclasses
import math
import time

import numpy as np

from datagen.planning.collision import path_collision_free
from datagen.driving.drivers import DriverProfile
from datagen.planning.hybrid_astar import PlannerConfig, PlanResult, plan
from datagen.planning.path import Path
from datagen.planning.scenario import Scenario


def planner_config(profile: DriverProfile, base: PlannerConfig | None = None) -> PlannerConfig:
    """The planner settings that express ``profile``'s route preferences."""
    base = base or PlannerConfig()
    return dataclasses.replace(base, margin_car=profile.margin_car, steer_limit_frac=profile.steer_limit_frac,
                               switch_cost=profile.switch_cost, reverse_cost=profile.reverse_cost)


MARGIN_SCALES = (1.0, 0.6, 0.3)


def plan_for_driver(scn: Scenario, profile: DriverProfile, *, start_dir: int = 0, start_steer: float = 0.0,
                    timeout_s: float = 3.0, staging: bool = True, base: PlannerConfig | None = None) -> PlanResult:
    """Plan ``scn`` the way ``profile`` would (see the module docstring)."""
    t_end = time.perf_counter() + timeout_s
    spent, expansions = 0.0, 0
    res = None
    for scale in MARGIN_SCALES:
        left = t_end - time.perf_counter()
        if left <= 0:
            break
        prof = dataclasses.replace(profile, margin_car=profile.margin_car * scale)
        res = _plan_once(scn, prof, start_dir, start_steer, left, staging, base)
        spent += res.solve_time_s
        expansions += res.expansions
        if res.success:
            break
    assert res is not None
    return dataclasses.replace(res, solve_time_s=spent, expansions=expansions,
                               stats={**res.stats, "margin_scale": scale})


def _plan_once(scn: Scenario, profile: DriverProfile, start_dir: int, start_steer: float, timeout_s: float,
               staging: bool, base: PlannerConfig | None) -> PlanResult:
    cfg = planner_config(profile, base)
    ell = profile.entry_straight if staging else 0.0
    if ell > 0.05:
        g = scn.goal
        stage = np.array([g[0] + ell * math.cos(g[2]), g[1] + ell * math.sin(g[2]), g[2]])
        n = max(2, int(math.ceil(ell / cfg.sample_ds)) + 1)
        f = np.linspace(0.0, 1.0, n)[1:]
        tail = np.column_stack([stage[0] + (g[0] - stage[0]) * f, stage[1] + (g[1] - stage[1]) * f,
                                np.full(n - 1, g[2]), -np.ones(n - 1), np.zeros(n - 1)])
        v = scn.vehicle
        tail_ok = path_collision_free(np.vstack([[*stage, -1.0, 0.0], tail]), v.car, scn.obstacles, scn.bounds,
                                      v.dims, margin=0.0)
        if tail_ok:
            res = plan(dataclasses.replace(scn, goal=stage), cfg, timeout_s=timeout_s, start_dir=start_dir,
                       start_steer=start_steer)
            if res.success:
                rows = np.vstack([res.path.rows(), tail])
                rows[-1, :3] = g
                path = Path.from_rows(rows)
                cf = path_collision_free(path.rows(), v.car, scn.obstacles, scn.bounds, v.dims, margin=0.0)
                return dataclasses.replace(res, path=path, collision_free=cf,
                                           stats={**res.stats, "staging": True, "n_shots": path.n_shots})
            timeout_s = max(0.2, timeout_s - res.solve_time_s)
    res = plan(scn, cfg, timeout_s=timeout_s, start_dir=start_dir, start_steer=start_steer)
    return dataclasses.replace(res, stats={**res.stats, "staging": False})
