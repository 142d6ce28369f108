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
