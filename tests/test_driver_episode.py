"""Episodes: a driver parks through parksim's controls; the time series is complete and
physical; the same seed drives the same episode; failures are reported as what they are."""

import dataclasses
import hashlib
import math

import numpy as np
import pytest

from datagen.driving.controller import Hands, SegmentRef, hands_step, steer_target
from datagen.driving.drivers import get_profile
from datagen.driving.episode import OUTCOMES, PHASES, EpisodeConfig, motion_shots, run_episode
from datagen.driving.phases import Phase
from datagen.driving.replan import DEFAULT_REPLAN, ReplanRule
from datagen.planning.path import Path
from parksim.config import SimConfig, SpawnConfig
from parksim.errors import InvalidSpawn
from parksim.lot import Obstacle
from parksim.tasks import Task, make_scene
from parksim.vehicle import Gear, VehicleState, step_vehicle

CFG = SimConfig()


@pytest.fixture(scope="module")
def episode():
    return run_episode(Task("5", 8, 0), "steady", 0)


def test_episode_parks_and_records_everything(episode):
    r = episode
    assert r.outcome == "success", r.reason
    n = len(r.t)
    assert r.state.shape == (n, 7) and r.controls.shape == (n, 3)
    for a in (r.gear, r.control_gear, r.clearance, r.contact, r.phase, r.plan_index):
        assert a.shape == (n,)
    assert np.allclose(np.diff(r.t), CFG.physics_dt)
    assert not r.contact.any() and r.clearance.min() > 0
    assert r.final_pos_err < 0.25 and r.final_yaw_err < math.radians(2.5)
    assert abs(r.state[-1, 3]) < CFG.stop_speed and r.gear[-1] == Gear.P
    # wheel and pedals stay physical: |steer| <= 30 deg, rate-limited, pedals in [0, 1]
    vmax = CFG.vehicle.max_steer
    assert np.abs(r.state[:, 4]).max() <= vmax + 1e-9 and np.abs(r.controls[:, 2]).max() <= 1.0
    assert np.abs(np.diff(r.state[:, 4])).max() <= CFG.vehicle.max_steer_rate * CFG.physics_dt + 1e-9
    assert r.controls[:, :2].min() >= 0 and r.controls[:, :2].max() <= 1
    assert not np.any((r.controls[:, 0] > 0) & (r.controls[:, 1] > 0))  # one foot
    # gears change only at (near) standstill; the driven shots match the recorded speed
    ch = np.nonzero(r.gear[1:] != r.gear[:-1])[0] + 1
    assert len(ch) >= 2 and np.all(np.abs(r.state[ch - 1, 3]) <= CFG.vehicle.shift_speed_limit)
    assert (r.n_shots, r.gear_switches) == motion_shots(r.state[:, 3])
    assert r.n_shots >= 1 and len(r.plans) >= 1
    # the recorded poses follow from the recorded speed (the sim integrated them)
    step = np.hypot(*np.diff(r.state[:, :2], axis=0).T)
    assert np.allclose(step, np.abs(r.state[:-1, 3] + r.state[1:, 3]) / 2 * CFG.physics_dt, atol=2e-3)


# sha256 of the arrays of run_episode(Task("5", 8, 0), "steady", 0): the `steady` profile's episode, its straight
# roll-in (`approach`) here backwards (computed at commit a391939). A change to the drivers, the controller, the
# rollout loop or the physics that moves this episode by one bit changes them.
GOLDEN = {
    "t": "93694aaaac8feaa2add8cc185dc990ecc3887ff88943225731f3f7027c12e6da",
    "state": "36bcb74ca4fcb0d7ce77a4315c751c74c4fe37045146e2d49f756a526b181ffd",
    "gear": "df49549ed993eef636e340ae33de992927b590f744ab22cd92c7ad09bec20c13",
    "controls": "354bd68d721b1de6c110b444423eb04a029a657ccfb532faae7169e461759eeb",
    "control_gear": "34c528fffe03a85d63a3559cba0b5ee12bb8c8fd7ad9f78a1fbd9e8681672079",
    "clearance": "949e7e041d331f3a18086fb0685e270c9ee49fe4ecbb8bf8c9833b2c6ef70c32",
    "contact": "83d771db873e3c4eb3c0bfd3272d33220f6216a850711f261e753525d775c970",
    "phase": "a0d19157e1f1482c0e40f13f41b76ea3ad4a02cc590bf67888edc09b93a7e8c4",
    "plan_index": "4b4e82f2a8e8d8e55c557e894254471ce43a1517c09c2b348566c31a652a8863",
}


def test_episode_is_the_golden_one(episode):
    r = episode
    got = {f: hashlib.sha256(np.ascontiguousarray(getattr(r, f)).tobytes()).hexdigest() for f in GOLDEN}
    assert got == GOLDEN
    assert (r.outcome, r.reason, r.n_shots, r.gear_switches, len(r.t)) == ("success", "", 5, 4, 895)
    assert PHASES == ("shift", "wait", "drive", "stop", "park") and [int(p) for p in Phase] == [0, 1, 2, 3, 4]
    assert set(np.unique(r.phase)) <= {int(p) for p in Phase} and r.phase[-1] == Phase.PARK


def test_replan_rule_is_the_one_default_of_both_paths():
    from model.closed_loop.expert import ExpertPolicy
    from model.closed_loop.runner import ClosedLoopConfig

    ep = EpisodeConfig()
    assert ep.replan == DEFAULT_REPLAN and ClosedLoopConfig().expert_max_replans == DEFAULT_REPLAN.max_replans
    import inspect

    assert inspect.signature(ExpertPolicy).parameters["replan"].default is DEFAULT_REPLAN
    rule = ReplanRule(max_replans=2, pos_dev=0.25, yaw_dev=math.radians(5.0))
    dev, dyaw = rule.deviation((1.0, 2.0, math.pi - 0.01), (1.3, 2.4, -math.pi + 0.02))
    assert dev == pytest.approx(0.5) and dyaw == pytest.approx(0.03)  # across the +-pi seam
    assert rule.off_point(dev, dyaw) and not rule.off_point(dev, dyaw, slack=0.3)
    assert rule.off_point(0.0, math.radians(6.0), slack=1.0)
    assert not rule.exhausted(1) and rule.exhausted(2)
    with pytest.raises(ValueError):
        ReplanRule(max_replans=-1)


def test_same_seed_same_episode(episode):
    again = run_episode(Task("5", 8, 0), "steady", 0)
    assert again.outcome == episode.outcome
    for f in ("t", "state", "gear", "controls", "control_gear", "clearance", "phase"):
        assert np.array_equal(getattr(again, f), getattr(episode, f)), f
    other = run_episode(Task("5", 8, 0), "steady", 1)
    assert other.profile != episode.profile
    assert len(other.t) != len(episode.t) or not np.array_equal(other.state, episode.state)


def test_blocked_goal_is_a_planner_failure():
    scene = make_scene(Task("6", 12, 0))
    g = scene.goal
    cx, cy = g.x + 1.4 * math.cos(g.yaw), g.y + 1.4 * math.sin(g.yaw)
    intruder = Obstacle("intruder", "car", cx, cy, g.yaw, 4.5, 1.8, 1.5)
    blocked = dataclasses.replace(scene, obstacles=scene.obstacles + (intruder,))
    r = run_episode(blocked, "steady", 0)
    assert r.outcome == "planner_failure" and "intruder" in r.reason
    assert len(r.t) == 1 and r.plans == () and r.n_shots == 0


def test_time_limit_is_a_timeout_and_invalid_spawn_raises():
    r = run_episode(Task("6", 12, 0), "cautious", 0, ep=EpisodeConfig(max_time=4.0))
    assert r.outcome == "timeout" and r.t[-1] <= 4.0 + 1e-9
    assert set(OUTCOMES) == {"success", "collision", "timeout", "planner_failure"}
    # a spawn grid shifted 2.6 m across the aisle starts the car inside the parked row
    cfg = SimConfig(spawn=SpawnConfig(x_offsets=(-2.6,), y_offsets=(0.0,), xy_jitter=0.0))
    assert make_scene(Task("6", 0, 0), cfg).spawn_issue
    with pytest.raises(InvalidSpawn):
        run_episode(Task("6", 0, 0), "steady", 0, cfg=cfg)


@pytest.mark.parametrize("direction", [1, -1])
def test_tracking_converges_from_an_offset(direction):
    """Straight reference along +x; the car starts 0.5 m off and 8 deg askew; drive 8 m."""
    vcfg = CFG.vehicle
    xs = np.arange(0, 12.01, 0.1) * direction
    rows = np.column_stack([xs, np.zeros_like(xs), np.zeros_like(xs), np.full_like(xs, direction), np.zeros_like(xs)])
    ref = SegmentRef.from_path(Path.from_rows(rows), 0, len(xs) - 1, vcfg.wheelbase)
    prof = dataclasses.replace(get_profile("precise"), steer_noise=0.0)
    vs = VehicleState(0.0, 0.5, math.radians(8), gear=Gear.D if direction > 0 else Gear.R)
    h = Hands(brake=0.0)
    rng = np.random.default_rng(0)
    row, errs = 0, []
    from parksim.vehicle import Controls
    for _ in range(2000):
        delta, s, row, e, th = steer_target(vs, ref, row, prof, vcfg)
        h = hands_step(h, delta, 0.8, vs, prof, vcfg, CFG.physics_dt, rng)
        vs = step_vehicle(vs, Controls(h.throttle, h.brake, h.steer / vcfg.max_steer, vs.gear), vcfg, CFG.physics_dt)
        errs.append((s, abs(e), abs(th)))
        if s > 8.0:
            break
    s, e, th = errs[-1]
    assert s > 8.0 and e < 0.05 and th < math.radians(1.0)
    assert np.sign(vs.v) == direction
