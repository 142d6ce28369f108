"""Contacts between the ego footprint and the static obstacles, answered by pymunk.

The pymunk space is a cache synced from plain state: static obstacles become static polygons once;
the ego is a kinematic polygon moved to the queried pose. An overlap is reported as a collision,
never resolved. The minimum clearance (footprint to nearest obstacle) comes from shapely.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np
import pymunk
import shapely

from parksim.config import VehicleConfig
from parksim.lot import Obstacle


@dataclass(frozen=True)
class Contact:
    """Result of one contact query.

    ``collided``: the footprint overlaps at least one obstacle; ``ids``: the obstacles it overlaps;
    ``clearance``: distance from the footprint to the nearest obstacle [m] (0 when overlapping);
    ``nearest``: that obstacle's id.
    """

    collided: bool
    ids: tuple[str, ...]
    clearance: float
    nearest: str


def ego_local_corners(vcfg: VehicleConfig) -> list[tuple[float, float]]:
    """Footprint corners in ``base_link`` (rear axle origin), counter-clockwise."""
    f = vcfg.length - vcfg.rear_overhang
    r = -vcfg.rear_overhang
    w = vcfg.width / 2
    return [(f, w), (r, w), (r, -w), (f, -w)]


class ContactChecker:
    """Answers "does the ego at this rear-axle pose touch anything, and how close is it?"."""

    def __init__(self, obstacles: Sequence[Obstacle], vcfg: VehicleConfig):
        self.obstacles = tuple(obstacles)
        self.space = pymunk.Space()
        self._by_shape: dict[pymunk.Shape, str] = {}
        for ob in self.obstacles:
            shape = pymunk.Poly(self.space.static_body, [tuple(c) for c in ob.corners()])
            shape.collision_type = 1
            self.space.add(shape)
            self._by_shape[shape] = ob.id
        self.body = pymunk.Body(body_type=pymunk.Body.KINEMATIC)
        self.ego = pymunk.Poly(self.body, ego_local_corners(vcfg))
        self.space.add(self.body, self.ego)
        self._local = np.asarray(ego_local_corners(vcfg))
        self._polys = shapely.polygons(np.stack([ob.corners() for ob in self.obstacles])) if self.obstacles else None
        self._ids = np.array([ob.id for ob in self.obstacles])

    def footprint(self, x: float, y: float, yaw: float) -> np.ndarray:
        """(4, 2) ego footprint corners in ``map`` for a rear-axle pose."""
        c, s = np.cos(yaw), np.sin(yaw)
        loc = self._local
        return np.stack([x + c * loc[:, 0] - s * loc[:, 1], y + s * loc[:, 0] + c * loc[:, 1]], -1)

    def query(self, x: float, y: float, yaw: float) -> Contact:
        """Contact state of the ego at rear-axle pose ``(x, y, yaw)`` in ``map``."""
        self.body.position = (x, y)
        self.body.angle = yaw
        self.space.reindex_shapes_for_body(self.body)
        hits = []
        for info in self.space.shape_query(self.ego):
            pts = info.contact_point_set.points
            if pts and min(p.distance for p in pts) < 0.0:
                hits.append(self._by_shape[info.shape])
        if self._polys is None:
            return Contact(bool(hits), tuple(sorted(hits)), float("inf"), "")
        ego = shapely.polygons(self.footprint(x, y, yaw))
        d = shapely.distance(self._polys, ego)
        k = int(np.argmin(d))
        clearance = 0.0 if hits else float(d[k])
        return Contact(bool(hits), tuple(sorted(hits)), clearance, str(self._ids[k]))
