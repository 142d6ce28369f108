"""The closed loop's tracking controller (model.closed_loop.control) and the expert driven through the loop."""

import math
from dataclasses import replace

import numpy as np
import pytest

from model.closed_loop.control import (
    LocalPlan,
    PathParams,
    TrackerParams,
    TrackerState,
    make_segment,
    moving_at_end,
    plan_from_prediction,
    plan_speed_cap,
    segment_path,
    track_step,
    tracking_profile,
)
from model.closed_loop.expert import ExpertPolicy
from model.closed_loop.follower_config import FollowerConfig
from model.closed_loop.runner import ClosedLoopConfig, drive
from model.evaluation.metrics import motion_from_path
from parksim.config import VehicleConfig
from parksim.geometry import pose_from_frame
from parksim.tasks import Task, make_scene
from parksim.vehicle import Gear, VehicleState, integrate_pose, step_vehicle

V = VehicleConfig()


def _line(x0, x1, n, motion):
    x = np.linspace(x0, x1, n)
    return np.column_stack([x, np.zeros(n), np.zeros(n)]), np.full(n, motion, np.int8)


def test_plan_from_prediction_keeps_the_valid_prefix_and_knows_an_open_end():
    wp, m = _line(0.2, 6.0, 30, 1)
    valid = np.ones(30, bool)
    p = plan_from_prediction(wp, m, valid)
    assert len(p.poses) == 30 and p.open_end  # still moving at the horizon
    valid[12:] = False
    p = plan_from_prediction(wp, m, valid)
    assert len(p.poses) == 12 and not p.open_end
    wp[25:] = wp[24]  # all valid but standing at the end: a stop
    assert not plan_from_prediction(wp, m, np.ones(30, bool)).open_end


def test_first_direction_segment_ends_at_the_reversal_and_ignores_one_stray_state():
    fwd, mf = _line(0.3, 3.0, 10, 1)
    back, mb = _line(2.7, 0.5, 8, -1)
    poses, motion = np.vstack([fwd, back]), np.concatenate([mf, mb])
    motion[4] = -1  # one stray waypoint
    d, xy, t, stops = segment_path(LocalPlan(poses, motion, open_end=True))
    # re-anchored at the car: row 0 is the car, then the 10 forward waypoints
    assert d == 1 and stops and len(xy) == 11 and xy[-1, 0] == pytest.approx(3.0)
    np.testing.assert_allclose(xy[0], 0.0) and np.testing.assert_allclose(t, np.arange(11))


def test_a_leading_run_the_car_has_reached_is_skipped_a_short_one_ahead_is_not():
    stub, ms = _line(0.01, 0.03, 2, 1)  # reaches 3 cm ahead: the car is at the cusp
    back, mb = _line(-0.2, -3.0, 12, -1)
    d, xy, _, stops = segment_path(LocalPlan(np.vstack([stub, back]), np.concatenate([ms, mb])), PathParams(reach_tol=0.05))
    assert d == -1 and xy[-1, 0] == pytest.approx(-3.0) and stops
    stub, ms = _line(0.03, 0.08, 2, 1)  # 8 cm still ahead: driven (the old 0.15 m rule skipped it)
    d, xy, _, stops = segment_path(LocalPlan(np.vstack([stub, back]), np.concatenate([ms, mb])), PathParams(reach_tol=0.05))
    assert d == 1 and stops and xy[-1, 0] == pytest.approx(0.08)
    # reversing: the tangent heading of a straight backwards line is the car's own heading (0), not pi
    wp = np.vstack([_line(0.01, 0.03, 2, 1)[0], back]).copy()
    wp[:, 2] = np.nan
    seg = make_segment(LocalPlan(wp, np.concatenate([ms, mb])), [0.0, 0.0, 0.0], V)
    np.testing.assert_allclose(np.cos(seg.ref.poses[:, 2]), 1.0, atol=1e-9)


def test_a_predicted_pause_that_jitters_about_the_car_is_passed_over():
    # a pause at the cusp as a trained planner predicts it: 8 "forward" waypoints scattered about the car
    # (a polyline 0.14 m long by its jitter, none more than 3 cm ahead), then the reverse run
    rng = np.random.default_rng(3)
    pause = np.column_stack([rng.uniform(-0.03, 0.03, 8), rng.uniform(-0.01, 0.01, 8), np.zeros(8)])
    back, mb = _line(-0.1, -4.0, 22, -1)
    plan = LocalPlan(np.vstack([pause, back]), np.concatenate([np.ones(8, np.int8), mb]))
    d, xy, _, stops = segment_path(plan)
    assert d == -1 and xy[-1, 0] == pytest.approx(-4.0) and stops
    # the same pause alone: nothing to drive, stand
    assert segment_path(LocalPlan(pause, np.ones(8, np.int8))) is None


def test_a_forward_run_that_folds_back_behind_the_car_does_not_stop_it_for_good():
    # seen in closed loop (held-out slot H10, spawn 0): "forward" waypoints 3, 7, 15 cm ahead, then back
    # behind the car, still labelled forward (the label lags the cusp), then the reverse run. The car
    # projects onto the fold, nothing of the forward run is left ahead of it, and it stood there for good
    x_f = np.array([0.03, 0.07, 0.15, -0.05, -0.15, -0.33, -0.57, -0.47, -0.45, -0.31])
    back, mb = _line(-0.6, -2.6, 12, -1)
    poses = np.vstack([np.column_stack([x_f, np.zeros(10), np.full(10, np.nan)]), back])
    d, xy, _, stops = segment_path(LocalPlan(poses, np.concatenate([np.ones(10, np.int8), mb])))
    assert d == -1 and stops and xy[-1, 0] == pytest.approx(-2.6)
    # a plan of that forward run alone: nothing to drive, stand
    assert segment_path(LocalPlan(poses[:10], np.ones(10, np.int8))) is None


def test_stand_when_the_plan_is_empty_tiny_or_contradicts_its_motion():
    assert segment_path(LocalPlan.hold()) is None
    tiny, m = _line(0.005, 0.03, 3, 1)
    assert segment_path(LocalPlan(tiny, m)) is None
    behind, m = _line(-0.5, -2.0, 6, 1)  # "forward" to points behind the car
    assert segment_path(LocalPlan(behind, m)) is None


def test_segment_of_a_reverse_arc_has_the_steering_curvature_in_map():
    delta = math.radians(20.0)
    t = np.arange(1, 16) * 0.2
    x, y, yaw = integrate_pose(0.0, 0.0, 0.0, -1.0, delta, V.wheelbase, t)  # reversing on an arc
    local = np.column_stack([x, y, yaw])
    pose = np.array([12.0, -3.0, 0.7])
    seg = make_segment(LocalPlan(local, np.full(len(t), -1, np.int8)), pose, V)
    assert seg.direction == -1 and seg.stop_s == pytest.approx(seg.ref.length)
    k = math.tan(delta) / V.wheelbase
    np.testing.assert_allclose(seg.ref.curvature[3:-3], k, rtol=0.03)
    np.testing.assert_allclose(seg.ref.length, 3.0, rtol=0.01)  # re-anchored: from the car on
    np.testing.assert_allclose(seg.ref.poses[0, :2], pose[:2], atol=1e-9)
    # the Savitzky-Golay fit ends within microns of the last waypoint (exact on a cubic, an arc is not one)
    np.testing.assert_allclose(seg.ref.poses[-1, :2], pose_from_frame(local[-1], pose)[:2], atol=1e-5)


def test_stop_and_shift_brakes_to_rest_waits_then_changes_gear():
    prof = tracking_profile()
    back, mb = _line(-0.3, -4.0, 15, -1)
    vs = VehicleState(0.0, 0.0, 0.0, v=1.0, gear=Gear.D)
    seg = make_segment(LocalPlan(back, mb), vs.pose, V)
    ts = TrackerState(gear=Gear.D)
    rng = np.random.default_rng(0)
    dt, t, t_rest, gears = 0.02, 0.0, None, []
    while t < 6.0:
        ts, c = track_step(ts, seg, vs, prof, V, dt, rng, TrackerParams(shift_pause=0.4))
        if vs.v > 0.01:
            assert c.throttle == 0.0 and c.gear == Gear.D  # no shift while rolling
        if vs.v == 0.0 and t_rest is None:
            t_rest = t
        gears.append((t, c.gear))
        vs = step_vehicle(vs, c, V, dt)
        t += dt
    t_shift = next(tt for tt, g in gears if g == Gear.R)
    assert t_rest is not None and t_shift >= t_rest + 0.4 - 1e-9
    assert vs.gear == Gear.R and vs.x < -0.5  # then it reverses along the segment


class _Coarse:
    """The expert's plan handed over the way a trained planner's output is: Q = 30 waypoints about 0.25 m
    apart (each cusp kept), padding marked invalid, optionally without headings (motion from the path)."""

    def __init__(self, scene, heading: bool):
        self.expert = ExpertPolicy(scene, tracking_profile())
        self.heading = heading

    cameras = False

    def plan(self, obs):
        lp = self.expert.plan(obs)
        if len(lp.poses) == 0:
            return lp
        p = lp.poses
        s = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(p[:, :2], axis=0).T))])
        idx = np.searchsorted(s, np.arange(1, 31) * 0.25)
        idx = np.unique(np.concatenate([idx[idx < len(s)], np.flatnonzero(np.diff(lp.motion)), [len(s) - 1]]))[:30]
        wp = np.repeat(p[idx[-1:]], 30, axis=0)
        wp[:len(idx)] = p[idx]
        valid = np.arange(30) < len(idx)
        motion = np.full(30, lp.motion[idx[-1]], np.int8)
        motion[:len(idx)] = lp.motion[idx]
        if lp.open_end:
            valid[:] = True
        if not self.heading:
            wp[:, 2] = np.nan
            motion = motion_from_path(wp[None, :, :2], valid[None])[0]
        return plan_from_prediction(wp, motion, valid)


@pytest.mark.parametrize("heading", [True, False])
def test_planner_shaped_output_of_the_expert_parks_in_the_loop(heading):
    cfg = ClosedLoopConfig(follower=FollowerConfig.preset("basic"), compare_expert=False)  # renders nothing
    scene = make_scene(Task("5", 0, 100), cfg.sim)
    r = drive(scene, _Coarse(scene, heading), cfg, seed=100)
    assert r.outcome == "success", r
    assert r.pos_err_m < 0.25 and r.yaw_err_deg < 2.5 and r.gear_shifts >= 1


@pytest.mark.parametrize("slot, spawn", [("H12", 10), ("11", 19)])  # 11/19: the path opens with a 0.3 m shot
def test_expert_policy_parks_through_the_loop(slot, spawn):
    cfg = ClosedLoopConfig(follower=FollowerConfig.preset("basic"), compare_expert=False)  # renders nothing
    scene = make_scene(Task(slot, spawn, 100), cfg.sim)
    pol = ExpertPolicy(scene, tracking_profile())
    r = drive(scene, pol, cfg, seed=100)
    assert r.outcome == "success" and r.pos_err_m < 0.1 and r.gear_shifts >= 1, r
    assert pol.replans == 0


def test_cusp_geometry_ends_a_run_where_its_waypoints_turn_back():
    # reverse 0.19 m, but the fifth reverse-labelled waypoint already lies 0.17 m ahead (the next, forward run)
    x = np.array([-0.05, -0.09, -0.13, -0.19, 0.17, 0.53, 0.9, 1.3])
    poses = np.column_stack([x, np.zeros(8), np.zeros(8)])
    motion = np.array([-1, -1, -1, -1, -1, 1, 1, 1], np.int8)
    # by the labels alone the run folds back past the car, which projects onto the fold: nothing of it is
    # left to drive, so the forward run that follows is driven (it once said "stand", for good: a deadlock)
    d, xy, _, _ = segment_path(LocalPlan(poses, motion), geometry=False)
    assert d == 1 and xy[-1, 0] == pytest.approx(1.3)
    d, xy, t, stops = segment_path(LocalPlan(poses, motion))
    assert d == -1 and stops and xy[-1, 0] == pytest.approx(-0.19) and (np.diff(xy[:, 0]) < 0).all()
    # without headings (a planner that predicts none) the labels alone decide
    no_yaw = poses.copy()
    no_yaw[:, 2] = np.nan
    assert segment_path(LocalPlan(no_yaw, motion))[0] == 1
    # a run whose waypoints all go its way is not cut
    fwd, mf = _line(0.2, 3.0, 12, 1)
    assert len(segment_path(LocalPlan(fwd, mf))[1]) == len(segment_path(LocalPlan(fwd, mf), geometry=False)[1])


def test_plan_speed_cap_reads_the_plans_own_speed():
    xy = np.column_stack([np.concatenate([[0.0], np.cumsum(np.full(10, 0.3))]), np.zeros(11)])
    t = np.arange(11.0)
    s = np.linspace(0.0, 3.0, 31)
    np.testing.assert_allclose(plan_speed_cap(xy, t, 0.2, s), 1.5)  # 0.3 m every 0.2 s
    steps = np.array([0.4, 0.3, 0.2, 0.1])  # slowing to a stop: 2.0, 1.5, 1.0, 0.5 m/s
    xy = np.column_stack([np.concatenate([[0.0], np.cumsum(steps)]), np.zeros(5)])
    s = np.linspace(0.0, 1.0, 11)
    cap = plan_speed_cap(xy, np.arange(5.0), 0.2, s)
    assert cap[0] == pytest.approx(2.0) and cap[-1] == pytest.approx(0.5)
    assert np.all(np.diff(cap) <= 1e-12)
    # the followed path's arc is matched by proportion (a re-anchored path is a little longer)
    np.testing.assert_allclose(plan_speed_cap(xy, np.arange(5.0), 0.2, s * 1.1), cap)
    # a run that starts later in the plan (after a cusp) is timed from the tick: slower, not faster
    assert plan_speed_cap(xy, np.array([0.0, 4, 5, 6, 7]), 0.2, s)[0] == pytest.approx(0.5)


def _braking_plan_drive(timed: bool, goal: float = 3.0) -> float:
    """A planner that, from every pose, plans its 30 timed waypoints into a stop at ``goal`` (x in map),
    slowing down over its first 2 s, with the standstill's waypoints jittering 6 cm (so the plan's end reads
    as open, the follower's stop point 3 m beyond); the car starts at 2 m/s. ``timed``: the plan carries its
    timing (a learned planner's), else it is an untimed path. Returns the farthest x reached."""
    prof, rng, dt = tracking_profile(), np.random.default_rng(0), 0.02
    vs, ts, far = VehicleState(0.0, 0.0, 0.0, v=2.0, gear=Gear.D), TrackerState(gear=Gear.D), 0.0
    for _ in range(40):
        u = np.minimum(np.arange(1, 31) / 10.0, 1.0)
        x = vs.x + (goal - vs.x) * (1.0 - (1.0 - u) ** 2) + 0.06 * (np.arange(30) % 2) * (u >= 1.0)
        wp = np.column_stack([x - vs.x, np.zeros(30), np.zeros(30)])
        plan = plan_from_prediction(wp, np.ones(30, np.int8), np.ones(30, bool))
        # geometry=False: the jitter alone, which the cusp rule would also cut, is the plan's timing's to read
        seg = make_segment(plan if timed else replace(plan, dt=0.0), vs.pose, V, geometry=False)
        for _ in range(10):
            ts, c = track_step(ts, seg, vs, prof, V, dt, rng)
            vs = step_vehicle(vs, c, V, dt)
            far = max(far, vs.x)
    return far


def test_plan_speed_brakes_where_the_plan_slows_down():
    assert _braking_plan_drive(False) > 3.5  # the open end: the follower's profile rolls on past the stop
    assert _braking_plan_drive(True) < 3.25  # the plan's own speed brings the car to rest near it


def test_plan_speed_reads_a_jittering_standstill_as_rest_and_caps_only_the_last_run():
    wp, m = _line(0.2, 3.0, 15, 1)
    rest = np.vstack([wp, np.repeat(wp[-1:], 15, 0)])
    rest[15::2, 0] += 0.06  # the standstill's waypoints hop 6 cm to and fro
    assert not moving_at_end(rest) and moving_at_end(wp)
    timed = plan_from_prediction(rest, np.ones(30, np.int8), np.ones(30, bool))
    assert timed.open_end and timed.dt == pytest.approx(0.2)  # by its last step alone it reads as moving on
    # (geometry=False: the timing alone, without the cusp rule, which also cuts a jitter that steps back)
    plain = make_segment(replace(timed, dt=0.0), [0.0, 0.0, 0.0], V, geometry=False)  # the same waypoints untimed
    speed = make_segment(timed, [0.0, 0.0, 0.0], V, geometry=False)
    assert plain.stop_s > plain.ref.length + 1.0 and plain.v_cap is None  # the stop point 3 m beyond
    assert speed.stop_s == pytest.approx(speed.ref.length) and speed.v_cap is not None
    assert speed.v_cap.max() == pytest.approx(1.0, abs=0.05)  # 0.2 m every 0.2 s
    # an untimed path (the expert's) and a run before a cusp get no cap
    assert make_segment(LocalPlan(rest, np.ones(30, np.int8)), [0.0, 0.0, 0.0], V, geometry=False).v_cap is None
    back, mb = _line(2.8, 0.5, 10, -1)
    cusp = plan_from_prediction(np.vstack([wp, back]), np.concatenate([m, mb]), np.ones(25, bool))
    assert make_segment(cusp, [0.0, 0.0, 0.0], V).v_cap is None


def test_a_creep_against_the_gear_before_a_cusp_is_passed_over_not_shifted_for():
    creep, mc = _line(0.02, 0.07, 2, 1)  # 7 cm of forward creep, then the reverse run
    back, mb = _line(0.03, -3.0, 12, -1)
    plan = LocalPlan(np.vstack([creep, back]), np.concatenate([mc, mb]))
    assert segment_path(plan, gear=-1)[0] == -1  # in R: the creep is not worth two shifts
    assert segment_path(plan, gear=1)[0] == 1  # in D (or P) it is the way on: driven
    assert segment_path(plan, gear=0)[0] == 1
    longer = LocalPlan(np.vstack([_line(0.05, 0.3, 4, 1)[0], back]), np.concatenate([np.ones(4, np.int8), mb]))
    assert segment_path(longer, gear=-1)[0] == 1  # a real shot against the gear is driven
    assert segment_path(LocalPlan(creep, mc), gear=-1)[0] == 1  # and so is a creep that ends the plan


def test_a_stub_of_a_few_centimetres_is_driven_not_stood_at():
    prof, rng, dt = tracking_profile(), np.random.default_rng(0), 0.02
    vs, ts = VehicleState(0.0, 0.0, 0.0, v=0.0, gear=Gear.D), TrackerState(gear=Gear.D)
    stub, ms = _line(0.03, 0.055, 2, 1)  # 5.5 cm: aimed 5 cm short, the car would barely stir
    seg = make_segment(LocalPlan(stub, ms), vs.pose, V)
    assert seg is not None and seg.stop_s == pytest.approx(0.055, abs=0.005)
    for _ in range(100):
        ts, c = track_step(ts, seg, vs, prof, V, dt, rng)
        vs = step_vehicle(vs, c, V, dt)
    assert 0.02 < vs.x < 0.1 and vs.v == 0.0  # it moved up to the stub's end and stands there


def test_the_commands_follower_defaults_are_the_presets():
    """``closed-loop`` drives through the ``default`` follower, ``dagger`` collects through ``dagger``; the
    configs' defaults are the same presets."""
    from model.closed_loop.cli import FOLLOWER_PRESETS
    from model.closed_loop.follower_config import PRESETS
    from model.dagger.config import DaggerConfig
    from parksim.cli import build_parser

    assert FOLLOWER_PRESETS == tuple(PRESETS)
    assert ClosedLoopConfig().follower == PRESETS["default"] and DaggerConfig().loop_config().follower == PRESETS["dagger"]
    p = build_parser()
    a = p.parse_args(["closed-loop", "--checkpoint", "oracle"])
    assert a.follower == "default" and a.follower_set == []
    dag = p.parse_args(["dagger", "--checkpoint", "c.pt", "--data", "d", "--out", "o"])
    assert dag.follower == "dagger"
