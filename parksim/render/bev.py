"""The ego-centred top-down ground-truth raster (the model's auxiliary BEV target).

E2E Parking's BEV: 200 x 200 cells of 0.1 m (+-10 m) around the ego. The raster is drawn straight
from the scene's boxes (every cell whose centre lies inside a box; numpy only, no GL).

Layout: row 0 is the far front (+x of ``base_link``), column 0 the far left (+y); the cell
``(i, j)`` is centred at ``x = forward_offset + (N/2 - 0.5 - i) * res``, ``y = (N/2 - 0.5 - j) * res``
in ``base_link`` (rear axle; ``forward_offset`` shifts the window's centre forward, e.g. to the
body centre). A cell takes the class of whatever covers its centre, in order of precedence
vehicle > target slot > drivable > none (walls, curbs, pillars and everything outside the lot).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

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


def _fill(img: np.ndarray, polys_pix: np.ndarray, value: int) -> None:
    """Set the cells whose centres lie inside any of the convex polygons (N, K, 2) given in
    continuous (col, row) pixel coordinates."""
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


class BevRasterizer:
    """The BEV raster of one scene at any ego pose; obstacle outlines are prepared once."""

    def __init__(self, scene, spec: BevSpec | None = None):
        self.scene, self.spec = scene, spec or BevSpec()
        lot = scene.lot
        x0, y0, x1, y1 = lot.bounds
        self._lot = np.array([[[x0, y0], [x1, y0], [x1, y1], [x0, y1]]], float)
        self._static = self._boxes(lot.static)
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
            ego = box_corners(x + v.center_offset * c, y + v.center_offset * s, yaw, v.length, v.width)[None]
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
