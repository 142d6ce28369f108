"""The shared ego geometry (parksim.footprint), the angle wrap and the top-down view (parksim.topdown):
property tests and the equality with the plain formulas."""

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from parksim.config import VehicleConfig
from parksim.footprint import (
    body_centre,
    center_offset,
    ego_footprint,
    footprint_corners,
    local_footprint,
    rear_axle_from_centre,
    to_map,
)
from parksim.geometry import box_corners, wrap_angle, wrap_angle_f
from parksim.topdown import TopDownView

coord = st.floats(-200, 200, allow_nan=False)
angle = st.floats(-20, 20, allow_nan=False)
V = VehicleConfig()


@settings(max_examples=200, deadline=None)
@given(coord, coord, angle)
def test_footprint_contains_the_body_centre_and_has_the_body_size(x, y, yaw):
    fp = ego_footprint((x, y, yaw), V)
    cx, cy = body_centre(x, y, yaw, V.center_offset)
    assert np.allclose(fp.mean(0), (cx, cy), atol=1e-9)
    # corners at half the diagonal from the centre; sides of length and width
    assert np.allclose(np.hypot(*(fp - (cx, cy)).T), math.hypot(V.length, V.width) / 2, atol=1e-9)
    assert math.isclose(np.hypot(*(fp[0] - fp[1])), V.length, abs_tol=1e-9)
    assert math.isclose(np.hypot(*(fp[1] - fp[2])), V.width, abs_tol=1e-9)
    # the rear axle lies inside the footprint, rear_overhang ahead of the rear edge
    rear_mid = (fp[1] + fp[2]) / 2
    assert math.isclose(np.hypot(*(rear_mid - (x, y))), V.rear_overhang, abs_tol=1e-9)


@settings(max_examples=200, deadline=None)
@given(coord, coord, angle)
def test_rear_axle_and_body_centre_are_inverse(x, y, yaw):
    cx, cy = body_centre(x, y, yaw, V.center_offset)
    bx, by = rear_axle_from_centre(cx, cy, yaw, V.center_offset)
    assert math.isclose(bx, x, abs_tol=1e-9) and math.isclose(by, y, abs_tol=1e-9)


@settings(max_examples=200, deadline=None)
@given(coord, coord, angle)
def test_base_link_corners_map_onto_the_footprint(x, y, yaw):
    loc = local_footprint(V.length, V.width, V.rear_overhang)
    assert np.allclose(to_map(loc, x, y, yaw), ego_footprint((x, y, yaw), V), atol=1e-9)


@settings(max_examples=100, deadline=None)
@given(st.lists(st.tuples(coord, coord, angle), min_size=1, max_size=8))
def test_arrays_give_the_scalar_values_bit_for_bit(poses):
    p = np.array(poses)
    cx, cy = body_centre(p[:, 0], p[:, 1], p[:, 2], V.center_offset)
    for i, (x, y, yaw) in enumerate(poses):
        assert (cx[i], cy[i]) == body_centre(x, y, yaw, V.center_offset)
        # the plain formula: the rear axle moved by the offset along the heading
        assert cx[i] == x + V.center_offset * math.cos(yaw) and cy[i] == y + V.center_offset * math.sin(yaw)
    fa = footprint_corners(p[:, 0], p[:, 1], p[:, 2], V.length, V.width, V.center_offset)
    old = box_corners(p[:, 0] + V.center_offset * np.cos(p[:, 2]), p[:, 1] + V.center_offset * np.sin(p[:, 2]),
                      p[:, 2], V.length, V.width)
    assert np.array_equal(fa, old)


def test_center_offset_is_the_configs():
    assert center_offset(V.length, V.rear_overhang) == V.center_offset


@settings(max_examples=300, deadline=None)
@given(st.floats(-1e4, 1e4, allow_nan=False))
def test_wrap_lands_in_minus_pi_pi_and_keeps_the_direction(a):
    w = wrap_angle_f(a)
    assert -math.pi <= w < math.pi
    assert w == float(wrap_angle(a))
    assert math.isclose(math.cos(w), math.cos(a), abs_tol=1e-9) and math.isclose(math.sin(w), math.sin(a), abs_tol=1e-9)


@settings(max_examples=100, deadline=None)
@given(coord, coord, st.floats(1, 50), st.floats(-100, 100), st.floats(-100, 100))
def test_topdown_pixels_follow_the_map_axes(x, y, scale, dx, dy):
    v = TopDownView((x, y), scale, 300, 250)
    assert v.point((x, y)) == (300, 250)
    u, w = v.px([[x + dx, y + dy]])[0]
    assert abs(u - (300 + dx * scale)) <= 0.5 + 1e-6 and abs(w - (250 - dy * scale)) <= 0.5 + 1e-6


def test_the_target_count_is_the_layouts():
    from parksim.config import LotConfig
    from parksim.lot import N_TARGETS, build_lot

    assert N_TARGETS == len(build_lot().target_slots) == 16
    for n in range(2, 21, 2):
        assert LotConfig(n_cols=n).n_targets == len(build_lot(LotConfig(n_cols=n)).target_slots)
