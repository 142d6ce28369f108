"""The follower options that keep an earlier tick's decision (model.closed_loop.commitment): direction_hold."""

import numpy as np
import pytest

from model.closed_loop.commitment import DirectionHold, hold_direction
from model.closed_loop.control import LocalPlan, TrackerState, make_segment, track_step, tracking_profile
from model.closed_loop.runner import ClosedLoopConfig
from parksim.config import VehicleConfig
from parksim.errors import UserError
from parksim.vehicle import Gear, VehicleState, step_vehicle

V = VehicleConfig()


def _run(direction: int, length: float = 2.0) -> LocalPlan:
    """A straight run of 10 waypoints ``length`` metres ``direction``-wards from the car (base_link)."""
    x = np.linspace(0.2, length, 10) * direction
    return LocalPlan(np.column_stack([x, np.zeros(10), np.zeros(10)]), np.full(10, direction, np.int8))


def test_hold_direction_rules():
    pose = [0.0, 0.0, 0.0]
    fwd, back = make_segment(_run(1), pose, V), make_segment(_run(-1), pose, V)
    seg, held = hold_direction(fwd, None, 3)  # the first segment is followed and held
    assert seg is fwd and held == DirectionHold(1, fwd, 0)
    seg, held = hold_direction(back, held, 3)  # the other way once: the held segment again
    assert seg is fwd and held.against == 1 and held.direction == 1
    seg, held2 = hold_direction(None, held, 3)  # stand: followed, nothing held changes
    assert seg is None and held2 == held
    seg, held = hold_direction(back, held, 3)  # twice
    assert seg is fwd and held.against == 2
    seg, held = hold_direction(back, held, 3)  # the third consecutive tick turns the car
    assert seg is back and held == DirectionHold(-1, back, 0)
    seg, held = hold_direction(fwd, held, 3)
    seg, held = hold_direction(back, held, 3)  # a tick the held way resets the count
    assert seg is back and held.against == 0
    assert hold_direction(fwd, held, 1)[0] is fwd  # 1 tick: every segment is followed (off)


def _alternating_drive(hold: int, ticks: int = 30) -> tuple[float, int]:
    """A planner asking for 2 m forward at one tick and 2 m in reverse at the next, from wherever the car
    is, through the tracker (5 Hz ticks of 10 physics steps). Returns (x driven [m], gear changes)."""
    prof, rng, dt = tracking_profile(), np.random.default_rng(0), 0.02
    vs, ts, held, shifts = VehicleState(0.0, 0.0, 0.0, v=0.0, gear=Gear.D), TrackerState(gear=Gear.D), None, 0
    for k in range(ticks):
        seg = make_segment(_run(1 if k % 2 == 0 else -1), vs.pose, V)
        if hold > 1:
            seg, held = hold_direction(seg, held, hold)
        for _ in range(10):
            ts, c = track_step(ts, seg, vs, prof, V, dt, rng)
            gear = vs.gear
            vs = step_vehicle(vs, c, V, dt)
            shifts += vs.gear != gear
    return vs.x, shifts


def test_direction_hold_stops_a_planner_rocking_the_car():
    x_free, shifts_free = _alternating_drive(0)
    assert abs(x_free) < 1.0  # without the option it brakes at every other tick: it hardly moves in 6 s
    x, shifts = _alternating_drive(2)
    assert x > 5.0 and shifts == 0  # with it, the first direction holds: the car drives on


@pytest.mark.parametrize("bad", [-1, 1.5, True, "2"])
def test_direction_hold_must_be_a_whole_number_of_ticks(bad):
    with pytest.raises(UserError, match="direction_hold"):
        ClosedLoopConfig(direction_hold=bad)


# ------------------------------------------------------------------------------------------- rest_average
def _to_rest(pose_map, rest_map, direction: int = 1, n: int = 10, open_end: bool = False) -> LocalPlan:
    """A timed plan from the car at ``pose_map`` straight to ``rest_map`` (map) and standing there (its
    last three waypoints the rest), in ``base_link`` of ``pose_map``."""
    from parksim.geometry import pose_to_frame

    end = pose_to_frame(np.asarray(rest_map, float), np.asarray(pose_map, float))
    f = np.concatenate([np.linspace(0.1, 1.0, n - 3), np.ones(3)])
    poses = np.column_stack([f * end[0], f * end[1], f * end[2]])
    return LocalPlan(poses, np.full(n, direction, np.int8), open_end, 0.2)


def test_average_rest_rules():
    from model.closed_loop.commitment import average_rest

    car = np.array([10.0, 5.0, 0.3])
    c, s = np.cos(0.3), np.sin(0.3)
    ahead = lambda d, dy=0.0, yaw=0.0: [10 + c * d - s * dy, 5 + s * d + c * dy, 0.3 + yaw]  # noqa: E731
    jitter = [(3.2, np.radians(4)), (2.8, np.radians(-4)), (3.1, np.radians(3)), (2.9, np.radians(-3)), (3.0, 0.0)]
    rests = ()
    for k, (d, yaw) in enumerate(jitter):
        plan = _to_rest(car, ahead(d, 0.0, yaw))
        out, rests = average_rest(plan, car, rests, 5, k)
    # the fifth tick's rest is the mean of the five: 3.0 m ahead, heading 0
    np.testing.assert_allclose(out.poses[-1], [3.0, 0.0, 0.0], atol=1e-9)
    np.testing.assert_allclose(out.poses[0, :2], plan.poses[0, :2], atol=1e-9)  # the rest was already 3.0
    assert len(rests) == 5 and out.motion is plan.motion and out.dt == plan.dt
    # a rest off the others: bent to the mean of itself and the kept four (tick 5 keeps ticks 1-4), the run's
    # waypoints by their arc-length fraction -- the first, a tenth of the way, by a tenth of the correction
    odd = _to_rest(car, ahead(3.2, 0.1, 0.05))
    out, _ = average_rest(odd, car, rests, 5, 5)
    np.testing.assert_allclose(out.poses[-1, :2], [(3.2 + 2.8 + 3.1 + 2.9 + 3.0) / 5, 0.1 / 5], atol=1e-9)
    np.testing.assert_allclose(out.poses[-1, 2], (0.05 + np.radians(-4 + 3 - 3)) / 5, atol=1e-9)
    moved = np.hypot(*(out.poses[0, :2] - odd.poses[0, :2]))
    assert moved == pytest.approx(0.1 * np.hypot(3.2 - 3.0, 0.1 - 0.02))
    # 2.8 m lies 0.55 m from a rest 3.35 m ahead: another place, left out of its mean
    out, _ = average_rest(_to_rest(car, ahead(3.35)), car, rests, 5, 5)
    assert out.poses[-1, 0] == pytest.approx((3.35 + 3.1 + 2.9 + 3.0) / 4)
    # another place (1 m away), the other direction, an open end, the rule off: nothing averaged
    far = _to_rest(car, ahead(4.2))
    assert average_rest(far, car, rests, 5, 5)[0] is far
    back = _to_rest(car, ahead(3.1), direction=-1)
    assert average_rest(back, car, rests, 5, 5)[0] is back
    moving = LocalPlan(np.column_stack([np.linspace(0.3, 3.0, 10), np.zeros(10), np.zeros(10)]),
                       np.ones(10, np.int8), True, 0.2)
    assert average_rest(moving, car, rests, 5, 5) == (moving, rests)
    assert average_rest(plan, car, rests, 1, 5) == (plan, rests)
    # rests older than N - 1 ticks drop out
    assert average_rest(_to_rest(car, ahead(3.4)), car, rests, 5, 40)[1][-1].tick == 40
    assert len(average_rest(_to_rest(car, ahead(3.4)), car, rests, 5, 40)[1]) == 1


def _jittering_rest_drive(average: int, ticks: int = 40) -> float:
    """A planner whose rest lies 3.0 +- 0.2 m ahead of the start, alternating tick by tick, followed by the
    tracker (5 Hz ticks of 10 physics steps). Returns where the car comes to stand [m along x]."""
    from model.closed_loop.commitment import average_rest

    prof, rng, dt = tracking_profile(), np.random.default_rng(0), 0.02
    vs, ts, rests = VehicleState(0.0, 0.0, 0.0, v=0.0, gear=Gear.D), TrackerState(gear=Gear.D), ()
    for k in range(ticks):
        plan = _to_rest(vs.pose, [3.0 + (0.2 if k % 2 else -0.2), 0.0, 0.0])
        if average > 1:
            plan, rests = average_rest(plan, vs.pose, rests, average, k)
        seg = make_segment(plan, vs.pose, V, plan_speed=True)
        for _ in range(10):
            ts, c = track_step(ts, seg, vs, prof, V, dt, rng)
            vs = step_vehicle(vs, c, V, dt)
    assert vs.v == 0.0
    return vs.x


def test_rest_average_parks_a_jittering_planner_at_the_mean():
    assert abs(_jittering_rest_drive(6) - 3.0) < 0.06
    assert abs(_jittering_rest_drive(0) - 3.0) > 0.1


@pytest.mark.parametrize("bad", [-1, True, 1.5])
def test_rest_average_must_be_a_whole_number_of_ticks(bad):
    with pytest.raises(UserError, match="rest_average must be a whole number of ticks"):
        ClosedLoopConfig(rest_average=bad)
