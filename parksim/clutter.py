"""Clutter: traffic cones, bollards, shopping trolleys and loose kerb stones standing beside the slots.

Clutter is part of a look (:class:`parksim.visual.VisualConfig` ``clutter``: how many objects a scene
tries to place; 0 under ``plain`` and the held-out looks, 3 - 10 under ``varied``), but unlike the rest
of a look it is geometry: every object is a static :class:`parksim.lot.Obstacle` of kind ``clutter``
(its ``model`` the object's kind) in the scene's obstacles, so the contacts, the planner's scenario,
the BEV (class ``none``), the scene mesh and its export all carry it.

Where an object may stand (:func:`place_clutter`): on a stall line (a side of a slot that runs from
its mouth to its back: the line between two neighbouring slots, or the end of a row; half of the
draws from the lines within :data:`NEAR_RADIUS` (12 m) of the target slot, where the cameras see
them, the others from anywhere in the lot), either near
the mouth (the object's nearest part 0.5 - 1.0 m behind the mouth line, so at the aisle's edge but
out of it) or near the back (0.1 - 0.5 m in front of the back line), within 8 cm of the line. An
object is kept only if it lies

* at least :data:`TARGET_CLEARANCE` (1.0 m) from the target slot's painted outline (never inside it
  and never on its stall lines, so the slot's mouth is as open as without clutter);
* at least :data:`AISLE_CLEARANCE` (0.3 m) outside the access aisle, which holds every valid spawn
  footprint of the task's grid and the lane the expert drives along;
* at least :data:`CAR_CLEARANCE` (0.1 m) from every parked car, :data:`STATIC_CLEARANCE` (0.05 m)
  from every curb, wall and pillar and :data:`CLUTTER_SPACING` (0.3 m) from the other clutter;
* inside the lot's walls.

An object that fails is drawn again (another kind, site and size), at most :data:`MAX_TRIES` times
per object, so a crowded lot (narrow gaps between its parked cars) may hold fewer than ``clutter``.

==========  =====  =========================  ===========  =============  ================
kind        share  footprint [m]              height [m]   where          yaw off the line
==========  =====  =========================  ===========  =============  ================
cone        40 %   0.30 - 0.40 square         0.45 - 0.75  mouth or back  +-45 deg
bollard     25 %   0.14 - 0.22 square         0.80 - 1.10  mouth or back  0
trolley     15 %   0.85 - 1.00 x 0.52 - 0.60  0.95 - 1.05  mouth or back  +-20 deg
kerb_stone  20 %   0.80 - 1.00 x 0.15 - 0.25  0.12 - 0.20  back           +-6 deg
==========  =====  =========================  ===========  =============  ================

Every choice comes from a generator seeded by ``(look seed, CLUTTER_STREAM)``, so the clutter of a
task is the same for every spawn cell of its slot and seed, and the streams that park the cars or
jitter the spawn are untouched.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import shapely

from parksim.geometry import box_corners
from parksim.lot import Lot, Obstacle, Slot
from parksim.visual import VisualConfig

CLUTTER_STREAM = 0x434C5554  # the clutter generator's stream key ("CLUT")
TARGET_CLEARANCE = 1.0  # m from the target slot's painted outline
AISLE_CLEARANCE = 0.3  # m outside the access aisle
CAR_CLEARANCE = 0.1  # m from a parked car
STATIC_CLEARANCE = 0.05  # m from a curb, wall or pillar
CLUTTER_SPACING = 0.3  # m between two clutter objects
MAX_TRIES = 20  # draws per object before it is given up
MOUTH_INSET = (0.5, 1.0)  # m from the mouth line to the object's nearest part
BACK_INSET = (0.1, 0.5)  # m from the back line to the object's nearest part
LINE_OFFSET = 0.08  # m: the object's centre lies within this of its stall line
NEAR_RADIUS = 12.0  # m: the stall lines (by their middle) near the target slot's centre
NEAR_SHARE = 0.5  # of the draws from the lines near the target slot


@dataclass(frozen=True)
class ClutterKind:
    """One kind of clutter: its draw ``share``, sizes (``length`` along its yaw, ``width`` across, both
    ranges [m]; ``square``: width = length), ``height`` range [m], the stall-line ``ends`` it stands at,
    the largest yaw off the line ``yaw_jitter`` [rad] and its ``colors`` (linear RGB, one drawn)."""

    name: str
    share: float
    length: tuple[float, float]
    width: tuple[float, float]
    height: tuple[float, float]
    ends: tuple[str, ...]
    yaw_jitter: float
    colors: tuple[tuple[float, float, float], ...]
    square: bool = False


KINDS: tuple[ClutterKind, ...] = (
    ClutterKind("cone", 0.40, (0.30, 0.40), (0.30, 0.40), (0.45, 0.75), ("mouth", "back"), math.pi / 4,
                ((0.80, 0.12, 0.01), (0.85, 0.25, 0.01)), square=True),
    ClutterKind("bollard", 0.25, (0.14, 0.22), (0.14, 0.22), (0.80, 1.10), ("mouth", "back"), 0.0,
                ((0.70, 0.45, 0.02), (0.10, 0.10, 0.11), (0.35, 0.36, 0.37)), square=True),
    ClutterKind("trolley", 0.15, (0.85, 1.00), (0.52, 0.60), (0.95, 1.05), ("mouth", "back"), math.radians(20.0),
                ((0.45, 0.46, 0.48), (0.30, 0.03, 0.03), (0.04, 0.12, 0.35))),
    ClutterKind("kerb_stone", 0.20, (0.80, 1.00), (0.15, 0.25), (0.12, 0.20), ("back",), math.radians(6.0),
                ((0.42, 0.41, 0.38), (0.30, 0.30, 0.29))),
)
KIND_NAMES = tuple(k.name for k in KINDS)
_SHARES = np.array([k.share for k in KINDS])


def stall_lines(slot: Slot, corners: np.ndarray | None = None) -> list[tuple[np.ndarray, np.ndarray]]:
    """The two sides of ``slot``'s painted outline (``corners``, default :meth:`Slot.corners`) that run from
    its mouth to its back, each as ``(mouth end, back end)`` (2,) points in ``map`` (bays: the sides between
    neighbours; parallel slots: the short ends)."""
    c = slot.corners() if corners is None else corners
    a = slot.yaw + slot.mouth
    proj = c @ np.array([math.cos(a), math.sin(a)])
    mouth = set(np.argsort(proj)[2:].tolist())  # the two corners furthest towards the mouth
    out = []
    for i in range(4):
        j = (i + 1) % 4
        if (i in mouth) != (j in mouth):
            m, b = (i, j) if i in mouth else (j, i)
            out.append((c[m].copy(), c[b].copy()))
    return out


def _box_corners(obs: tuple[Obstacle, ...]) -> np.ndarray:
    """(N, 4, 2) :meth:`Obstacle.corners` of ``obs`` in one call."""
    if not obs:
        return np.zeros((0, 4, 2))
    a = np.array([(o.x, o.y, o.yaw, o.length, o.width) for o in obs], float)
    return box_corners(a[:, 0], a[:, 1], a[:, 2], a[:, 3], a[:, 4])


def _outlines(slots: tuple[Slot, ...]) -> list[np.ndarray]:
    """:meth:`Slot.corners` of every slot, the rectangles in one call."""
    rect = [s for s in slots if s.shear == 0.0]
    a = np.array([(s.x, s.y, s.yaw, s.depth, s.width) for s in rect], float).reshape(-1, 5)
    it = iter(box_corners(a[:, 0], a[:, 1], a[:, 2], a[:, 3], a[:, 4]))
    return [next(it) if s.shear == 0.0 else s.corners() for s in slots]


def _draw(rng: np.random.Generator, lines: list, near: list, k: int) -> Obstacle:
    """One candidate object (number ``k``): a kind, a stall line (from ``near`` with probability
    :data:`NEAR_SHARE`, else from ``lines``) and an end of it, a size and a pose."""
    kind = KINDS[int(rng.choice(len(KINDS), p=_SHARES / _SHARES.sum()))]
    pool = near if near and rng.random() < NEAR_SHARE else lines
    mouth, back = pool[int(rng.integers(len(pool)))]
    end = kind.ends[int(rng.integers(len(kind.ends)))]
    length = float(rng.uniform(*kind.length))
    width = length if kind.square else float(rng.uniform(*kind.width))
    height = float(rng.uniform(*kind.height))
    color = kind.colors[int(rng.integers(len(kind.colors)))]
    along = back - mouth
    line_len = float(np.hypot(*along))
    u = along / line_len  # mouth -> back
    off = float(rng.uniform(-kind.yaw_jitter, kind.yaw_jitter)) if kind.yaw_jitter > 0 else 0.0
    yaw = math.atan2(u[1], u[0]) + off
    reach = abs(length / 2 * math.cos(off)) + abs(width / 2 * math.sin(off))  # half extent along the line
    lo, hi = MOUTH_INSET if end == "mouth" else BACK_INSET
    inset = reach + float(rng.uniform(lo, hi))
    lateral = float(rng.uniform(-LINE_OFFSET, LINE_OFFSET))
    d = inset if end == "mouth" else line_len - inset
    x, y = mouth + u * d + np.array([-u[1], u[0]]) * lateral
    yaw = math.atan2(math.sin(yaw), math.cos(yaw))
    return Obstacle(f"{kind.name}_{k}", "clutter", float(x), float(y), yaw, length, width, height, kind.name, color)


def place_clutter(lot: Lot, target: Slot, cars: tuple[Obstacle, ...], look: VisualConfig) -> tuple[Obstacle, ...]:
    """The clutter of the scene with target slot ``target``, parked ``cars`` and look ``look``: up to
    ``look.clutter`` objects (kind ``clutter``), placed by the rules of the module docstring; ``()``
    when ``look.clutter`` is 0 (``plain``)."""
    if look.clutter <= 0:
        return ()
    rng = np.random.default_rng([look.seed, CLUTTER_STREAM])
    lines = [ln for s, c in zip(lot.slots, _outlines(lot.slots)) for ln in stall_lines(s, c)]
    near = [ln for ln in lines if math.hypot(*((ln[0] + ln[1]) / 2 - (target.x, target.y))) <= NEAR_RADIUS]
    target_poly = shapely.polygons(target.corners())
    x0, y0, x1, y1 = lot.aisle
    aisle = shapely.box(x0, y0, x1, y1)
    bx0, by0, bx1, by1 = lot.bounds
    inside = shapely.box(bx0, by0, bx1, by1)
    car_polys, static_polys = shapely.polygons(_box_corners(cars)), shapely.polygons(_box_corners(lot.static))
    placed: list[Obstacle] = []
    polys: list = []
    for _ in range(look.clutter):
        for _try in range(MAX_TRIES):
            ob = _draw(rng, lines, near, len(placed))
            poly = shapely.polygons(ob.corners())
            if (shapely.distance(poly, target_poly) < TARGET_CLEARANCE or shapely.distance(poly, aisle) < AISLE_CLEARANCE
                    or not shapely.contains(inside, poly)
                    or (len(car_polys) and shapely.distance(car_polys, poly).min() < CAR_CLEARANCE)
                    or (len(static_polys) and shapely.distance(static_polys, poly).min() < STATIC_CLEARANCE)
                    or (polys and shapely.distance(np.array(polys), poly).min() < CLUTTER_SPACING)):
                continue
            placed.append(ob)
            polys.append(poly)
            break
    return tuple(placed)

