"""Hybrid A* over (x, y, yaw, direction) with Reeds-Shepp analytic expansion.

Search: nodes hold continuous rear-axle poses; the closed set is a grid of ``xy_resolution`` x
``yaw_resolution`` cells per direction. Each expansion applies ``2 * n_steer`` arcs of
``step`` metres (forward and reverse, steering evenly spread over +-``steer_limit_frac`` of the
car's lock), every one collision-checked exactly along its whole swept area
(:mod:`datagen.planning.collision`). Costs: arc length (reverse times ``reverse_cost``), ``switch_cost``
per gear switch, ``steer_cost`` x |steer fraction| x length and ``steer_change_cost`` x
|change of steer fraction|. Heuristic: ``max(Reeds-Shepp length, holonomic distance)``
(:mod:`datagen.planning.heuristics`) times ``heuristic_weight``. From every popped node within
``shot_distance`` of the goal (and every ``shot_every``-th node otherwise) the planner tries
Reeds-Shepp words to the goal, cheapest first by the same cost model, and accepts the first
collision-free one: the path therefore ends *exactly* at the goal.

If the search fails, the next entry of ``PlannerConfig.fallbacks`` (finer steps and cells) is
tried (coarse to fine). The result reports the outcome; a failure is never replaced by anything.

Budgets: every search is bounded by its ``max_expansions`` (6000, then 20000 in the fallback) and
:func:`plan` optionally by a cap on all its searches together, so the result depends on the
scenario and the settings alone. The wall-clock ``timeout_s`` is only a safety net: a solve that
runs past it stops and *fails* (``timed_out``, a reason that says so); it never makes the planner
skip or try anything else. Numba's compilation (:func:`warm_up`, once per process) happens before
the clock starts.
"""

from __future__ import annotations

import heapq
import math
import time
from dataclasses import dataclass, field, replace
from typing import Any, ClassVar

import numpy as np

from datagen.planning.collision import (
    body_reach,
    clearances,
    grow_obstacles,
    path_collision_free,
    pose_hits,
    sweep_half_arcs,
)
from datagen.planning.heuristics import holonomic_map
from datagen.planning.kernels import best_shot, build_primitives, expand, state_key
from datagen.planning.path import Path
from datagen.planning.reeds_shepp import rs_length
from datagen.planning.scenario import Scenario
from parksim.errors import UserError


@dataclass(frozen=True)
class PlannerConfig:
    """Search resolution and cost weights. Lengths in metres, angles in radians.

    ``margin_car`` (parked cars) and ``margin_static`` (curbs, walls, pillars, clutter) are clearances kept
    on top of the exact swept-area check, applied by growing the obstacles; each obstacle's growth
    is lowered to what the start and goal poses leave (minus 1 cm), never below 0.

    ``max_expansions`` bounds each search (a fallback entry sets its own); ``timeout_s`` [s] is the
    wall-clock safety net of one :func:`plan` call (see the module docstring): the largest search
    the budgets allow (26000 expansions) takes ~1-3 s on one core, the lot's tasks solve in < 250.
    """

    xy_resolution: float = 0.5
    yaw_resolution: float = math.radians(7.5)
    step: float = 0.9
    sample_ds: float = 0.1
    n_steer: int = 5
    steer_limit_frac: float = 1.0
    margin_car: float = 0.15
    margin_static: float = 0.05
    reverse_cost: float = 1.2
    switch_cost: float = 3.0
    steer_cost: float = 0.1
    steer_change_cost: float = 0.3
    heuristic_weight: float = 1.6
    grid_resolution: float = 0.2
    window: float = 14.0
    shot_distance: float = 14.0
    shot_every: int = 5
    shot_checks: int = 10
    max_expansions: int = 6000
    timeout_s: float = 30.0
    fallbacks: tuple[dict, ...] = (
        {"step": 0.5, "xy_resolution": 0.3, "yaw_resolution": math.radians(5.0), "heuristic_weight": 1.3,
         "max_expansions": 20000},
    )

    PRESETS: ClassVar[dict[str, dict[str, Any]]] = {
        "default": {},
        "fine": {"step": 0.5, "xy_resolution": 0.3, "yaw_resolution": math.radians(5.0), "fallbacks": ()},
    }

    def __post_init__(self) -> None:
        if not 0 < self.sample_ds <= 0.1:
            raise ValueError("sample_ds must be in (0, 0.1] m (the dense path spacing)")
        if not (self.xy_resolution > 0 and self.yaw_resolution > 0 and self.step > 0):
            raise ValueError("resolutions and step must be positive")
        if self.n_steer < 3 or self.n_steer % 2 == 0:
            raise ValueError("n_steer must be odd and >= 3 (it includes straight)")
        if not 0.3 <= self.steer_limit_frac <= 1.0:
            raise ValueError("steer_limit_frac must be in [0.3, 1]")
        if min(self.margin_car, self.margin_static) < 0 or self.reverse_cost < 1 or self.switch_cost < 0:
            raise ValueError("margins and switch_cost must be >= 0, reverse_cost >= 1")
        if self.heuristic_weight < 1 or self.max_expansions < 1 or self.timeout_s <= 0:
            raise ValueError("heuristic_weight >= 1, max_expansions >= 1 and timeout_s > 0 required")

    @classmethod
    def preset(cls, name: str) -> PlannerConfig:
        if name not in cls.PRESETS:
            raise UserError(f"unknown planner preset {name!r}; choose one of {sorted(cls.PRESETS)}")
        return cls(**cls.PRESETS[name])


@dataclass(frozen=True)
class PlanResult:
    """Outcome of one solve. ``path`` is None unless ``success``; ``collision_free`` re-checks the
    final path's swept area with zero margin; ``reason`` says why a solve failed; ``timed_out``: it
    failed because it ran past its wall-clock safety net (not a property of the task)."""

    success: bool
    path: Path | None
    solve_time_s: float
    expansions: int
    reason: str = ""
    collision_free: bool = False
    margin_used: float = 0.0
    stats: dict = field(default_factory=dict)
    timed_out: bool = False

    @property
    def length_m(self) -> float:
        return self.path.length if self.path is not None else 0.0

    @property
    def gear_switches(self) -> int:
        return self.path.gear_switches if self.path is not None else 0

    def to_json(self) -> dict:
        """The ``parksim plan --json`` object."""
        return {"success": self.success, "solve_time_s": self.solve_time_s, "length_m": self.length_m,
                "gear_switches": self.gear_switches, "collision_free": self.collision_free,
                "path": self.path.to_json_list() if self.path is not None else [],
                "reason": self.reason, "expansions": self.expansions}


def plan(scn: Scenario, cfg: PlannerConfig | None = None, timeout_s: float | None = None,
         start_dir: int = 0, start_steer: float = 0.0, max_expansions: int | None = None) -> PlanResult:
    """Solve ``scn``: the cheapest path found from its start to exactly its goal.

    ``start_dir`` (+1/-1, 0 for none) and ``start_steer`` [rad] describe the motion the car was in
    before the start (a correction shot pays a gear switch for reversing its last direction).
    ``max_expansions`` caps the expansions of all searches together (on top of each search's own
    ``max_expansions``); ``timeout_s`` (default ``cfg.timeout_s``) is the wall-clock safety net: past
    it the solve fails with ``timed_out`` set.
    """
    cfg = cfg or PlannerConfig()
    warm_up()  # compile before the clock starts: JIT time must not count against the safety net
    t0 = time.perf_counter()
    limit = cfg.timeout_s if timeout_s is None else float(timeout_s)
    budget = math.inf if max_expansions is None else int(max_expansions)
    v = scn.vehicle
    car, obs, bounds = v.car, scn.obstacles, scn.bounds
    for name, p in (("start", scn.start), ("goal", scn.goal)):
        hit = pose_hits(p[0], p[1], p[2], car, 0.0, obs, bounds)
        if hit != -1:
            what = "leaves the bounds" if hit == -2 else f"overlaps obstacle {scn.obstacle_ids[hit]}"
            return PlanResult(False, None, time.perf_counter() - t0, 0, f"{name} pose {what}")
    kinds = np.array(scn.obstacle_kinds)
    want = np.where(kinds == "car", cfg.margin_car, cfg.margin_static)
    room = np.minimum(clearances(*scn.start, car, obs), clearances(*scn.goal, car, obs)) - 0.01
    grow = np.clip(np.minimum(want, room), 0.0, None)
    obs_plan = grow_obstacles(obs, grow)
    margin = float(grow[kinds == "car"].min()) if (kinds == "car").any() else 0.0  # reported
    total = 0
    reason = ""
    for k, c in enumerate((cfg, *(replace(cfg, **fb, fallbacks=()) for fb in cfg.fallbacks))):
        left = budget - total
        if left <= 0:
            reason = reason or "expansion budget used up"
            break
        res = None
        if time.perf_counter() - t0 <= limit:
            res = _search(scn, obs_plan, replace(c, max_expansions=int(min(c.max_expansions, left))), t0, limit,
                          start_dir, start_steer)
            total += res[1]
        if res is None or res[2] == _TIME_LIMIT:  # the safety net: a reported failure, never another plan
            return PlanResult(False, None, time.perf_counter() - t0, total,
                              f"time limit of {limit:g} s hit (wall clock, after {total} expansions)", False, margin,
                              timed_out=True)
        if res[0] is not None:
            path = res[0]
            cf = path_collision_free(path.rows(), car, obs, bounds, v.dims, 0.0)
            return PlanResult(True, path, time.perf_counter() - t0, total, "", cf, margin,
                              {"stage": k, "n_shots": path.n_shots})
        reason = res[2]
    return PlanResult(False, None, time.perf_counter() - t0, total, reason or "no path found", False, margin)


_TIME_LIMIT = "time limit"


@dataclass(frozen=True)
class _Primitives:
    """The motion primitives of one search: ``local`` (P, S, 3) poses along each arc in the frame of its
    start, ``pdir`` (P,) +1/-1, ``pcurv`` (P,) curvature, ``pinfl`` (P,) the swept area's inflation of
    the body, ``psfrac`` (P,) steer as a fraction of ``delta`` (the steer limit [rad]); ``radius`` [m]
    is the turning radius at ``delta``."""

    local: np.ndarray
    pdir: np.ndarray
    pcurv: np.ndarray
    pinfl: np.ndarray
    psfrac: np.ndarray
    delta: float
    radius: float


def _primitives(v, cfg: PlannerConfig, margin: float) -> _Primitives:
    delta = cfg.steer_limit_frac * v.max_steer
    radius = v.wheelbase / math.tan(delta)
    steers = np.linspace(-delta, delta, cfg.n_steer)
    local, pdir, psteer, pcurv = build_primitives(cfg.step, cfg.sample_ds, steers, v.wheelbase)
    ds_p = cfg.step / local.shape[1]
    pinfl = margin + sweep_half_arcs(ds_p, np.ascontiguousarray(pcurv, dtype=np.float64),
                                     body_reach(v.length, v.rear_overhang), v.width / 2.0)
    return _Primitives(local, pdir, pcurv, pinfl, psteer / delta, delta, radius)


def _goal_map(scn: Scenario, obs: np.ndarray, cfg: PlannerConfig, goal: np.ndarray):
    """The holonomic distance map to the goal over the search window (``window`` around the goal,
    widened to hold the start, inside the bounds)."""
    v, bounds, w = scn.vehicle, scn.bounds, cfg.window
    win = (max(bounds[0], min(goal[0] - w, scn.start[0] - 4)), max(bounds[1], min(goal[1] - w, scn.start[1] - 4)),
           min(bounds[2], max(goal[0] + w, scn.start[0] + 4)), min(bounds[3], max(goal[1] + w, scn.start[1] + 4)))
    return holonomic_map(obs, bounds, goal[:2], win, cfg.grid_resolution, min(v.width / 2, v.rear_overhang))


class _Tree:
    """The search tree as parallel python lists, one entry per pushed node (node 0 is the start):
    pose, parent node, primitive that reached it, its direction and steer fraction."""

    def __init__(self, start: np.ndarray, start_dir: int, sfrac0: float):
        self.poses = [start]
        self.parent, self.prim, self.dir_of, self.sf_of = [-1], [-1], [float(start_dir)], [sfrac0]

    def add(self, pose: np.ndarray, parent: int, prim: int, d: float, sf: float) -> int:
        self.poses.append(pose)
        self.parent.append(parent)
        self.prim.append(prim)
        self.dir_of.append(d)
        self.sf_of.append(sf)
        return len(self.poses) - 1


def _push_children(heap: list, tree: _Tree, best_g: dict[int, float], closed: set[int], n: int, g: float,
                   children: tuple, pr: _Primitives, cfg: PlannerConfig) -> None:
    """Push every collision-free child of node ``n`` (cost so far ``g``) that reaches its cell more
    cheaply than any node before; ``children`` is :func:`expand`'s ``(ends, ok, h, keys)``."""
    ends, ok, h, keys = children
    pdir, psfrac = pr.pdir, pr.psfrac
    d0, s0 = tree.dir_of[n], tree.sf_of[n]
    for p in np.nonzero(ok)[0]:
        k = int(keys[p])
        if k in closed:
            continue
        d = pdir[p]
        gc = g + cfg.step * (cfg.reverse_cost if d < 0 else 1.0) + cfg.steer_cost * abs(psfrac[p]) * cfg.step \
            + cfg.steer_change_cost * abs(psfrac[p] - s0) + (cfg.switch_cost if (d0 != 0 and d != d0) else 0.0)
        if gc >= best_g.get(k, math.inf):
            continue
        best_g[k] = gc
        node = tree.add(ends[p], n, int(p), float(d), float(psfrac[p]))
        heapq.heappush(heap, (gc + cfg.heuristic_weight * h[p], gc, node))


def _search(scn: Scenario, obs: np.ndarray, cfg: PlannerConfig, t0: float, limit: float, start_dir: int,
            start_steer: float):
    v = scn.vehicle
    car, bounds = v.car, scn.bounds
    margin = 0.0  # clearance is in the grown obstacles ``obs``
    goal = np.ascontiguousarray(scn.goal, dtype=np.float64)
    pr = _primitives(v, cfg, margin)
    hm = _goal_map(scn, obs, cfg, goal)
    hdist, (hox, hoy), hres = hm.dist, hm.origin, hm.res
    if not math.isfinite(hm.lookup(scn.start[0], scn.start[1])):
        return None, 0, "goal unreachable from the start (holonomic map)"
    costs = np.array([cfg.reverse_cost, cfg.switch_cost, cfg.steer_cost, cfg.steer_change_cost])
    dims = np.array(v.dims)
    n_yaw = int(round(2 * math.pi / cfg.yaw_resolution))
    sfrac0 = float(np.clip(start_steer / pr.delta, -1, 1))

    tree = _Tree(np.ascontiguousarray(scn.start, dtype=np.float64), start_dir, sfrac0)
    h0 = max(hm.lookup(*scn.start[:2]), rs_length(tree.poses[0], goal, pr.radius))
    heap = [(cfg.heuristic_weight * h0, 0.0, 0)]
    best_g: dict[int, float] = {}
    closed: set[int] = set()
    expansions = 0
    while heap:
        f, g, n = heapq.heappop(heap)
        pose = tree.poses[n]
        if n > 0:
            key = state_key(pose[0], pose[1], pose[2], tree.dir_of[n], cfg.xy_resolution, cfg.yaw_resolution, n_yaw)
            if key in closed:
                continue
            closed.add(key)
        if expansions >= cfg.max_expansions:
            return None, expansions, "expansion limit reached"
        expansions += 1
        if (expansions & 31) == 0 and time.perf_counter() - t0 > limit:
            return None, expansions, _TIME_LIMIT
        h_rs = (f - g) / cfg.heuristic_weight
        if h_rs <= cfg.shot_distance or expansions % cfg.shot_every == 1:
            smp, c = best_shot(pose, tree.dir_of[n], tree.sf_of[n], goal, pr.radius, costs, car, obs, bounds, margin,
                               cfg.sample_ds, dims, cfg.shot_checks)
            if smp.shape[0]:  # the first collision-free shot is accepted (greedy, like classic Hybrid A*)
                path = _assemble(smp, n, tree.poses, tree.parent, tree.prim, pr.local, pr.pdir, pr.pcurv, goal,
                                 start_dir)
                return path, expansions, ""
        children = expand(pose, pr.local, pr.pdir, pr.pinfl, car, obs, bounds, goal, pr.radius, hdist, hox, hoy, hres,
                          cfg.xy_resolution, cfg.yaw_resolution, n_yaw)
        _push_children(heap, tree, best_g, closed, n, g, children, pr, cfg)
    return None, expansions, "search space exhausted"


def _assemble(shot, node, poses, parent, prim, local, pdir, pcurv, goal, start_dir) -> Path:
    chain = []
    n = node
    while n > 0:
        chain.append(n)
        n = parent[n]
    chain.reverse()
    rows = [np.array([[*poses[0], 0.0, 0.0]])]
    for n in chain:
        p = prim[n]
        base = poses[parent[n]]
        c, s = math.cos(base[2]), math.sin(base[2])
        loc = local[p]
        seg = np.empty((len(loc), 5))
        seg[:, 0] = base[0] + c * loc[:, 0] - s * loc[:, 1]
        seg[:, 1] = base[1] + s * loc[:, 0] + c * loc[:, 1]
        seg[:, 2] = base[2] + loc[:, 2]
        seg[:, 3] = pdir[p]
        seg[:, 4] = pcurv[p]
        rows.append(seg)
    rows.append(shot[1:])
    allr = np.concatenate(rows)
    first = allr[1:, 3][np.abs(allr[1:, 3]) > 0]
    allr[0, 3] = first[0] if len(first) else (start_dir or 1)
    allr[0, 4] = allr[1, 4] if len(allr) > 1 else 0.0
    allr[-1, :3] = goal  # the shot ends at the goal to ~1e-12; make it exact
    return Path.from_rows(allr)


_warm = False


def warm_up() -> None:
    """Load (or compile) every numba kernel of a solve once per process, on a tiny open problem, so
    that the next solves' clocks measure the search, not the JIT (:func:`plan` calls it first).
    Takes ~0.5 s with a warm numba cache, 10-30 s with an empty one."""
    global _warm
    if _warm:
        return
    _warm = True
    d = {"schema": "parksim.scenario/1",
         "vehicle": {"length": 4.69, "width": 1.85, "wheelbase": 2.875, "rear_overhang": 0.97,
                     "max_steer": math.radians(30)},
         "start": {"x": 10.0, "y": 10.0, "yaw": 0.0}, "goal": {"x": 14.0, "y": 7.0, "yaw": math.pi / 2},
         "obstacles": [{"id": "p", "kind": "pillar", "x": 2.0, "y": 2.0, "yaw": 0.0, "length": 0.5, "width": 0.5}],
         "bounds": {"x_min": 0.0, "y_min": 0.0, "x_max": 30.0, "y_max": 20.0}}
    scn = Scenario.from_dict(d)
    plan(scn, PlannerConfig(shot_every=1, shot_distance=0.0, max_expansions=50, fallbacks=()))  # expansions only
    plan(scn, PlannerConfig(max_expansions=50, fallbacks=()))  # an analytic shot and the path check
