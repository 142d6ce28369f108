"""The ego-centred top-down ground-truth raster (the model's auxiliary BEV target).

E2E Parking's BEV: 200 x 200 cells of 0.1 m (+-10 m) around the ego. The raster is drawn straight
from the scene's boxes (every cell whose centre lies inside a box; numpy and numba, no GL).

Layout: row 0 is the far front (+x of ``base_link``), column 0 the far left (+y); the cell
``(i, j)`` is centred at ``x = forward_offset + (N/2 - 0.5 - i) * res``, ``y = (N/2 - 0.5 - j) * res``
in ``base_link`` (rear axle; ``forward_offset`` shifts the window's centre forward, e.g. to the
body centre). A cell takes the class of whatever covers its centre, in order of precedence
vehicle > target slot > drivable > none (walls, curbs, pillars, the look's clutter and everything
outside the lot).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba as nb
import numpy as np

from parksim.footprint import footprint_corners
from parksim.geometry import box_corners

BEV_NONE, BEV_DRIVABLE, BEV_VEHICLE, BEV_TARGET = 0, 1, 2, 3
BEV_CLASS_NAMES = ("none", "drivable", "vehicle", "target_slot")


@dataclass(frozen=True)
class BevSpec:
    """``size`` cells square of ``resolution`` metres, centred ``forward_offset`` m ahead of the
    rear axle; ``include_ego`` paints the ego's own footprint as a vehicle."""

    size: int = 200
    resolution: float = 0.1
    forward_offset: float = 0.0
    include_ego: bool = False

    def __post_init__(self) -> None:
        if self.size <= 0 or self.resolution <= 0:
            raise ValueError("BEV size and resolution must be positive")

    @property
    def half_extent(self) -> float:
        return self.size * self.resolution / 2

    def to_pixels(self, p_base: np.ndarray) -> np.ndarray:
        """(..., 2) ``base_link`` xy [m] -> (..., 2) continuous (col, row), cell centres at integers."""
        p = np.asarray(p_base, dtype=float)
        c = self.size / 2 - 0.5
        return np.stack([c - p[..., 1] / self.resolution, c - (p[..., 0] - self.forward_offset) / self.resolution], -1)

    def cell_centers(self) -> np.ndarray:
        """(size, size, 2) ``base_link`` xy of every cell centre."""
        k = (self.size / 2 - 0.5 - np.arange(self.size)) * self.resolution
        x = self.forward_offset + k[:, None] + 0 * k[None, :]
        y = k[None, :] + 0 * k[:, None]
        return np.stack([x, y], -1)


_jit = nb.njit(cache=True, fastmath=False, nogil=True)


@_jit
def _cross(q: np.ndarray, a: int, b: int, row: float, col: float) -> float:  # pragma: no cover - compiled
    """Edge ``a -> b`` of ``q`` crossed with ``(col, row) - q[a]``: the reference formula, term by term."""
    return (q[b, 0] - q[a, 0]) * (row - q[a, 1]) - (q[b, 1] - q[a, 1]) * (col - q[a, 0])


@_jit
def _side_span(q: np.ndarray, row: float, c0: int, c1: int, sign: float) -> tuple:  # pragma: no cover - compiled
    """The columns ``[lo, hi]`` of ``c0..c1`` where ``sign * cross >= 0`` for every edge (empty
    when lo > hi). For a fixed row each edge's cross product is monotonic in the column, even
    rounded (it is ``A - e_y * (col - q_x)`` and rounding is monotonic), so each edge keeps a
    prefix or a suffix of the columns; its exact end is found from an estimate by stepping with
    the exact test."""
    k = q.shape[0]
    lo, hi = c0, c1
    for a in range(k):
        b = a + 1 if a + 1 < k else 0
        ey = q[b, 1] - q[a, 1]
        if sign * ey == 0.0 or ey != ey:  # constant along the row (or NaN): all or nothing
            v = sign * _cross(q, a, b, row, float(c0))
            if not v >= 0:
                return 1, 0
            continue
        t = q[a, 0] + (q[b, 0] - q[a, 0]) * (row - q[a, 1]) / ey  # where the cross product is zero
        if sign * ey > 0:  # decreasing in the column: keeps a prefix, find its last column
            j = int(math.floor(t)) if t == t and abs(t) < 1e9 else (c1 if t > 0 else c0 - 1)
            j = min(max(j, c0 - 1), c1)
            while j < c1 and sign * _cross(q, a, b, row, float(j + 1)) >= 0:
                j += 1
            while j >= c0 and not sign * _cross(q, a, b, row, float(j)) >= 0:
                j -= 1
            hi = min(hi, j)
        else:  # increasing: keeps a suffix, find its first column
            j = int(math.ceil(t)) if t == t and abs(t) < 1e9 else (c0 if t < 0 else c1 + 1)
            j = min(max(j, c0), c1 + 1)
            while j > c0 and sign * _cross(q, a, b, row, float(j - 1)) >= 0:
                j -= 1
            while j <= c1 and not sign * _cross(q, a, b, row, float(j)) >= 0:
                j += 1
            lo = max(lo, j)
        if lo > hi:
            return 1, 0
    return lo, hi


@_jit
def _fill_kernel(img: np.ndarray, polys_pix: np.ndarray, value: int) -> None:  # pragma: no cover - compiled
    n_rows, n_cols = img.shape
    n_poly, k = polys_pix.shape[0], polys_pix.shape[1]
    for p in range(n_poly):
        q = polys_pix[p]
        xmin, ymin, xmax, ymax = q[0, 0], q[0, 1], q[0, 0], q[0, 1]
        for a in range(1, k):
            xmin, xmax = min(xmin, q[a, 0]), max(xmax, q[a, 0])
            ymin, ymax = min(ymin, q[a, 1]), max(ymax, q[a, 1])
        c0, r0 = max(int(math.floor(xmin)), 0), max(int(math.floor(ymin)), 0)
        c1, r1 = min(int(math.ceil(xmax)), n_cols - 1), min(int(math.ceil(ymax)), n_rows - 1)
        for r in range(r0, r1 + 1):
            row = float(r)
            # inside = every cross product >= 0 (one span) or every one <= 0 (another span)
            plo, phi = _side_span(q, row, c0, c1, 1.0)
            nlo, nhi = _side_span(q, row, c0, c1, -1.0)
            for c in range(plo, phi + 1):
                img[r, c] = value
            for c in range(nlo, nhi + 1):
                img[r, c] = value


def _fill(img: np.ndarray, polys_pix: np.ndarray, value: int) -> None:
    """Set the cells whose centres lie inside any of the convex polygons (N, K, 2) given in
    continuous (col, row) pixel coordinates: cell ``(r, c)`` is inside when the cross products
    ``e_k x (p - q_k)`` of every edge ``e_k = q_{k+1} - q_k`` are all >= 0 or all <= 0 (so a
    centre on an edge is inside). Compiled with numba (float64, no fast-math: the same numbers
    as the numpy formula ``tests/test_render_bev_fill.py`` checks it against)."""
    polys = np.ascontiguousarray(polys_pix, dtype=np.float64)
    if polys.ndim != 3 or polys.shape[-1] != 2:
        raise ValueError(f"polygons must be (N, K, 2), not {polys.shape}")
    if len(polys) and polys.shape[1]:
        _fill_kernel(img, polys, int(value))


class BevRasterizer:
    """The BEV raster of one scene at any ego pose; obstacle outlines are prepared once."""

    def __init__(self, scene, spec: BevSpec | None = None):
        self.scene, self.spec = scene, spec or BevSpec()
        lot = scene.lot
        x0, y0, x1, y1 = lot.bounds
        self._lot = np.array([[[x0, y0], [x1, y0], [x1, y1], [x0, y1]]], float)
        self._static = self._boxes(lot.static + tuple(getattr(scene, "clutter", ())))
        self._cars = self._boxes(scene.static_cars)
        self._target = scene.slot.corners()[None]

    @staticmethod
    def _boxes(obs):
        if not obs:
            return np.zeros((0, 4, 2)), np.zeros((0, 2)), np.zeros(0)
        a = np.array([(o.x, o.y, o.yaw, o.length, o.width) for o in obs], float)
        return box_corners(a[:, 0], a[:, 1], a[:, 2], a[:, 3], a[:, 4]), a[:, :2], np.hypot(a[:, 3], a[:, 4]) / 2

    def __call__(self, pose) -> np.ndarray:
        """(size, size) uint8 BEV classes around the rear-axle ``pose`` (x, y, yaw) in ``map``."""
        spec = self.spec
        x, y, yaw = (float(v) for v in pose)
        c, s = math.cos(yaw), math.sin(yaw)
        centre = np.array([x + spec.forward_offset * c, y + spec.forward_offset * s])
        reach = spec.half_extent * math.sqrt(2)

        def pix(polys):  # (N, K, 2) map -> pixels
            d = polys - np.array([x, y])
            base = np.stack([c * d[..., 0] + s * d[..., 1], -s * d[..., 0] + c * d[..., 1]], -1)
            return spec.to_pixels(base)

        def near(boxes):
            corners, centres, radius = boxes
            keep = np.hypot(*(centres - centre).T) < reach + radius if len(centres) else np.zeros(0, bool)
            return corners[keep]

        img = np.zeros((spec.size, spec.size), np.uint8)
        _fill(img, pix(self._lot), BEV_DRIVABLE)
        _fill(img, pix(near(self._static)), BEV_NONE)
        _fill(img, pix(self._target), BEV_TARGET)
        cars = near(self._cars)
        if spec.include_ego:
            v = self.scene.config.vehicle
            ego = footprint_corners(x, y, yaw, v.length, v.width, v.center_offset)[None]
            cars = np.concatenate([cars, ego])
        _fill(img, pix(cars), BEV_VEHICLE)
        return img


def bev_raster(scene, pose, spec: BevSpec | None = None) -> np.ndarray:
    """(size, size) uint8 BEV classes around the rear-axle ``pose`` (x, y, yaw) in ``map`` (use a
    :class:`BevRasterizer` for many poses of one scene)."""
    return BevRasterizer(scene, spec)(pose)


def bev_masks(labels: np.ndarray) -> np.ndarray:
    """(3, H, W) bool one-hot planes drivable, vehicle, target slot (``none`` cells are all False)."""
    return np.stack([labels == BEV_DRIVABLE, labels == BEV_VEHICLE, labels == BEV_TARGET])


BEV_COLORS = np.array([[40, 40, 40], [150, 150, 150], [60, 60, 220], [60, 200, 60]], np.uint8)  # RGB


def bev_image(labels: np.ndarray) -> np.ndarray:
    """(H, W, 3) uint8 RGB picture of a BEV label raster."""
    return BEV_COLORS[labels]
