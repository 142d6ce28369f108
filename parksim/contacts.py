"""Contacts between the ego footprint and the static obstacles, answered by pymunk.

The pymunk space is a cache synced from plain state: static obstacles become static polygons once;
the ego is a kinematic polygon moved to the queried pose. An overlap is reported as a collision,
never resolved. The minimum clearance (footprint to nearest obstacle) comes from shapely, which also
names an obstacle lying wholly inside the footprint (pymunk's query can miss one that small).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import pymunk
import shapely

from parksim.config import VehicleConfig
from parksim.footprint import local_footprint, to_map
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
    """Footprint corners in ``base_link`` (rear axle origin), counter-clockwise (:func:`local_footprint`)."""
    return [tuple(p) for p in local_footprint(vcfg.length, vcfg.width, vcfg.rear_overhang).tolist()]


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
        # the footprint's bounding circle in base_link: centre and radius
        self._ego_c = self._local.mean(0)
        self._ego_r = float(np.hypot(*(self._local - self._ego_c).T).max())
        self._fp_pose: tuple[float, float, float] | None = None
        self._fp = np.zeros((4, 2))
        if self.obstacles:
            corners = np.stack([ob.corners() for ob in self.obstacles])  # (N, 4, 2)
            self._polys = shapely.polygons(corners)
            self._centres = corners.mean(1)  # (N, 2) inside each convex box
            self._radii = np.hypot(*(corners - self._centres[:, None]).transpose(2, 0, 1)).max(1)  # (N,)
        else:
            self._polys = None
        self._ids = np.array([ob.id for ob in self.obstacles])

    def footprint(self, x: float, y: float, yaw: float) -> np.ndarray:
        """(4, 2) ego footprint corners in ``map`` for a rear-axle pose."""
        key = (x, y, yaw)
        if key != self._fp_pose:  # the simulator asks twice per step for the same pose
            self._fp_pose, self._fp = key, to_map(self._local, x, y, yaw)
        return self._fp.copy()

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
        clearance, k = self.nearest(x, y, yaw)
        if clearance == 0.0:  # pymunk can miss an obstacle wholly inside the footprint (a small one: clutter)
            inside = shapely.contains(shapely.polygons(self.footprint(x, y, yaw)), self._polys)
            hits += [str(i) for i in self._ids[inside] if i not in hits]
        return Contact(bool(hits), tuple(sorted(hits)), 0.0 if hits else clearance, str(self._ids[k]))

    def nearest(self, x: float, y: float, yaw: float) -> tuple[float, int]:
        """``(distance [m], index)`` of the obstacle nearest to the footprint at ``(x, y, yaw)``
        (the first one on a tie). Exact: shapely measures only the obstacles whose bounding-circle
        lower bound can beat the smallest centre-to-centre distance, an upper bound on the answer."""
        centre = to_map(self._ego_c[None], x, y, yaw)[0]
        dc = np.hypot(*(self._centres - centre).T)  # both centres lie inside their convex shapes
        cand = np.flatnonzero(dc - self._radii - self._ego_r <= dc.min())
        d = shapely.distance(self._polys[cand], shapely.polygons(self.footprint(x, y, yaw)))
        j = int(np.argmin(d))
        return float(d[j]), int(cand[j])
