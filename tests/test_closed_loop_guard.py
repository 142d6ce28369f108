"""The follower's sensing guard (model.closed_loop.guard): depth back-projection, the swept-footprint stop,
and, in the simulator, a planner driving into a parked car stops short of it with the guard and hits it
without; the oracle still parks with the guard on."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pytest

from model.closed_loop.control import LocalPlan, make_segment
from model.closed_loop.guard import GuardParams, SensedMap, guard_segment, obstacle_points, to_map
from parksim.config import VehicleConfig

V = VehicleConfig()
FRONT = V.length - V.rear_overhang
GUARD_MARGIN = GuardParams().margin


@dataclass
class _View:
    depth: np.ndarray
    semantic: np.ndarray


@dataclass
class _Cal:
    K: np.ndarray
    T_base_cam: np.ndarray


def _front_camera(height: float = 1.5, x: float = 2.0):
    """A forward camera at (x, 0, height) in base_link, optical axes z forward, x right, y down."""
    T = np.eye(4)
    T[:3, :3] = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
    T[:3, 3] = (x, 0.0, height)
    K = np.array([[100.0, 0.0, 50.0], [0.0, 100.0, 40.0], [0.0, 0.0, 1.0]])
    return _Cal(K, T)


def test_obstacle_points_back_project_a_wall_and_drop_the_ground_and_the_ego():
    cal = _front_camera()
    h, w = 80, 100
    v = np.arange(h, dtype=float)[:, None] * np.ones((1, w))
    depth = np.full((h, w), 6.0, np.float32)  # a wall 6 m ahead of the camera ...
    ground = v > 40 + 100 * 1.5 / 6.0  # ... below the rows where the ground (z = 0) is nearer than the wall
    depth[ground] = (1.5 * 100 / (v[ground] - 40)).astype(np.float32)
    sem = np.zeros((h, w), np.uint8)
    sem[:, :10] = 6  # the ego's own body in the left columns
    pts = obstacle_points({"front": _View(depth, sem)}, {"front": cal}, GuardParams(stride=2, cell=0.0))
    assert len(pts) > 0
    np.testing.assert_allclose(pts[:, 0], 8.0, atol=1e-6)  # every kept point is the wall (camera x + 6 m)
    # the ego columns (u < 10) are gone: their lateral offsets would reach y = (50 - 0) / 100 * 6 = +3 m
    assert pts[:, 1].max() <= (50 - 10) / 100 * 6.0 + 1e-6
    # the wall's points from 0.05 m above the ground up: rows of the ground never count
    depth_ground_only = np.where(ground, depth, np.inf).astype(np.float32)
    assert len(obstacle_points({"front": _View(depth_ground_only, sem)}, {"front": cal}, GuardParams(stride=2))) == 0


def _straight(n=30, step=0.3, d=1, open_end=False):
    xs = d * np.arange(1, n + 1) * step
    return LocalPlan(np.column_stack([xs, np.zeros(n), np.zeros(n)]), np.full(n, d, np.int8), open_end)


def test_guard_stops_short_of_a_wall_ahead_and_leaves_a_clear_path_alone():
    seg = make_segment(_straight(), (0.0, 0.0, 0.0), V)
    wall = np.column_stack([np.full(40, 7.0), np.linspace(-2, 2, 40)])
    g = guard_segment(seg, wall, V)
    assert g is not seg and g.ref is seg.ref
    assert g.stop_s + FRONT <= 7.0 - GUARD_MARGIN + 1e-9  # the bumper stops before the inflated contact
    assert g.stop_s + FRONT >= 7.0 - GUARD_MARGIN - 0.25  # and not far before it
    beside = np.column_stack([np.linspace(0, 9, 40), np.full(40, V.width / 2 + GUARD_MARGIN + 0.02)])
    assert guard_segment(seg, beside, V) is seg
    assert guard_segment(None, wall, V) is None


def test_guard_sees_beyond_an_open_end_and_works_in_map_and_in_reverse():
    # the plan ends 9 m out while still moving: the follower drives on, so a wall 2 m past its end counts
    seg = make_segment(_straight(open_end=True), (0.0, 0.0, 0.0), V)
    assert seg.stop_s > seg.ref.length
    wall = np.column_stack([np.full(40, 9.0 + FRONT + 1.0), np.linspace(-2, 2, 40)])
    g = guard_segment(seg, wall, V)
    assert g.stop_s + FRONT <= 9.0 + FRONT + 1.0 - GUARD_MARGIN + 1e-9
    # reversing from a pose in map towards a wall behind the car (points in base_link of that pose)
    pose = (3.0, -2.0, math.radians(30.0))
    seg = make_segment(_straight(d=-1), pose, V)
    behind = np.column_stack([np.full(40, -5.0), np.linspace(-2, 2, 40)])
    g = guard_segment(seg, to_map(behind, pose), V)
    assert g.stop_s <= 5.0 - V.rear_overhang - GUARD_MARGIN + 1e-9


def test_a_run_that_begins_ahead_of_a_reversing_car_does_not_block_on_what_lies_ahead():
    # the planned cusp lay 0.3 m ahead: the reverse run starts there, the path hooks out forward first
    xs = 0.3 - np.arange(0, 20) * 0.3
    plan = LocalPlan(np.column_stack([xs, np.zeros(20), np.zeros(20)]), np.full(20, -1, np.int8), False)
    seg = make_segment(plan, (0.0, 0.0, 0.0), V)
    car_ahead = np.column_stack([np.full(20, FRONT + 0.15), np.linspace(-1, 1, 20)])  # 0.15 m off the bumper
    assert guard_segment(seg, car_ahead, V) is seg


def test_the_sensed_map_remembers_the_last_ticks_in_map_and_thins_them():
    m = SensedMap(ticks=2, cell=0.1)
    a = to_map(np.array([[1.0, 0.0]]), (0.0, 0.0, math.pi / 2))
    np.testing.assert_allclose(a, [[0.0, 1.0]], atol=1e-12)
    assert len(m.add(a)) == 1
    assert len(m.add(np.array([[0.0, 1.01], [5.0, 5.0]]))) == 2  # the same cell once, a new one
    assert len(m.add(np.array([[9.0, 9.0]]))) == 3  # the first tick is forgotten, its cell kept by tick 2
    assert len(m.add(np.array([[9.0, 9.0]]))) == 1


# ---------------------------------------------------------------------------------------------- in the loop
class _ArcPlanner:
    """Plans a forward arc (curvature ``k`` [1/m]) from wherever the car is, open at its end."""

    name = "arc"

    def __init__(self, k: float):
        self.k = k

    def plan(self, obs) -> LocalPlan:
        s = np.arange(1, 31) * 0.4
        yaw = self.k * s
        xy = np.column_stack([np.sin(yaw) / self.k, (1 - np.cos(yaw)) / self.k])
        return LocalPlan(np.column_stack([xy, yaw]), np.ones(30, np.int8), True)


def _arc_drive(guard: bool):
    from model.closed_loop.drive import drive
    from model.closed_loop.follower_config import FollowerConfig
    from model.closed_loop.runner import ClosedLoopConfig, SensingPolicy, task_scene

    follower = FollowerConfig() if guard else FollowerConfig.resolve("default", ["guard=off", "retrace=off"])
    cfg = ClosedLoopConfig(follower=follower, compare_expert=False, max_time=20.0, settle_time=2.0)
    scene, _ = task_scene(("H0", 0, 100), cfg)
    policy = SensingPolicy(_ArcPlanner(0.12), scene)
    try:
        return drive(scene, policy, cfg, 100)
    finally:
        policy.close()


@pytest.mark.slow
def test_a_planner_driving_into_a_parked_car_stops_short_of_it_with_the_guard(needs_renderer):
    plain = _arc_drive(False)
    assert plain.outcome == "collision", plain.reason
    guarded = _arc_drive(True)
    assert guarded.outcome != "collision" and guarded.guard_stops > 0, guarded.reason
    assert guarded.final_speed == 0.0


@pytest.mark.slow
def test_the_oracle_still_parks_with_the_guard(needs_renderer):
    from model.closed_loop.runner import ClosedLoopConfig, evaluate_task

    cfg = ClosedLoopConfig(compare_expert=False)  # the default follower: the guard on
    r = evaluate_task("oracle", ("H5", 16, 100), cfg).to_dict()
    assert r["outcome"] == "success", r["reason"]
