"""The one top-down (north-up, map-frame) drawing: a map -> pixel transform and the OpenCV strokes every
top-down view is made of (obstacle boxes, slot and footprint outlines, the ego, a trace). It lives outside
``parksim.render`` so that drawing one needs only OpenCV (not the camera renderer).

Used by the episode replay (:mod:`datagen.dataset.replay`) and the closed-loop videos
(:mod:`model.closed_loop.video`); each picks its window, scale and colours. Images are ``(H, W, 3)``
uint8 in whatever channel order the caller's colours are given in; lengths in metres, angles in radians.
"""

from __future__ import annotations

import cv2
import numpy as np

from parksim.footprint import footprint_corners
from parksim.geometry import box_corners


class TopDownView:
    """A north-up window on ``map``: the point ``centre`` (x, y) [m] lands on pixel ``(u0, v0)`` and one
    metre is ``scale`` pixels (x to the right, y up on screen)."""

    def __init__(self, centre, scale: float, u0: float, v0: float):
        self.centre = (float(centre[0]), float(centre[1]))
        self.scale = float(scale)
        self.u0, self.v0 = float(u0), float(v0)

    def px(self, xy) -> np.ndarray:
        """(N, 2) map metres (anything reshapeable to it) -> (N, 2) int32 pixels, rounded half to even."""
        xy = np.asarray(xy, float).reshape(-1, 2)
        u = (xy[:, 0] - self.centre[0]) * self.scale + self.u0
        v = self.v0 - (xy[:, 1] - self.centre[1]) * self.scale
        return np.round(np.stack([u, v], -1)).astype(np.int32)

    def point(self, p) -> tuple[int, int]:
        """One map point (x, y) -> its pixel as a tuple (what OpenCV's point arguments take)."""
        u, v = self.px(p)[0]
        return int(u), int(v)

    def fill(self, img: np.ndarray, poly, color, edge=None, thickness: int = 1) -> None:
        """Fill the map polygon ``poly`` (K, 2) with ``color`` and, with ``edge``, outline it."""
        p = self.px(poly)
        cv2.fillPoly(img, [p], color, cv2.LINE_AA)
        if edge is not None:
            cv2.polylines(img, [p], True, edge, thickness, cv2.LINE_AA)

    def outline(self, img: np.ndarray, pts, color, thickness: int = 1, closed: bool = True) -> None:
        """Stroke the map polyline ``pts`` (K, 2) (closed: a polygon outline)."""
        cv2.polylines(img, [self.px(pts)], closed, color, thickness, cv2.LINE_AA)

    def box(self, img: np.ndarray, x: float, y: float, yaw: float, length: float, width: float, color,
            edge=None) -> None:
        """A filled oriented box (an obstacle) centred at ``(x, y)`` with heading ``yaw``."""
        self.fill(img, box_corners(x, y, yaw, length, width), color, edge)

    @staticmethod
    def ego_corners(pose, length: float, width: float, center_offset: float) -> np.ndarray:
        """(4, 2) footprint of the ego at rear-axle ``pose`` (x, y, yaw) (:func:`parksim.footprint.footprint_corners`)."""
        x, y, yaw = (float(v) for v in pose[:3])
        return footprint_corners(x, y, yaw, length, width, center_offset)
