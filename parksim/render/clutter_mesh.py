"""The clutter of a scene (:mod:`parksim.clutter`) as triangle soups: a traffic cone (a base plate and
an octagonal frustum banded orange-white-orange), a bollard (an octagonal post with a white band), a
shopping trolley (a tapered basket on four posts with a tray and a handle bar) and a kerb stone (a
box).

Every part lies inside the object's footprint box and below its height, so the contacts, the BEV and
the planner's boxes contain what the cameras see; the parts take the static-obstacle class
``curb_wall`` (:data:`parksim.render.soup.CURB_WALL`). Faces looking straight down are left out
(never seen from above the ground), as for the other solids.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.spatial import ConvexHull

from parksim.lot import Obstacle
from parksim.render.soup import CURB_WALL, TriSoup

WHITE = (0.80, 0.80, 0.78)  # the reflective bands (linear albedo)
DARK = (0.04, 0.04, 0.045)  # a cone's base plate
_OCT = np.arange(8) * (2 * math.pi / 8) + math.pi / 8  # octagon angles, a flat side facing +x


def _convex(points: np.ndarray) -> np.ndarray:
    """(M, 3, 3) outward-wound triangles of the convex hull of ``points`` (N, 3), without the faces
    looking straight down."""
    p = np.asarray(points, float)
    h = ConvexHull(p)
    tri = p[h.simplices]
    flip = np.einsum("ij,ij->i", np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), h.equations[:, :3]) < 0
    tri[flip] = tri[flip][:, ::-1]
    return tri[h.equations[:, 2] > -0.99]


def _box(x0: float, x1: float, y0: float, y1: float, z0: float, z1: float) -> np.ndarray:
    return np.array([[x, y, z] for x in (x0, x1) for y in (y0, y1) for z in (z0, z1)])


def _ring(r: float, z: float) -> np.ndarray:
    return np.column_stack([r * np.cos(_OCT), r * np.sin(_OCT), np.full(8, z)])


def _frustum(r0: float, r1: float, z0: float, z1: float) -> np.ndarray:
    return np.vstack([_ring(r0, z0), _ring(r1, z1)])


def _cone(ob: Obstacle) -> list[tuple[np.ndarray, tuple]]:
    L, W, H = ob.length, ob.width, ob.height
    plate = 0.03
    r0, r1 = 0.42 * min(L, W), 0.025

    def r(z: float) -> float:
        return r0 + (r1 - r0) * (z - plate) / (H - plate)

    z = (plate, plate + 0.45 * (H - plate), plate + 0.65 * (H - plate), H)
    parts = [(_box(-L / 2, L / 2, -W / 2, W / 2, 0.0, plate), DARK)]
    for (za, zb), col in zip(zip(z[:-1], z[1:]), (ob.color, WHITE, ob.color)):
        parts.append((_frustum(r(za), r(zb), za, zb), col))
    return parts


def _bollard(ob: Obstacle) -> list[tuple[np.ndarray, tuple]]:
    rad, H = min(ob.length, ob.width) / 2, ob.height
    z = (0.0, 0.75 * H, 0.85 * H, H - 0.03)
    parts = [(_frustum(rad, rad, za, zb), col) for (za, zb), col in zip(zip(z[:-1], z[1:]), (ob.color, WHITE, ob.color))]
    parts.append((_frustum(rad, 0.6 * rad, H - 0.03, H), ob.color))  # a bevelled cap
    return parts


def _trolley(ob: Obstacle) -> list[tuple[np.ndarray, tuple]]:
    L, W, H = ob.length, ob.width, ob.height
    zb, zt = 0.45, H - 0.08
    basket = np.vstack([_box(-L / 2 + 0.15, L / 2 - 0.10, -0.40 * W, 0.40 * W, zb, zb)[::2],
                        _box(-L / 2 + 0.06, L / 2, -W / 2, W / 2, zt, zt)[::2]])
    parts = [(basket, ob.color)]
    handle = _box(-L / 2, -L / 2 + 0.04, -W / 2, W / 2, H - 0.04, H)
    parts.append((handle, (0.05, 0.05, 0.05)))
    parts.append((_box(-L / 2 + 0.04, -L / 2 + 0.07, -0.05, 0.05, zt, H - 0.04), ob.color))  # the handle's stem
    xp, yp = L / 2 - 0.16, 0.38 * W
    for sx in (-1, 1):
        for sy in (-1, 1):
            parts.append((_box(sx * xp - 0.015, sx * xp + 0.015, sy * yp - 0.015, sy * yp + 0.015, 0.0, zb), ob.color))
    parts.append((_box(-xp, xp, -yp, yp, 0.14, 0.17), ob.color))  # the lower tray
    return parts


def _kerb_stone(ob: Obstacle) -> list[tuple[np.ndarray, tuple]]:
    L, W, H = ob.length, ob.width, ob.height
    c = min(0.03, W / 4)  # a chamfered top edge
    return [(np.vstack([_box(-L / 2, L / 2, -W / 2, W / 2, 0.0, H - c), _box(-L / 2 + c, L / 2 - c, -W / 2 + c,
                                                                             W / 2 - c, H, H)]), ob.color)]


_BUILDERS = {"cone": _cone, "bollard": _bollard, "trolley": _trolley, "kerb_stone": _kerb_stone}


def clutter_soup(ob: Obstacle) -> tuple[TriSoup, np.ndarray]:
    """The clutter object ``ob`` (kind ``clutter``, ``ob.model`` its kind) in ``map`` and the (N, 3) points
    (``map``) of its parts, whose projection along the sun is its shadow."""
    parts = _BUILDERS[ob.model](ob)
    c, s = math.cos(ob.yaw), math.sin(ob.yaw)
    R = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    t = np.array([ob.x, ob.y, 0.0])
    soups = [TriSoup.make(_convex(p) @ R.T + t, col, CURB_WALL) for p, col in parts]
    pts = np.vstack([p for p, _ in parts]) @ R.T + t
    return TriSoup.concat(soups), pts
