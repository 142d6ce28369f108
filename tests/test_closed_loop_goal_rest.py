"""The follower's plan rule ``goal_rest`` (model.closed_loop.goal_rest): a rest near the goal moved onto it."""

import math

import numpy as np
import pytest

from model.closed_loop.control import LocalPlan, TrackerState, make_segment, track_step, tracking_profile
from model.closed_loop.goal_rest import GoalRestParams, rest_at_goal
from parksim.config import VehicleConfig
from parksim.geometry import pose_from_frame, wrap_angle
from parksim.vehicle import Gear, VehicleState, step_vehicle

V = VehicleConfig()
ON, OFF = GoalRestParams(radius=0.5), GoalRestParams(enabled=False)
GOAL_REST_YAW = math.radians(ON.yaw_deg)


def _to_rest(pose_map, rest_map, direction: int = -1, n: int = 12) -> LocalPlan:
    """A timed plan from the car at ``pose_map`` to ``rest_map`` (map), ``direction``-wards, standing there
    (its last three waypoints the rest), in ``base_link`` of ``pose_map``; its heading interpolated."""
    from parksim.geometry import pose_to_frame

    end = pose_to_frame(np.asarray(rest_map, float), np.asarray(pose_map, float))
    f = np.concatenate([np.linspace(0.1, 1.0, n - 3), np.ones(3)])
    return LocalPlan(np.column_stack([f * end[0], f * end[1], f * end[2]]), np.full(n, direction, np.int8), False, 0.2)


def test_rest_at_goal_rules():
    car = np.array([10.0, 5.0, 0.3])
    goal = np.array([7.0, 4.2, 0.31])
    askew = goal + [0.12, -0.08, math.radians(3.0)]  # 0.14 m and 3 deg off: within 0.5 m and 10 deg
    plan = _to_rest(car, askew)
    out = rest_at_goal(plan, car, goal, ON)
    end = pose_from_frame(out.poses[-1], car)
    np.testing.assert_allclose(end[:2], goal[:2], atol=1e-9)
    assert abs(float(wrap_angle(end[2] - goal[2]))) < 1e-9
    # the run is bent by its arc-length fraction: the first waypoint moves by a tenth of the correction
    moved = np.hypot(*(out.poses[0, :2] - plan.poses[0, :2]))
    assert moved == pytest.approx(0.1 * np.hypot(0.12, 0.08), rel=1e-6)
    assert out.motion is plan.motion and out.dt == plan.dt and out.open_end == plan.open_end
    # farther than the radius, turned farther than GOAL_REST_YAW, open-ended, or the rule off: unchanged
    far = _to_rest(car, goal + [0.6, 0.0, 0.0])
    assert rest_at_goal(far, car, goal, ON) is far
    turned = _to_rest(car, goal + [0.0, 0.0, GOAL_REST_YAW + 0.01])
    assert rest_at_goal(turned, car, goal, ON) is turned
    moving = LocalPlan(np.column_stack([-np.linspace(0.3, 3.0, 12), np.zeros(12), np.zeros(12)]),
                       np.full(12, -1, np.int8), True, 0.2)
    assert rest_at_goal(moving, car, goal, ON) is moving
    assert rest_at_goal(plan, car, goal, OFF) is plan
    empty = LocalPlan.hold()
    assert rest_at_goal(empty, car, goal, ON) is empty


def test_rest_at_goal_keeps_an_earlier_run_and_its_cusp():
    """A plan forward, then back to a rest near the goal: only the last run moves, its cusp stays."""
    car = np.zeros(3)
    fwd = np.column_stack([np.linspace(0.2, 1.0, 5), np.zeros(5), np.zeros(5)])
    back = np.column_stack([np.linspace(0.8, -2.0, 8), np.zeros(8), np.zeros(8)])
    plan = LocalPlan(np.vstack([fwd, back, back[-1:], back[-1:]]), np.r_[np.ones(5), -np.ones(10)].astype(np.int8),
                     False, 0.2)
    goal = np.array([-2.1, 0.05, math.radians(2.0)])
    out = rest_at_goal(plan, car, goal, ON)
    np.testing.assert_array_equal(out.poses[:6], plan.poses[:6])  # the forward run and the cusp
    np.testing.assert_allclose(out.poses[-1], goal, atol=1e-9)


def _askew_planner_drive(rule: GoalRestParams, ticks: int = 60) -> VehicleState:
    """A planner that brings the car back 3 m into a goal at the origin but plans its rest 3.5 deg askew
    and 0.1 m aside, followed by the tracker (5 Hz ticks of 10 physics steps)."""
    prof, rng, dt = tracking_profile(), np.random.default_rng(0), 0.02
    goal = np.zeros(3)
    rest = np.array([0.0, 0.1, math.radians(3.5)])
    vs, ts = VehicleState(3.0, 0.0, 0.0, v=0.0, gear=Gear.R), TrackerState(gear=Gear.R)
    for _ in range(ticks):
        plan = rest_at_goal(_to_rest(vs.pose, rest), vs.pose, goal, rule)
        seg = make_segment(plan, vs.pose, V)
        for _ in range(10):
            ts, c = track_step(ts, seg, vs, prof, V, dt, rng)
            vs = step_vehicle(vs, c, V, dt)
    assert vs.v == 0.0
    return vs


def test_goal_rest_parks_a_planner_whose_rest_is_askew():
    """Against the success test (< 0.25 m, < 2.5 deg): off, the car stands where the planner's rest is;
    on, it stands on the goal."""
    off, on = _askew_planner_drive(OFF), _askew_planner_drive(ON)
    assert abs(math.degrees(off.yaw)) > 2.5
    assert abs(math.degrees(on.yaw)) < 1.0 and math.hypot(on.x, on.y) < 0.05
