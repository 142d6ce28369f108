"""The compiled BEV polygon fill gives exactly the cells of the original numpy formula (kept here
as the reference), which agree with shapely's point-in-polygon away from the edges."""

import math

import numpy as np
import pytest
import shapely
from hypothesis import given, settings
from hypothesis import strategies as st

from parksim.render.bev import BevRasterizer, BevSpec, _fill
from parksim.tasks import Task, make_scene


def fill_reference(img: np.ndarray, polys_pix: np.ndarray, value: int) -> None:
    """The reference: a plain numpy raster (cell centre inside a convex polygon)."""
    n_rows, n_cols = img.shape
    lo = np.maximum(np.floor(polys_pix.min(1)).astype(int), 0)
    hi = np.minimum(np.ceil(polys_pix.max(1)).astype(int), (n_cols - 1, n_rows - 1))
    for q, (c0, r0), (c1, r1) in zip(polys_pix, lo, hi):
        if c0 > c1 or r0 > r1:
            continue
        cols = np.arange(c0, c1 + 1, dtype=float)[None, None, :]
        rows = np.arange(r0, r1 + 1, dtype=float)[None, :, None]
        e = np.roll(q, -1, axis=0) - q
        cross = e[:, 0, None, None] * (rows - q[:, 1, None, None]) - e[:, 1, None, None] * (cols - q[:, 0, None, None])
        inside = np.all(cross >= 0, axis=0) | np.all(cross <= 0, axis=0)
        img[r0:r1 + 1, c0:c1 + 1][inside] = value


def boxes(rng, n, size, grid=None):
    """(n, 4, 2) rotated rectangles in pixel coordinates, some partly or wholly off the raster;
    with ``grid``, centres, sizes and angles snap to values that put corners and edges exactly on
    cell centres."""
    c = rng.uniform(-0.3 * size, 1.3 * size, (n, 2))
    half = rng.uniform(0.2, 0.4 * size, (n, 2))
    yaw = rng.uniform(-math.pi, math.pi, n)
    if grid:
        c, half = np.round(c * grid) / grid, np.round(half * grid) / grid + 0.5
        yaw = rng.choice([0.0, math.pi / 2, math.pi / 4, -math.pi / 4, math.atan2(1, 2)], n)
    u = np.stack([np.cos(yaw), np.sin(yaw)], -1)
    v = np.stack([-u[:, 1], u[:, 0]], -1)
    sx, sy = np.array([1, -1, -1, 1.0]), np.array([1, 1, -1, -1.0])
    return c[:, None] + sx[None, :, None] * half[:, None, :1] * u[:, None] + sy[None, :, None] * half[:, None, 1:] * v[:, None]


@pytest.mark.parametrize("grid", [None, 1, 2])
def test_fill_equals_the_numpy_reference_on_random_boxes(grid):
    rng = np.random.default_rng(7 + (grid or 0))
    for size in (1, 7, 60):
        for _ in range(20):
            polys = boxes(rng, int(rng.integers(0, 6)), size, grid)
            if rng.random() < 0.3:
                polys = polys[:, ::-1]  # clockwise as well as anticlockwise
            a = rng.integers(0, 4, (size, size + 3), dtype=np.uint8)
            b = a.copy()
            _fill(a, polys, 9)
            fill_reference(b, polys, 9)
            assert np.array_equal(a, b)


coord = st.floats(-5.0, 25.0, allow_nan=False, width=64)


@settings(max_examples=300, deadline=None)
@given(st.lists(st.tuples(coord, coord), min_size=3, max_size=8), st.integers(1, 4))
def test_fill_equals_the_numpy_reference_on_any_convex_polygon(points, halves):
    hull = shapely.MultiPoint(points).convex_hull
    if hull.geom_type != "Polygon":
        return
    q = np.asarray(hull.exterior.coords)[:-1]
    q = np.round(q * halves) / halves  # vertices on cell centres and half-cells too: many exact hits
    a = np.zeros((20, 20), np.uint8)
    b = a.copy()
    _fill(a, q[None], 5)
    fill_reference(b, q[None], 5)
    assert np.array_equal(a, b)


def test_fill_agrees_with_shapely_away_from_edges():
    rng = np.random.default_rng(3)
    polys = boxes(rng, 8, 50)
    img = np.zeros((50, 50), np.uint8)
    for k, q in enumerate(polys):
        _fill(img, q[None], k + 1)
    r, c = np.mgrid[0:50, 0:50]
    pts = shapely.points(c.ravel().astype(float), r.ravel().astype(float))
    want = np.zeros(2500, np.uint8)
    for k, q in enumerate(polys):
        poly = shapely.Polygon(q)
        inside = shapely.contains_xy(poly, c.ravel().astype(float), r.ravel().astype(float))
        want[inside] = k + 1  # later polygons take precedence, as in _fill's callers
        near_edge = shapely.distance(poly.exterior, pts) < 1e-6
        want[near_edge] = img.ravel()[near_edge]  # on an edge: either answer is a fair reading
    assert np.array_equal(img.ravel(), want)


def test_fill_rejects_badly_shaped_polygons_and_skips_empty_ones():
    img = np.zeros((5, 5), np.uint8)
    _fill(img, np.zeros((0, 4, 2)), 1)
    assert not img.any()
    with pytest.raises(ValueError):
        _fill(img, np.zeros((4, 2)), 1)


def test_rasterizer_equals_the_reference_along_a_drive():
    import parksim.render.bev as bev

    scene = make_scene(Task("3", 16, 0))
    rast = BevRasterizer(scene, BevSpec(include_ego=True))
    s, g = scene.start, scene.goal
    for k, f in enumerate(np.linspace(0, 1, 12)):
        pose = (s.x + f * (g.x - s.x), s.y + f * (g.y - s.y), s.yaw + f * (g.yaw - s.yaw) + 0.1 * math.sin(k))
        fast = rast(pose)
        bev._fill = fill_reference
        try:
            slow = rast(pose)
        finally:
            bev._fill = _fill
        assert np.array_equal(fast, slow)
