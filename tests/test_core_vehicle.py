import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from parksim.config import VehicleConfig
from parksim.vehicle import (
    Controls,
    Gear,
    VehicleState,
    integrate_pose,
    inverse_kinematics,
    pedals_for_accel,
    step_vehicle,
)

CFG = VehicleConfig()
DT = 0.02


def _fit_circle(pts):
    # algebraic least-squares circle fit: x^2 + y^2 + D x + E y + F = 0
    A = np.c_[pts[:, 0], pts[:, 1], np.ones(len(pts))]
    b = -(pts[:, 0] ** 2 + pts[:, 1] ** 2)
    D, E, F = np.linalg.lstsq(A, b, rcond=None)[0]
    return math.sqrt(D * D / 4 + E * E / 4 - F)


@pytest.mark.parametrize("deg", [5.0, 15.0, 30.0])
@pytest.mark.parametrize("gear", [Gear.D, Gear.R])
def test_constant_steer_traces_radius_L_over_tan(deg, gear):
    delta = math.radians(deg)
    s = VehicleState(0.0, 0.0, 0.3, v=0.0, steer=delta, gear=gear)
    c = Controls(throttle=0.15, steer=delta / CFG.max_steer, gear=gear)
    pts = []
    for _ in range(3000):
        s = step_vehicle(s, c, CFG, DT)
        pts.append((s.x, s.y))
    r = _fit_circle(np.asarray(pts[200:]))
    assert r == pytest.approx(CFG.wheelbase / math.tan(delta), rel=0.01)


def test_reverse_moves_backwards():
    s = VehicleState(10.0, 5.0, 0.0, gear=Gear.R)
    for _ in range(100):
        s = step_vehicle(s, Controls(throttle=0.3, gear=Gear.R), CFG, DT)
    assert s.v < -0.3
    assert s.x < 10.0 - 0.3
    assert abs(s.y - 5.0) < 1e-9


def test_steering_limit_and_rate_limit():
    s = VehicleState(0.0, 0.0, 0.0, gear=Gear.D)
    prev = s.steer
    for _ in range(200):
        s = step_vehicle(s, Controls(steer=1.0, gear=Gear.D), CFG, DT)
        assert s.steer - prev <= CFG.max_steer_rate * DT + 1e-12
        assert abs(s.steer) <= CFG.max_steer + 1e-12
        prev = s.steer
    assert s.steer == pytest.approx(CFG.max_steer)
    # full lock to full lock takes 2 * max_steer / rate seconds
    n = 0
    while s.steer > -CFG.max_steer + 1e-9:
        s = step_vehicle(s, Controls(steer=-1.0, gear=Gear.D), CFG, DT)
        n += 1
    assert n * DT == pytest.approx(2 * CFG.max_steer / CFG.max_steer_rate, abs=DT)


def test_controls_are_validated():
    with pytest.raises(ValueError):
        Controls(throttle=1.5)
    with pytest.raises(ValueError):
        Controls(steer=float("nan"))


def test_gear_change_refused_at_speed_and_park_holds():
    s = VehicleState(0.0, 0.0, 0.0, gear=Gear.D)
    for _ in range(100):
        s = step_vehicle(s, Controls(throttle=0.5, gear=Gear.D), CFG, DT)
    assert s.v > 1.0
    s2 = step_vehicle(s, Controls(gear=Gear.R), CFG, DT)
    assert s2.gear == Gear.D  # refused, visible in the state
    while s.v > 0:
        s = step_vehicle(s, Controls(brake=1.0, gear=Gear.D), CFG, DT)
    assert s.v == 0.0
    p = step_vehicle(s, Controls(throttle=1.0, gear=Gear.P), CFG, DT)
    assert p.gear == Gear.P and p.v == 0.0 and (p.x, p.y) == (s.x, s.y)


def test_brake_stops_without_reversing():
    s = VehicleState(0.0, 0.0, 0.0, v=-2.0, gear=Gear.R)
    for _ in range(100):
        s = step_vehicle(s, Controls(brake=1.0, gear=Gear.R), CFG, DT)
    assert s.v == 0.0


def test_creep_and_brake_hold():
    s = VehicleState(0.0, 0.0, 0.0, gear=Gear.D)
    held = step_vehicle(s, Controls(brake=0.3, gear=Gear.D), CFG, DT)
    assert held.v == 0.0
    for _ in range(500):
        s = step_vehicle(s, Controls(gear=Gear.D), CFG, DT)
    assert 0.3 < s.v < CFG.creep_speed


@settings(max_examples=200, deadline=None)
@given(v=st.floats(-3, 3), steer=st.floats(-0.52, 0.52), yaw=st.floats(-3.1, 3.1))
def test_inverse_kinematics_recovers_speed_and_steer(v, steer, yaw):
    x1, y1, yaw1 = integrate_pose(1.0, 2.0, yaw, v, steer, CFG.wheelbase, 0.1)
    vv, ss = inverse_kinematics(np.array([[1.0, 2.0, yaw], [float(x1), float(y1), float(yaw1)]]), 0.1, CFG.wheelbase)
    assert vv[0] == pytest.approx(v, abs=1e-6)
    if abs(v) > 1e-3:
        assert ss[0] == pytest.approx(steer, abs=1e-5)


@settings(max_examples=100, deadline=None)
@given(a=st.floats(-4.0, 2.0), v=st.floats(0.0, 2.9), gear=st.sampled_from([Gear.D, Gear.R]))
def test_pedals_for_accel_inverts_the_longitudinal_model(a, v, gear):
    s = VehicleState(0.0, 0.0, 0.0, v=v * gear.direction, gear=gear)
    th, br = pedals_for_accel(a, s, CFG)
    n = step_vehicle(s, Controls(throttle=th, brake=br, gear=gear), CFG, 1e-3)
    achieved = (n.v - s.v) / 1e-3 * gear.direction
    if 0.0 < th < 1.0 or 0.0 < br < 1.0:
        if not (v < 1e-3 and a < 0):  # at rest, brakes hold instead of reversing
            assert achieved == pytest.approx(a, abs=0.05)


@settings(max_examples=100, deadline=None)
@given(yaw=st.floats(-4.0, 4.0), v=st.floats(-3.0, 3.0), steer=st.floats(-0.6, 0.6))
def test_float_and_array_arc_integration_agree(yaw, v, steer):
    # the per-step float path and the broadcasting numpy path trace the same arcs
    a = integrate_pose(1.5, -2.0, yaw, v, steer, 2.875, 0.02)
    b = integrate_pose(np.array([1.5]), np.array([-2.0]), np.array([yaw]), np.array([v]), np.array([steer]), 2.875, 0.02)
    assert all(type(x) is float for x in a)
    assert np.allclose(a, [x[0] for x in b], rtol=0, atol=1e-12)
