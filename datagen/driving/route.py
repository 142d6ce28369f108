"""How a driver turns the task into a route: the planner run with that person's preferences.

The driver's clearance to parked cars, share of full lock, gear-switch and reverse costs become
the :class:`~datagen.planning.hybrid_astar.PlannerConfig`. A driver with ``entry_straight > 0`` wants to
be lined up with the slot before backing in: the planner is asked for the *staging pose*
``entry_straight`` metres out of the slot along its axis, and the path continues with a straight
reverse from there to the goal. If no staging route exists the plain goal is planned instead and
the result says so (``stats["staging"]``). If neither exists with the driver's clearance, the
driver accepts a tighter squeeze: clearance x 0.6, then x 0.3 (``stats["margin_scale"]``). A
failure of all of these is reported as a failure.

A driver with ``approach > 0`` does not start the manoeuvre where the car stands: they first roll
straight ``approach`` metres down the aisle (the first plan of an episode only), as people do on
their way to the slot -- ahead, or backwards when the plain route begins in reverse (the car stands
past the slot). The route is that straight line followed by the plan from its end (with the
roll-in's motion as the current one, so it joins the first shot). The plain route is planned
first; the roll-in is taken only if the route from its end is the same manoeuvre (as many shots),
so it lengthens the drive without changing its kind. The straight is shortened (to 50 %, then
none) while it is not clear of obstacles with the driver's clearance (``stats["approach_m"]`` says
what was driven; the expansions of both plans count against the one budget).

What is tried depends on the task and the driver alone: each attempt is bounded by the planner's
expansion budgets, all attempts of one call together by ``max_expansions`` (:data:`MAX_EXPANSIONS`).
The wall-clock ``timeout_s`` is a safety net: an attempt that runs past it ends the call with a
failure that says so (``timed_out``); the clock never moves planning on to another margin or goal.
"""

from __future__ import annotations

import dataclasses
import math
import time

import numpy as np

from datagen.driving.drivers import DriverProfile
from datagen.planning.collision import path_collision_free
from datagen.planning.hybrid_astar import PlannerConfig, PlanResult, plan, warm_up
from datagen.planning.path import Path
from datagen.planning.scenario import Scenario


def planner_config(profile: DriverProfile, base: PlannerConfig | None = None) -> PlannerConfig:
    """The planner settings that express ``profile``'s route preferences."""
    base = base or PlannerConfig()
    return dataclasses.replace(base, margin_car=profile.margin_car, steer_limit_frac=profile.steer_limit_frac,
                               switch_cost=profile.switch_cost, reverse_cost=profile.reverse_cost)


MARGIN_SCALES = (1.0, 0.6, 0.3)
# The expansions of one plan_for_driver call, all attempts together: the lot's tasks (1056 episodes of
# raw seeds 0 and 1) use at most 224; one attempt may use up to 2 x 26000 (staging + plain goal), so this
# lets the first margin scale and most of the second run in full, ~5-10 s on one core in the worst case.
MAX_EXPANSIONS = 100_000
TIME_LIMIT_S = 120.0  # the wall-clock safety net of one call (a reported failure, see the module docstring)


def plan_for_driver(scn: Scenario, profile: DriverProfile, *, start_dir: int = 0, start_steer: float = 0.0,
                    timeout_s: float = TIME_LIMIT_S, staging: bool = True, base: PlannerConfig | None = None,
                    max_expansions: int = MAX_EXPANSIONS, approach: bool = False) -> PlanResult:
    """Plan ``scn`` the way ``profile`` would (see the module docstring); ``approach``: the first
    plan of an episode, which starts with the driver's straight ``profile.approach`` [m]."""
    warm_up()  # compile before the clock starts
    t0 = time.perf_counter()
    deadline = t0 + timeout_s
    res = _plan_margins(scn, profile, start_dir, start_steer, deadline, staging, base, max_expansions)
    res = dataclasses.replace(res, stats={**res.stats, "approach_m": 0.0})
    d0 = int(res.path.direction[min(1, len(res.path) - 1)]) if res.success else 1
    lead = _approach_rows(scn, profile, d0) if approach and res.success else None
    if lead is not None and res.expansions < max_expansions:
        end = lead[-1]
        alt = _plan_margins(scn.with_start(end[:3]), profile, d0, 0.0, deadline, staging, base,
                            max_expansions - res.expansions)
        used = res.expansions + alt.expansions
        if alt.timed_out:  # the safety net ends the call (never a fallback chosen by the clock)
            return dataclasses.replace(alt, expansions=used, solve_time_s=time.perf_counter() - t0)
        path = Path.from_rows(np.vstack([lead, alt.path.rows()[1:]])) if alt.success else None
        if path is not None and path.n_shots == res.path.n_shots:  # the same manoeuvre, begun further on
            v = scn.vehicle
            cf = path_collision_free(path.rows(), v.car, scn.obstacles, scn.bounds, v.dims, margin=0.0)
            res = dataclasses.replace(alt, path=path, collision_free=cf,
                                      stats={**alt.stats, "n_shots": path.n_shots,
                                             "approach_m": float(np.hypot(*(end[:2] - lead[0, :2])))})
        res = dataclasses.replace(res, expansions=used)
    return dataclasses.replace(res, solve_time_s=time.perf_counter() - t0)


def _approach_rows(scn: Scenario, profile: DriverProfile, direction: int) -> np.ndarray | None:
    """The driver's straight roll-in from the start in ``direction`` (+1 ahead, -1 back):
    (N, 5) path rows, or ``None`` when none is clear."""
    v, st = scn.vehicle, np.asarray(scn.start, dtype=float)
    for frac in (1.0, 0.5):
        ell = profile.approach * frac
        if ell < 0.3:
            return None
        n = int(math.ceil(ell / 0.1)) + 1
        f = np.linspace(0.0, ell, n) * direction
        rows = np.column_stack([st[0] + f * math.cos(st[2]), st[1] + f * math.sin(st[2]), np.full(n, st[2]),
                                np.full(n, float(direction)), np.zeros(n)])
        if path_collision_free(rows, v.car, scn.obstacles, scn.bounds, v.dims, margin=profile.margin_car):
            return rows
    return None


def _plan_margins(scn: Scenario, profile: DriverProfile, start_dir: int, start_steer: float, deadline: float,
                  staging: bool, base: PlannerConfig | None, max_expansions: int) -> PlanResult:
    """The plain goal (or staging pose) at the driver's clearance, then tighter ones."""
    used = 0
    for scale in MARGIN_SCALES:
        prof = dataclasses.replace(profile, margin_car=profile.margin_car * scale)
        res = _plan_once(scn, prof, start_dir, start_steer, deadline, staging, base, max_expansions - used)
        used += res.expansions
        if res.success or res.timed_out or used >= max_expansions:
            break
    if not (res.success or res.timed_out) and used >= max_expansions:
        res = dataclasses.replace(res, reason=f"{res.reason}; all {max_expansions} expansions of the budget used")
    return dataclasses.replace(res, expansions=used, stats={**res.stats, "margin_scale": scale})


def _plan_once(scn: Scenario, profile: DriverProfile, start_dir: int, start_steer: float, deadline: float,
               staging: bool, base: PlannerConfig | None, budget: int) -> PlanResult:
    cfg = planner_config(profile, base)
    ell = profile.entry_straight if staging else 0.0
    staged = 0  # expansions of a failed staging attempt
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
            res = plan(dataclasses.replace(scn, goal=stage), cfg, timeout_s=deadline - time.perf_counter(),
                       start_dir=start_dir, start_steer=start_steer, max_expansions=budget)
            if res.success:
                rows = np.vstack([res.path.rows(), tail])
                rows[-1, :3] = g
                path = Path.from_rows(rows)
                cf = path_collision_free(path.rows(), v.car, scn.obstacles, scn.bounds, v.dims, margin=0.0)
                return dataclasses.replace(res, path=path, collision_free=cf,
                                           stats={**res.stats, "staging": True, "n_shots": path.n_shots})
            if res.timed_out or res.expansions >= budget:  # the safety net hit, or nothing left for the plain goal
                return dataclasses.replace(res, stats={**res.stats, "staging": True})
            staged = res.expansions
    res = plan(scn, cfg, timeout_s=deadline - time.perf_counter(), start_dir=start_dir, start_steer=start_steer,
               max_expansions=budget - staged)
    return dataclasses.replace(res, expansions=staged + res.expansions, stats={**res.stats, "staging": False})
