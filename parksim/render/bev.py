"""The ego-centred top-down ground-truth raster (the model's auxiliary BEV target).

E2E Parking's BEV: 200 x 200 cells of 0.1 m (+-10 m) around the ego. The raster is drawn straight
from the scene's boxes with OpenCV polygon filling (sub-pixel exact edges; no GL needed).

Layout: row 0 is the far front (+x of ``base_link``), column 0 the far left (+y); the cell
``(i, j)`` is centred at ``x = forward_offset + (N/2 - 0.5 - i) * res``, ``y = (N/2 - 0.5 - j) * res``
in ``base_link`` (rear axle; ``forward_offset`` shifts the window's centre forward, e.g. to the
body centre). A cell takes the class of whatever covers its centre, in order of precedence
vehicle > target slot > drivable > none (walls, curbs, pillars and everything outside the lot).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from parksim.geometry import box_corners

BEV_NONE, BEV_DRIVABLE, BEV_VEHICLE, BEV_TARGET = 0, 1, 2, 3
BEV_CLASS_NAMES = ("none", "drivable", "vehicle", "target_slot")
_SHIFT = 4  # fixed-point bits for cv2.fillPoly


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


def _to_base(pts_map: np.ndarray, pose) -> np.ndarray:
    x, y, yaw = (float(v) for v in pose)
    c, s = math.cos(yaw), math.sin(yaw)
    d = np.asarray(pts_map, dtype=float) - np.array([x, y])
    return np.stack([c * d[..., 0] + s * d[..., 1], -s * d[..., 0] + c * d[..., 1]], -1)


def _fill(img: np.ndarray, polys_map: list[np.ndarray], pose, spec: BevSpec, value: int) -> None:
    if not polys_map:
        return
    pix = [np.round(spec.to_pixels(_to_base(p, pose)) * (1 << _SHIFT)).astype(np.int32) for p in polys_map]
    cv2.fillPoly(img, pix, int(value), lineType=cv2.LINE_8, shift=_SHIFT)


def bev_raster(scene, pose, spec: BevSpec | None = None) -> np.ndarray:
    """(size, size) uint8 BEV classes around the rear-axle ``pose`` (x, y, yaw) in ``map``."""
    spec = spec or BevSpec()
    img = np.zeros((spec.size, spec.size), np.uint8)
    x, y, yaw = (float(v) for v in pose)
    cx, cy = x + spec.forward_offset * math.cos(yaw), y + spec.forward_offset * math.sin(yaw)
    reach = spec.half_extent * math.sqrt(2) + 6.0

    def near(ob) -> bool:
        return math.hypot(ob.x - cx, ob.y - cy) < reach + max(ob.length, ob.width) / 2

    lot = scene.lot
    x0, y0, x1, y1 = lot.bounds
    _fill(img, [np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]])], pose, spec, BEV_DRIVABLE)
    _fill(img, [ob.corners() for ob in lot.static if near(ob)], pose, spec, BEV_NONE)
    _fill(img, [scene.slot.corners()], pose, spec, BEV_TARGET)
    cars = [ob.corners() for ob in scene.static_cars if near(ob)]
    if spec.include_ego:
        v = scene.config.vehicle
        cars.append(box_corners(x + v.center_offset * math.cos(yaw), y + v.center_offset * math.sin(yaw), yaw,
                                v.length, v.width))
    _fill(img, cars, pose, spec, BEV_VEHICLE)
    return img


def bev_masks(labels: np.ndarray) -> np.ndarray:
    """(3, H, W) bool one-hot planes drivable, vehicle, target slot (``none`` cells are all False)."""
    return np.stack([labels == BEV_DRIVABLE, labels == BEV_VEHICLE, labels == BEV_TARGET])


BEV_COLORS = np.array([[40, 40, 40], [150, 150, 150], [60, 60, 220], [60, 200, 60]], np.uint8)  # RGB


def bev_image(labels: np.ndarray) -> np.ndarray:
    """(H, W, 3) uint8 RGB picture of a BEV label raster."""
    return BEV_COLORS[labels]
