"""The follower's rules for a car that rocks or stands: ``goal_hold`` (model.closed_loop.goal_rest.GoalHold),
``unstick`` (segment_path's ``relabel``) and ``retrace`` (model.closed_loop.retrace)."""

import math

import numpy as np
import pytest

from model.closed_loop.control import LocalPlan, Segment, make_segment, segment_path
from model.closed_loop.follower_config import FollowerConfig
from model.closed_loop.goal_rest import GoalHold, GoalHoldParams
from model.closed_loop.retrace import Retrace, RetraceParams
from parksim.config import VehicleConfig
from parksim.geometry import pose_from_frame
from parksim.vehicle import Gear, VehicleState

V = VehicleConfig()
GOAL_HOLD_RELEASE = GoalHoldParams().release
RETRACE_AFTER, RETRACE_DIST = RetraceParams().after, RetraceParams().dist


def _straight(direction: int, length: float, n: int = 15) -> LocalPlan:
    """A plan straight ``direction``-wards ``length`` m from the car to a rest (last 3 waypoints repeat)."""
    x = direction * np.concatenate([np.linspace(length / (n - 3), length, n - 3), np.full(3, length)])
    return LocalPlan(np.column_stack([x, np.zeros(n), np.zeros(n)]), np.full(n, direction, np.int8), False, 0.2)


def _seg(direction: int, length: float, pose=(0.0, 0.0, 0.0)) -> Segment:
    return make_segment(_straight(direction, length), np.asarray(pose, float), V)


def _car(x: float, v: float, gear: Gear) -> VehicleState:
    return VehicleState(x, 0.0, 0.0, v=v, gear=gear)


def test_goal_hold_counts_gear_changes_then_holds_and_lets_go_near_the_end():
    hold = GoalHold(GoalHoldParams(after=2))
    goal_run = _seg(-1, 6.0)  # back 6 m from x = 0 to the goal at x = -6
    other = _seg(1, 2.0)
    # before two changes between D and R, every plan passes (P -> R is no change)
    assert hold.step(goal_run, True, _car(0.0, 0.0, Gear.R), 0) is goal_run
    assert hold.step(other, False, _car(0.0, 0.0, Gear.D), 0) is other  # R -> D: one
    assert hold.changes == 1 and hold.run is None
    assert hold.step(goal_run, True, _car(0.0, 0.0, Gear.R), 0) is goal_run  # D -> R: two, and a goal run
    assert hold.run is goal_run
    # the planner changes its mind 2 m in: the goal run is followed on
    row = lambda x: int(np.searchsorted(goal_run.ref.s, abs(x)))  # noqa: E731  (the tracker's projection hint)
    assert hold.step(other, False, _car(-2.0, -1.0, Gear.R), row(-2.0)) is goal_run
    assert hold.step(None, False, _car(-3.0, -1.0, Gear.R), row(-3.0)) is goal_run
    # within GOAL_HOLD_RELEASE of its end: the planner's own plan again
    near = -6.0 + GOAL_HOLD_RELEASE - 0.1
    assert hold.step(other, False, _car(near, -0.5, Gear.R), row(near)) is other and hold.run is None
    # a newer goal run replaces a held one
    hold.run = goal_run
    newer = _seg(-1, 5.0, (-1.0, 0.0, 0.0))
    assert hold.step(newer, True, _car(-1.0, -1.0, Gear.R), 0) is newer and hold.run is newer


def _lagging_plan() -> LocalPlan:
    """A planner's plan seen in closed loop (slot H12, spawn 24, seed 100): 5 s standing, then 0.9 m
    forward -- with the reverse label of the standstill it began from."""
    stand = np.column_stack([np.tile([-0.01, -0.03], 12), np.full(24, 0.01)])
    ahead = np.column_stack([[0.03, 0.07, 0.25, 0.45, 0.63, 0.81], np.zeros(6)])
    xy = np.vstack([stand, ahead])
    return LocalPlan(np.column_stack([xy, np.zeros(len(xy))]), np.full(len(xy), -1, np.int8), True, 0.2)


def test_relabel_drives_the_way_the_waypoints_step():
    plan = _lagging_plan()
    assert segment_path(plan, gear=-1) is None  # the car would stand for good
    d, xy, _, _ = segment_path(plan, gear=-1, relabel=True)
    assert d == 1 and xy[-1, 0] == pytest.approx(0.81)
    # a plan whose labels agree with its geometry is the same either way
    back = _straight(-1, 3.0)
    a, b = segment_path(back), segment_path(back, relabel=True)
    assert a[0] == b[0] == -1
    np.testing.assert_array_equal(a[1], b[1])


def test_unstick_moves_a_standing_car_only():
    """Through the driver: the lagging plan moves a standing car forward with ``unstick``, stands it without."""
    from model.closed_loop.control import TrackerParams, TrackerState, tracking_profile
    from model.closed_loop.drive import PlannerDriver
    from model.closed_loop.follower import Follower, Tracker
    from parksim.rollout import Observation
    from parksim.sim import SimState

    class Fixed:
        cameras = False

        def plan(self, obs):
            return _lagging_plan()

    def first_segment(unstick: bool, v: float):
        tr = Tracker(TrackerState(gear=Gear.R), tracking_profile(), V, 0.02, np.random.default_rng(0), TrackerParams())
        cfg = FollowerConfig.resolve("basic", [f"unstick={'on' if unstick else 'off'}"])
        drv = PlannerDriver(Fixed(), Follower(cfg, tr, V, np.zeros(3), None), 10)
        obs = Observation(SimState(VehicleState(5.0, 2.0, 0.3, v=v, gear=Gear.R)), None, {})
        return drv.act(obs).seg

    assert first_segment(False, 0.0) is None
    seg = first_segment(True, 0.0)
    assert seg is not None and seg.direction == 1
    assert first_segment(True, -0.3) is None  # a moving car is not stuck


def test_retrace_backs_out_along_the_trail():
    rt = Retrace()
    # the car drove forward along a quarter circle of radius 6 m, a pose every 0.3 m of it
    r, step = 6.0, 0.3
    for k in range(12):
        a = k * step / r
        rt.record(VehicleState(r * math.sin(a), r * (1 - math.cos(a)), a, v=1.5, gear=Gear.D))
    here = rt.trail[-1][0]
    standing = VehicleState(*here, v=0.0, gear=Gear.D)
    plan = rt.plan(standing)
    assert (plan.motion == -1).all()
    back = pose_from_frame(plan.poses, here)
    # the newest poses first (the car's own included), on the trail, no farther than RETRACE_DIST along it
    assert (np.diff(back[:, 0]) <= 0).all() and back[-1, 0] < here[0] - 1.0 and np.hypot(*(back[-1, :2] - here[:2])) <= RETRACE_DIST + 1e-9
    on_circle = np.hypot(back[:, 0], back[:, 1] - r)
    np.testing.assert_allclose(on_circle, r, atol=1e-9)
    # only after RETRACE_AFTER ticks held does it go; then the trail is spent
    made = []

    def make(p, vs):
        made.append(p)
        return make_segment(p, vs.pose, V, geometry=False)

    for _ in range(RETRACE_AFTER - 1):
        assert rt.blocked(standing, lambda s: s, make) is None
    seg = rt.blocked(standing, lambda s: s, make)
    assert seg is not None and seg.direction == -1 and rt.active is seg and not rt.trail
    # followed until the car stands near its end
    from model.closed_loop.control import TrackerState

    assert rt.follow(None, standing, TrackerState()) is seg  # standing at its start: go
    end = seg.ref.poses[-1]
    assert rt.follow(None, VehicleState(*end, v=0.0, gear=Gear.R), TrackerState(row=len(seg.ref.s) - 1)) is None
    # a guard that blocks the way back too: no retrace
    rt2 = Retrace()
    rt2.trail = [(np.array([x, 0.0, 0.0]), 1) for x in (0.0, 0.5, 1.0)]
    blocked = lambda s: Segment(s.ref, 0.0, s.v_cap)  # noqa: E731
    for _ in range(RETRACE_AFTER + 2):
        assert rt2.blocked(VehicleState(1.0, 0.0, 0.0, v=0.0, gear=Gear.D), blocked, make) is None
