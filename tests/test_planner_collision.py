"""Exact footprint checks: SAT agrees with shapely, and a corner that reaches between two
sampled poses is caught by the swept-area growth while a plain per-sample check misses it."""

import math

import numpy as np
import pytest
import shapely

from datagen.planning.collision import (
    car_geometry,
    clearance,
    first_hit,
    pack_obstacles,
    path_collision_free,
    pose_hits,
    sweep_inflation,
)
from parksim.geometry import box_corners

L, W, RO, WB = 4.69, 1.85, 0.97, 2.875
CAR = car_geometry(L, W, RO)
BIG = np.array([-1e3, -1e3, 1e3, 1e3])


def _ego_poly(x, y, yaw):
    off = L / 2 - RO
    return shapely.polygons(box_corners(x + off * math.cos(yaw), y + off * math.sin(yaw), yaw, L, W))


def test_sat_agrees_with_shapely_on_random_boxes():
    rng = np.random.default_rng(3)
    disagreements = 0
    for _ in range(3000):
        ob = {"x": rng.uniform(-5, 5), "y": rng.uniform(-5, 5), "yaw": rng.uniform(-3.2, 3.2),
              "length": rng.uniform(0.05, 5), "width": rng.uniform(0.05, 2.5)}
        x, y, t = rng.uniform(-2, 2), rng.uniform(-2, 2), rng.uniform(-3.2, 3.2)
        ours = pose_hits(x, y, t, CAR, 0.0, pack_obstacles([ob]), BIG) == 0
        poly = shapely.polygons(box_corners(ob["x"], ob["y"], ob["yaw"], ob["length"], ob["width"]))
        d = shapely.distance(_ego_poly(x, y, t), poly)
        truth = shapely.intersects(_ego_poly(x, y, t), poly)
        if ours != truth and d > 1e-9:
            disagreements += 1
        if not truth:
            assert clearance(x, y, t, CAR, pack_obstacles([ob])) == pytest.approx(d, abs=1e-9)
    assert disagreements == 0


def _corner_case(ds):
    """A full-lock left turn sampled every ``ds`` m, and a 0.1 mm pillar on the path of the
    front-right corner halfway between samples 2 and 3 (just inside its arc)."""
    k = math.tan(math.radians(30)) / WB
    s = np.arange(0, 6) * ds
    th = s * k
    poses = np.column_stack([np.sin(th) / k, (1 - np.cos(th)) / k, th])
    # front-right corner in base_link and its circle about the ICR (0, 1/k)
    px, py = L - RO, -W / 2
    rho = math.hypot(px, py - 1 / k)
    phi0 = math.atan2(py - 1 / k, px)
    phi = phi0 + 2.5 * ds * k  # halfway between samples 2 and 3
    r = rho - 2e-4
    pillar = {"x": r * math.cos(phi), "y": 1 / k + r * math.sin(phi), "yaw": 0.0, "length": 1e-4, "width": 1e-4}
    return poses, k, pack_obstacles([pillar]), pillar


@pytest.mark.parametrize("ds", [0.5, 0.1])
def test_corner_between_two_samples_is_caught(ds):
    poses, k, obs, pillar = _corner_case(ds)
    pp = shapely.polygons(box_corners(pillar["x"], pillar["y"], 0.0, pillar["length"], pillar["width"]))
    # ground truth: the body really sweeps over the pillar between samples 2 and 3 ...
    mid = 2.5 * ds * k
    assert shapely.intersects(_ego_poly(math.sin(mid) / k, (1 - math.cos(mid)) / k, mid), pp)
    # ... while none of the sampled footprints touches it: a per-sample check misses it
    assert not any(shapely.intersects(_ego_poly(*p), pp) for p in poses)
    assert first_hit(poses, np.zeros(len(poses)), CAR, obs, BIG) == -1
    # the swept-area growth catches it
    infl = np.full(len(poses), sweep_inflation(ds, k, L, W, RO))
    assert first_hit(poses, infl, CAR, obs, BIG) in (2, 3)
    rows = np.column_stack([poses, np.ones(len(poses)), np.full(len(poses), k)])
    assert not path_collision_free(rows, CAR, obs, BIG, (L, W, RO))
    ux, uy = pillar["x"], pillar["y"] - 1 / k  # outward from the turn centre
    n = math.hypot(ux, uy)
    far = pack_obstacles([{**pillar, "x": pillar["x"] + 0.4 * ux / n, "y": pillar["y"] + 0.4 * uy / n}])
    assert path_collision_free(rows, CAR, far, BIG, (L, W, RO))


def test_bounds_are_enforced():
    assert pose_hits(0.5, 5.0, 0.0, CAR, 0.0, pack_obstacles([]), np.array([0.0, 0.0, 20.0, 10.0])) == -2
    assert pose_hits(5.0, 5.0, 0.0, CAR, 0.0, pack_obstacles([]), np.array([0.0, 0.0, 20.0, 10.0])) == -1
