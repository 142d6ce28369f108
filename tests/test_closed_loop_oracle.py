"""The oracle planner: spec parsing, labels made by the dataset's code, and one task parked end to end."""

from __future__ import annotations

import numpy as np
import pytest

from datagen.dataset import recording as R
from datagen.driving.episode import run_episode
from model.closed_loop.control import LocalPlan, make_segment, segment_path, tracking_profile
from model.closed_loop.oracle import OraclePolicy, OracleSpec, driving_motion, future_from_episode, is_oracle
from model.closed_loop.runner import ClosedLoopConfig, evaluate_task
from model.data.samples import future_targets
from parksim.config import SimConfig
from parksim.errors import UserError
from parksim.tasks import Task, make_scene


def test_parse_oracle_spec():
    assert OracleSpec.parse("oracle") == OracleSpec()
    s = OracleSpec.parse("oracle:offset=0.15,noise=0.1")
    assert (s.offset, s.noise, s.horizon) == (0.15, 0.1, 30) and s.name == "oracle:offset=0.15,noise=0.1"
    assert OracleSpec.parse("oracle:horizon=5").horizon == 5
    m = OracleSpec.parse("oracle:memoryless=1,noise=0.1")
    assert m.memoryless and m.noise == 0.1 and m.name == "oracle:noise=0.1,memoryless=1"
    assert OracleSpec.parse(m.name) == m and not OracleSpec.parse("oracle:memoryless=0").memoryless
    assert is_oracle("oracle:noise=1") and is_oracle("oracle") and not is_oracle("runs/oracle.pt")
    for bad in ("oracle:", "oracle:offset", "oracle:speed=1", "oracle:noise=-1", "oracle:horizon=0",
                "oracle:horizon=31", "oracle:horizon=2.5", "oracle:offset=x", "oracle:noise=1,noise=2", "oracles",
                "oracle:memoryless=yes", "oracle:memoryless=2"):
        with pytest.raises(UserError):
            OracleSpec.parse(bad)


def test_driving_motion_fills_stationary_waypoints():
    v = np.ones(6, bool)
    # standing at a cusp keeps the direction driven before it, leading stands take the state's own
    assert driving_motion(np.array([1, 1, 0, 0, -1, -1]), v).tolist() == [1, 1, 1, 1, -1, -1]
    assert driving_motion(np.array([0, 0, -1, -1, 0, 0]), v).tolist() == [-1, -1, -1, -1, -1, -1]
    assert driving_motion(np.array([0, 0, -1, -1, 0, 0]), v, current=1).tolist() == [1, 1, -1, -1, -1, -1]


def test_future_from_episode_is_the_dataset_target():
    cfg = SimConfig()
    scene = make_scene(Task("5", 0, 100), cfg)
    res = run_episode(scene, tracking_profile(), 100)
    steps = R.frame_steps(len(res.t), cfg.physics_hz, 5.0)
    thr_in = np.concatenate([[0.0], res.controls[:-1, 0]])
    stats = R.slice_stats(res.t, res.state[:, :2], res.state[:, 3], thr_in, res.gear, steps)
    lab = R.frame_labels(res.state[:, 3], res.gear, steps, stats)
    poses = res.state[steps, :3]
    for j in (stats.frame_start, stats.frame_start + 7, stats.frame_end - 3):
        want = future_targets(poses, lab.motion, lab.valid, j, 30)
        got = future_from_episode(res, int(steps[j]), poses[j], 30)
        np.testing.assert_array_equal(got.waypoints, want.waypoints)
        np.testing.assert_array_equal(got.motion, want.motion)
        np.testing.assert_array_equal(got.valid, want.valid)


def test_a_label_from_a_moving_state_drives_on_at_its_speed():
    """DAgger's label of a moving car (``expert_targets(..., motion=(v, steer, gear))``) starts at the car's
    speed: from a state of the expert's own episode, its first waypoints lie where the episode went next (the
    car covers ~v * 0.2 s per waypoint), where the label from rest stands for the first waypoints (the
    standing start: shift, reaction, accelerating from 0). At rest, ``motion=None`` is the label of before."""
    from model.closed_loop.oracle import expert_episode_from, expert_targets, label_motion
    from parksim.vehicle import VehicleState

    scene = make_scene(Task("3", 16, 100))
    prof = tracking_profile()
    res = expert_episode_from(scene, scene.start.as_array(), prof, 100)
    v = res.state[:, 3]
    k = int(np.argmax(np.abs(v) > 1.0)) + 40  # cruising, forward
    st, gear = res.state[k], int(res.gear[k])
    assert st[3] > 1.5
    rest = expert_targets(scene, st[:3], prof, 100)
    moving = expert_targets(scene, st[:3], prof, 100, motion=(st[3], st[4], gear))
    step = int(round(1.0 / res.dt / 5.0))  # physics steps per 5 Hz waypoint
    own = np.hypot(*(res.state[k + step, :2] - st[:2]))
    assert abs(np.hypot(*moving.waypoints[0, :2]) - own) < 0.05 and own > 0.2 * 1.5 * 0.9
    assert np.hypot(*rest.waypoints[0, :2]) < 0.02  # from rest: still standing 0.2 s on
    assert moving.valid.all() and (moving.motion[:5] == 1).all()
    with pytest.raises(ValueError, match="start pose"):  # a start state elsewhere than the scene's start
        run_episode(scene, prof, 100, start=VehicleState(st[0] + 1.0, st[1], st[2], v=st[3], gear=gear))
    # a car at rest is labelled from rest, as before the option; a moving one carries its motion
    assert label_motion(VehicleState(0.0, 0.0, 0.0, v=0.01)) is None
    assert label_motion(VehicleState(0.0, 0.0, 0.0, v=-1.2, steer=0.1, gear=gear)) == (-1.2, 0.1, gear)


def _plan(xs, motion):
    xs = np.asarray(xs, float)
    return LocalPlan(np.column_stack([xs, np.zeros_like(xs), np.full_like(xs, np.nan)]), np.asarray(motion, np.int8))


def test_a_short_correction_run_ahead_of_the_car_is_driven_not_skipped():
    # 0.10 m forward left before the reversal: still ahead of the car -> drive it (old rule skipped < 0.15 m)
    plan = _plan([0.05, 0.10, 0.10, -0.2, -0.5, -0.8], [1, 1, 1, -1, -1, -1])
    d, xy, _, stops = segment_path(plan)
    assert d == 1 and stops and xy[-1, 0] == pytest.approx(0.10)
    # reached (3 cm left): the reverse run is driven
    plan = _plan([0.02, 0.03, 0.03, -0.2, -0.5, -0.8], [1, 1, 1, -1, -1, -1])
    assert segment_path(plan)[0] == -1
    seg = make_segment(_plan([0.05, 0.10, 0.10, -0.2, -0.5, -0.8], [1, 1, 1, -1, -1, -1]), [0.0, 0.0, 0.0],
                       SimConfig().vehicle)
    assert seg.direction == 1 and seg.stop_s == pytest.approx(0.10, abs=1e-6)


def test_no_gear_shift_while_moving():
    import math

    from model.closed_loop.control import TrackerState, track_step
    from parksim.vehicle import Gear, VehicleState

    vcfg = SimConfig().vehicle
    seg = make_segment(_plan([-0.3, -0.6, -0.9, -1.2, -1.5, -1.8], [-1] * 6), [0.0, 0.0, 0.0], vcfg)
    prof = tracking_profile()
    rng = np.random.default_rng(0)
    ts = TrackerState(gear=Gear.D)
    vs = VehicleState(0.0, 0.0, 0.0, v=0.8, gear=Gear.D)
    from parksim.vehicle import step_vehicle

    for _ in range(200):
        ts, c = track_step(ts, seg, vs, prof, vcfg, 0.02, rng)
        if c.gear != vs.gear:
            assert vs.v == 0.0  # the gear changes only while the car stands
        vs = step_vehicle(vs, c, vcfg, 0.02)
    assert ts.gear == Gear.R and vs.x < -1.0 and not math.isnan(vs.x)  # shifted at rest, then reversed the run


def test_the_oracle_parks_a_fixed_task():
    cfg = ClosedLoopConfig(compare_expert=False)
    r = evaluate_task("oracle", ("10", 16, 100), cfg).to_dict()
    assert r["outcome"] == "success" and r["policy"] == "oracle" and r["render_ms_mean"] is None, r


def test_the_oracle_parks_at_half_the_policy_rate():
    """``--follower-set policy_hz=2.5``: the planner is called every 20 physics steps and each plan followed
    twice as long; the oracle still parks, with about half the planner calls of 5 Hz."""
    from model.closed_loop.follower_config import FollowerConfig

    full = evaluate_task("oracle", ("10", 16, 100), ClosedLoopConfig(compare_expert=False)).to_dict()
    half_rate = FollowerConfig.resolve("default", ["policy_hz=2.5"])
    half = evaluate_task("oracle", ("10", 16, 100), ClosedLoopConfig(follower=half_rate, compare_expert=False)).to_dict()
    assert half["outcome"] == "success", half
    assert abs(half["policy_calls"] - full["policy_calls"] / 2) <= 0.2 * full["policy_calls"], (half, full)


def test_the_labeller_keeps_its_episode_while_the_car_is_on_it():
    """:meth:`OraclePolicy.advance` / :meth:`~OraclePolicy.future` as DAgger's committed labeller: a car on
    the kept episode is matched on it (no new episode, the label is that episode's future from there); a
    car 0.4 m off it gets a new episode, driven on in the car's motion (``moving_replans``); the memoryless
    spec drives a new one at every call, whose future is exactly DAgger's label of the state
    (:func:`expert_targets` with :func:`label_motion`)."""
    from model.closed_loop.oracle import OraclePolicy, expert_targets, label_motion
    from parksim.vehicle import VehicleState

    scene = make_scene(Task("3", 16, 100))
    prof = tracking_profile()
    lab = OraclePolicy(scene, OracleSpec(), prof, 100, max_replans=10**6, moving_replans=True)
    res = lab.res
    k = int(np.argmax(np.abs(res.state[:, 3]) > 1.0)) + 40
    st, gear = res.state[k], int(res.gear[k])
    car = VehicleState(*st[:3], v=st[3], steer=st[4], gear=gear)
    lab.advance(car)
    assert lab.episodes == 1 and abs(lab.i - k) <= 5
    np.testing.assert_allclose(lab.future(st[:3]).waypoints, future_from_episode(res, lab.i, st[:3]).waypoints)
    off = VehicleState(st[0] - 0.4 * np.sin(st[2]), st[1] + 0.4 * np.cos(st[2]), st[2], v=st[3], steer=st[4], gear=gear)
    lab.advance(off)
    assert lab.episodes == 2 and lab.i == 0 and abs(lab.res.state[0, 3] - st[3]) < 1e-9  # in the car's motion
    mem = OraclePolicy(scene, OracleSpec(memoryless=True), prof, 100)
    mem.advance(car)
    mem.advance(car)
    assert mem.episodes == 3
    want = expert_targets(scene, st[:3], prof, 100, motion=label_motion(car))
    np.testing.assert_array_equal(mem.future(st[:3]).waypoints, want.waypoints)
    np.testing.assert_array_equal(mem.future(st[:3]).motion, want.motion)


def test_the_follower_tracks_a_plan_with_its_tracker_and_the_expert_drives_as_its_driver():
    """``FollowerConfig.tracker.profile`` is the follower's tracking of a planner's plans (the oracle's here);
    the expert drives as ``driver`` whatever the tracker. The cautious driver's tracking (1.7 / 1.4 m/s) keeps
    the oracle's car under 1.8 m/s, and the oracle still parks; the expert's drive is the same with either."""
    from model.closed_loop.drive import Trace, drive
    from model.closed_loop.follower_config import FollowerConfig
    from model.closed_loop.task import _expert, task_scene

    speeds = {}
    for tracker in ("steady", "cautious"):
        follower = FollowerConfig.resolve("basic", [f"tracker.profile={tracker}"])  # the oracle renders nothing
        cfg = ClosedLoopConfig(follower=follower, compare_expert=False)
        scene, _ = task_scene(("10", 16, 100), cfg)
        trace = Trace()
        d = drive(scene, OraclePolicy(scene, OracleSpec(), tracking_profile(cfg.driver), 100), cfg, 100, trace)
        assert d.outcome == "success", (tracker, d)
        speeds[tracker] = max(abs(v) for v in trace.v)
        e = drive(scene, _expert(scene, cfg), cfg, 100)
        speeds[tracker, "expert"] = (e.outcome, e.time_s, e.final_pose)
    assert speeds["cautious"] <= 1.7 + 0.05 < 2.6 < speeds["steady"], speeds
    assert speeds["cautious", "expert"] == speeds["steady", "expert"]


def test_tracking_profiles_and_unknown_names():
    c, p = tracking_profile("cautious"), tracking_profile("precise")
    assert (c.forward_speed, c.reverse_speed) == (1.7, 1.4) and p.tracking_gain == 1.3
    assert c.steer_noise == c.stop_noise == c.jitter == c.stop_early == 0.0 and c.name == "cautious_tracker"
    with pytest.raises(UserError, match="unknown driver profile 'nope'.*steady"):
        tracking_profile("nope")
    with pytest.raises(UserError, match="nope"):
        ClosedLoopConfig(driver="nope")
