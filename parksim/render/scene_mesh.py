"""The 3D scene of a task as triangle soups: ground, painted lines, curbs, walls, pillars, parked
cars, the look's clutter (:mod:`parksim.render.clutter_mesh`), sky and the ego's own body, lit by a
:class:`parksim.render.soup.Light`.

Everything here is plain numpy built from a :class:`parksim.tasks.Scene` (scipy supplies convex
hulls, shapely the ground's regions, trimesh the glTF export). Static parts are in ``map``; the ego is in ``base_link``. Triangles
wind counter-clockwise seen from outside. The soups, their classes, palette and lighting
(:func:`parksim.render.soup.shade`) live in :mod:`parksim.render.soup`, whose names are importable from here too.
"""

from __future__ import annotations

import functools
import hashlib
import math
import pickle
from collections import OrderedDict
from dataclasses import dataclass, field

import cv2
import numpy as np
import trimesh
from scipy.spatial import ConvexHull
from shapely.geometry import Polygon

from parksim.config import VehicleConfig
from parksim.lot import Obstacle
from parksim.render.clutter_mesh import clutter_soup
from parksim.render.ground import ground_layers, line_polygons
from parksim.render.looks import GroundDetail, car_looks, ground_detail, look_light, paint_finish
from parksim.render.soup import (  # noqa: F401 (re-exported: the soups' names stay importable from here)
    ASPHALT,
    CAR,
    CLASS_NAMES,
    CURB_WALL,
    EGO,
    EGO_COLOR,
    GLASS,
    GROUND,
    HEADLIGHT,
    HUB,
    LINE,
    PAINT,
    PLATE,
    SKY,
    SKY_HORIZON,
    SKY_ZENITH,
    TAILLIGHT,
    TARGET_SLOT,
    TRIM,
    TYRE,
    Light,
    TriSoup,
    linear_to_srgb,
    shade,
    srgb_to_linear,
)
from parksim.visual import PLAIN, VisualConfig

# draw phases of scene chunks (see :class:`Chunk`)
PHASE_SOLID, PHASE_LINES, PHASE_MARKS, PHASE_ASPHALT = range(4)

# ---------------------------------------------------------------- primitives


def _hull(points: np.ndarray, drop_bottom: bool = True) -> np.ndarray:
    """(M, 3, 3) triangles of the convex hull of ``points`` (outward winding), minus faces
    looking straight down (never seen from above the ground) when ``drop_bottom``. Cached: the
    cars of one catalogue model share their hulls."""
    p = np.ascontiguousarray(points, dtype=np.float64)
    return _hull_cached(p.tobytes(), len(p), drop_bottom)


@functools.lru_cache(maxsize=512)
def _hull_cached(key: bytes, n: int, drop_bottom: bool) -> np.ndarray:
    pts = np.frombuffer(key, dtype=np.float64).reshape(n, 3)
    h = ConvexHull(pts)
    tri = pts[h.simplices]
    outward = h.equations[:, :3]
    flip = np.einsum("ij,ij->i", np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), outward) < 0
    tri[flip] = tri[flip][:, ::-1]
    if drop_bottom:
        tri = tri[outward[:, 2] > -0.99]
    tri.setflags(write=False)
    return tri


def box_points(length: float, width: float, z0: float, z1: float) -> np.ndarray:
    """(8, 3) corners of an axis-aligned box centred on the z axis."""
    x, y = length / 2, width / 2
    return np.array([[sx * x, sy * y, z] for sx in (-1, 1) for sy in (-1, 1) for z in (z0, z1)])


def _pose_T(x: float, y: float, yaw: float, z: float = 0.0) -> np.ndarray:
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s, 0, x], [s, c, 0, y], [0, 0, 1, z], [0, 0, 0, 1.0]])


def _quad(p0, p1, p2, p3) -> np.ndarray:
    """Two triangles of the planar quad p0-p1-p2-p3 (counter-clockwise seen from its front)."""
    return np.array([[p0, p1, p2], [p0, p2, p3]], dtype=float)


def _polygon_fan(pts2: np.ndarray, z: float = 0.0) -> np.ndarray:
    """(K-2, 3, 3) fan of a convex counter-clockwise polygon (K, 2) on the plane ``z``."""
    p = np.column_stack([pts2, np.full(len(pts2), z)])
    return np.stack([np.repeat(p[:1], len(p) - 2, 0), p[1:-1], p[2:]], 1)


def shadow_polygon(points: np.ndarray, sun_dir: np.ndarray) -> np.ndarray:
    """(K, 2) counter-clockwise convex hull of ``points`` (N, 3) projected along ``sun_dir`` onto z = 0."""
    p = np.asarray(points, dtype=float)
    g = p[:, :2] - p[:, 2:3] * (np.asarray(sun_dir[:2]) / sun_dir[2])
    hull = cv2.convexHull(g.astype(np.float32), clockwise=False, returnPoints=True).reshape(-1, 2)
    # cv2's orientation flag is for image axes (y down): make it counter-clockwise for y up
    area = np.sum(hull[:, 0] * np.roll(hull[:, 1], -1) - np.roll(hull[:, 0], -1) * hull[:, 1])
    return hull[::-1].astype(float) if area < 0 else hull.astype(float)


# ---------------------------------------------------------------- cars

@dataclass(frozen=True)
class CarShape:
    """Side profile of a low-poly car as fractions: ``belt`` of the height (top of the lower
    body); cabin base and roof spans as fractions of the length measured from the rear."""

    belt: float
    base: tuple[float, float]
    roof: tuple[float, float]
    roof_inset: float = 0.17  # m each side


CAR_SHAPES = {
    "compact": CarShape(0.56, (0.07, 0.68), (0.12, 0.52)),
    "hatchback": CarShape(0.55, (0.06, 0.70), (0.11, 0.54)),
    "sedan": CarShape(0.58, (0.20, 0.72), (0.31, 0.58)),
    "suv": CarShape(0.56, (0.04, 0.76), (0.06, 0.62)),
    "van": CarShape(0.46, (0.02, 0.86), (0.03, 0.72), 0.12),
    "pickup": CarShape(0.56, (0.42, 0.76), (0.46, 0.68)),
    "model3": CarShape(0.60, (0.14, 0.72), (0.30, 0.56), 0.18),
}


def car_points(length: float, width: float, height: float, model: str,
               shape: CarShape | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Hull points (local frame: footprint centre on the ground, x forward) of the lower body and
    of the cabin: two (N, 3) arrays. ``shape`` overrides the model's profile."""
    sh = shape or CAR_SHAPES.get(model, CAR_SHAPES["sedan"])
    L, W, H = length, width, height
    z0, zb = 0.20, sh.belt * H
    hl, hc, tl, tc = min(0.30, 0.07 * L), 0.12, min(0.18, 0.04 * L), 0.10
    prof = [(-L / 2, z0), (L / 2, z0), (L / 2, zb - hc), (L / 2 - hl, zb), (-L / 2 + tl, zb), (-L / 2, zb - tc)]
    body = np.array([(x, s * W / 2, z) for x, z in prof for s in (-1, 1)])
    xb0, xb1 = (-L / 2 + f * L for f in sh.base)
    xr0, xr1 = (-L / 2 + f * L for f in sh.roof)
    wb, wr = W / 2 - 0.05, W / 2 - sh.roof_inset
    cabin = np.array([(x, s * w, z) for x, w, z in ((xb0, wb, zb), (xb1, wb, zb), (xr0, wr, H), (xr1, wr, H))
                      for s in (-1, 1)])
    return body, cabin


def car_soup(length: float, width: float, height: float, model: str, color, cls: int = CAR,
             wheelbase: float | None = None, rear_overhang: float | None = None, detail: bool = True,
             shape: CarShape | None = None) -> TriSoup:
    """A recognisable low-poly car in its local frame (footprint centre on the ground, x forward):
    lower body in ``color``, cabin with dark windows and a body-coloured roof, four tyre discs on
    the body sides and, with ``detail``, hubs, the tyres' front and back faces below the body,
    head- and tail-lights, a grille and a rear plate (``detail=False``: the distant stand-in).
    ``shape`` overrides the model's profile."""
    L, W = length, width
    body_pts, cabin_pts = car_points(length, width, height, model, shape)
    sh = shape or CAR_SHAPES.get(model, CAR_SHAPES["sedan"])
    zb = sh.belt * height
    parts = [TriSoup.make(_hull(body_pts), color, cls)]
    cab = _hull(cabin_pts)
    cn = np.cross(cab[:, 1] - cab[:, 0], cab[:, 2] - cab[:, 0])
    roof = cn[:, 2] / np.linalg.norm(cn, axis=1) > 0.85
    parts.append(TriSoup.make(cab, np.where(roof[:, None], np.asarray(color, float), np.asarray(GLASS)), cls))
    r = min(0.36, 0.24 * height)
    wb = wheelbase if wheelbase is not None else 0.60 * L
    ro = rear_overhang if rear_overhang is not None else (L - wb) / 2
    ang = np.arange(8) * (2 * math.pi / 8) + math.pi / 8  # octagon, flat bottom
    for xa in (-L / 2 + ro, -L / 2 + ro + wb):
        for side in (-1, 1):
            yo, yi = side * (W / 2 + 0.012), side * (W / 2 - 0.20)
            ring = np.array([(xa + r * math.cos(a), r + r * math.sin(a)) for a in ang])
            disc = [(x, yo, z) for x, z in ring]
            fan = [[disc[0], disc[k], disc[k + 1]] for k in range(1, 7)]
            hub = [(xa + 0.45 * r * math.cos(a), yo + side * 0.004, r + 0.45 * r * math.sin(a)) for a in ang[::2]]
            hubf = [[hub[0], hub[1], hub[2]], [hub[0], hub[2], hub[3]]]
            tread = []
            for k in (4, 6):  # the lower sides facing back and front (the bottom one faces the ground)
                (xa0, za0), (xa1, za1) = ring[k], ring[k + 1]
                tread += list(_quad((xa0, yo, za0), (xa0, yi, za0), (xa1, yi, za1), (xa1, yo, za1)))
            tri = [np.array(fan), np.array(hubf)]
            tread = np.array(tread)
            if side > 0:  # built facing -y (right side): flip the winding for the left side
                tri = [t[:, ::-1] for t in tri]
                tread = tread[:, ::-1]
            parts.append(TriSoup.make(tri[0], TYRE, cls))
            if detail:
                parts += [TriSoup.make(tri[1], HUB, cls), TriSoup.make(tread, TYRE, cls)]
    if not detail:
        return TriSoup.concat(parts)
    # lights, grille and plate: quads 1 cm proud of the front (+x) and rear (-x) faces
    xf, xr = L / 2 + 0.01, -L / 2 - 0.01
    zt_f, zt_r = zb - 0.12, zb - 0.10  # top of the vertical front / rear faces
    for side in (-1, 1):
        y0, y1 = sorted((side * (W / 2 - 0.40), side * (W / 2 - 0.08)))
        parts.append(TriSoup.make(_quad((xf, y0, zt_f - 0.15), (xf, y1, zt_f - 0.15), (xf, y1, zt_f - 0.03),
                                        (xf, y0, zt_f - 0.03)), HEADLIGHT, cls, True))
        parts.append(TriSoup.make(_quad((xr, y1, zt_r - 0.16), (xr, y0, zt_r - 0.16), (xr, y0, zt_r - 0.03),
                                        (xr, y1, zt_r - 0.03)), TAILLIGHT, cls, True))
    g = min(0.45, W / 2 - 0.45)
    parts.append(TriSoup.make(_quad((xf, -g, 0.32), (xf, g, 0.32), (xf, g, zt_f - 0.17), (xf, -g, zt_f - 0.17)), TRIM, cls))
    parts.append(TriSoup.make(_quad((xr, 0.26, 0.36), (xr, -0.26, 0.36), (xr, -0.26, 0.48), (xr, 0.26, 0.48)), PLATE, cls))
    return TriSoup.concat(parts)


def ego_soup(vehicle: VehicleConfig, color=EGO_COLOR) -> tuple[TriSoup, np.ndarray]:
    """The ego in ``base_link`` (rear axle on the ground) and its (N, 3) shadow hull points."""
    T = _pose_T(vehicle.center_offset, 0.0, 0.0)
    soup = car_soup(vehicle.length, vehicle.width, vehicle.height, vehicle.name if vehicle.name in CAR_SHAPES else "model3",
                    color, EGO, vehicle.wheelbase, vehicle.rear_overhang).transformed(T)
    body, cabin = car_points(vehicle.length, vehicle.width, vehicle.height, "model3")
    pts = np.vstack([body, cabin]) + np.array([vehicle.center_offset, 0.0, 0.0])
    return soup, pts


# ---------------------------------------------------------------- the scene


def box_soup(ob: Obstacle, cls: int) -> TriSoup:
    """An obstacle box (no bottom face) in ``map``."""
    tri = _hull(box_points(ob.length, ob.width, 0.0, ob.height))
    return TriSoup.make(tri, ob.color, cls).transformed(_pose_T(ob.x, ob.y, ob.yaw))


def sky_soup(center: tuple[float, float], radius: float = 500.0, segments: int = 24, light: Light | None = None) -> TriSoup:
    """An inward-facing dome from the horizon up with an sRGB gradient to the zenith (emissive),
    ``light``'s (default the clear sky's)."""
    horizon, zenith = (light.sky_horizon, light.sky_zenith) if light else (SKY_HORIZON, SKY_ZENITH)
    elev = np.radians([0.0, 6.0, 15.0, 30.0, 50.0, 72.0, 90.0])
    az = np.linspace(0, 2 * math.pi, segments + 1)

    def pt(e, a):
        return (center[0] + radius * math.cos(e) * math.cos(a), center[1] + radius * math.cos(e) * math.sin(a),
                radius * math.sin(e))

    def col(e):
        t = min(1.0, max(0.0, e / (math.pi / 2))) ** 0.6
        return srgb_to_linear((1 - t) * np.asarray(horizon) + t * np.asarray(zenith))

    tris, cols = [], []
    for i in range(len(elev) - 1):
        e0, e1 = elev[i], elev[i + 1]
        c0, c1 = col(e0), col(e1)
        for j in range(segments):
            a0, a1 = az[j], az[j + 1]
            p00, p01, p10, p11 = pt(e0, a0), pt(e0, a1), pt(e1, a0), pt(e1, a1)
            tris += [[p00, p10, p01], [p01, p10, p11]]  # counter-clockwise seen from inside
            cols += [[c0, c1, c0], [c0, c1, c1]]
    return TriSoup.make(np.array(tris), np.array(cols), SKY, True)


@dataclass(frozen=True)
class Chunk:
    """A run of ``SceneMesh.solids`` drawn or skipped as one: triangles ``[first, first + count)``,
    a coarser stand-in ``[lod_first, lod_first + lod_count)`` for far views (the same run when there
    is none), its box ``lo``/``hi`` (3,) in ``map``, and its draw ``phase``: :data:`PHASE_SOLID`,
    then the ground decals :data:`PHASE_LINES` and :data:`PHASE_MARKS` (pulled towards the camera
    by a polygon offset, the first the most), then :data:`PHASE_ASPHALT`. Drawing nearest first
    lets what stands on the ground hide it before it is shaded."""

    first: int
    count: int
    lod_first: int
    lod_count: int
    lo: np.ndarray
    hi: np.ndarray
    phase: int = 0


@dataclass(frozen=True)
class SceneMesh:
    """A renderable scene: ``solids`` (map) in ``chunks``, an emissive ``sky`` (map), the ``ego``
    (base_link) and ``ego_hull`` (N, 3) whose projection along the sun is the ego's shadow; the
    ``look`` it was built for, with the textures of its ground (``ground_detail`` over the ground
    rectangle ``ground_extent`` (x0, y0, x1, y1), None without any)."""

    solids: TriSoup
    chunks: tuple[Chunk, ...]
    sky: TriSoup = field(default_factory=TriSoup.empty)
    ego: TriSoup = field(default_factory=TriSoup.empty)
    ego_hull: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    light: Light = field(default_factory=Light)
    look: VisualConfig = PLAIN
    ground_detail: GroundDetail | None = None
    ground_extent: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)

    @staticmethod
    def from_parts(parts, **kw) -> SceneMesh:
        """Build from ``parts``: a list of ``(soup, lod_soup_or_None, phase)`` in map."""
        detail = [p[0] for p in parts]
        lods = [p[1] for p in parts if p[1] is not None and len(p[1])]
        n_detail = sum(len(d) for d in detail)
        chunks, first, lod_first = [], 0, n_detail
        for soup, lod, phase in parts:
            if not len(soup):
                continue
            v = soup.triangles.reshape(-1, 3)
            if lod is not None and len(lod):
                lf, lc = lod_first, len(lod)
                lod_first += len(lod)
            else:
                lf, lc = first, len(soup)
            chunks.append(Chunk(first, len(soup), lf, lc, v.min(0).astype(float), v.max(0).astype(float), phase))
            first += len(soup)
        return SceneMesh(TriSoup.concat(detail + lods), tuple(chunks), **kw)

    @property
    def n_triangles(self) -> int:
        """Triangles at full detail (solids without the far stand-ins, sky, ego)."""
        return sum(c.count for c in self.chunks) + len(self.sky) + len(self.ego)

    def to_trimesh_scene(self, ego_pose=None, sky: bool = False) -> trimesh.Scene:
        """A trimesh scene in ``map`` (z up) with unlit colours: one node per draw phase (solids,
        lines, marks, asphalt; the ground decals lifted 2 and 1 mm so that other viewers show them
        over the asphalt), the ego placed at the rear-axle pose ``ego_pose`` (x, y, yaw) when
        given, and the sky dome when ``sky``."""
        sc = trimesh.Scene()
        for phase, name in enumerate(("solids", "lines", "marks", "asphalt")):
            runs = [np.arange(c.first, c.first + c.count) for c in self.chunks if c.phase == phase]
            if not runs:
                continue
            idx = np.concatenate(runs)
            soup = TriSoup(*(getattr(self.solids, f)[idx] for f in ("triangles", "albedo", "cls", "emissive")))
            lift = {PHASE_LINES: 0.002, PHASE_MARKS: 0.001}.get(phase, 0.0)
            sc.add_geometry(soup.transformed(_pose_T(0.0, 0.0, 0.0, lift)).to_trimesh(), geom_name=name)
        if ego_pose is not None and len(self.ego):
            sc.add_geometry(self.ego.transformed(_pose_T(*ego_pose)).to_trimesh(), geom_name="ego")
        if sky and len(self.sky):
            sc.add_geometry(self.sky.to_trimesh(), geom_name="sky")
        return sc


def build_scene_mesh(scene, light: Light | None = None, ego_color=EGO_COLOR, ground_margin: float = 40.0) -> SceneMesh:
    """The :class:`SceneMesh` of a :class:`parksim.tasks.Scene` under its look (``scene.visual``):
    parked cars (with far stand-ins), curbs, walls, pillars, the clutter (``scene.clutter``), the ground
    (asphalt tiles; lines, target slot and static shadows as decals), sky, ego. ``light`` overrides the look's."""
    look = getattr(scene, "visual", PLAIN)
    light = light or (Light() if look.is_plain else look_light(look))
    lot = scene.lot
    sun = light.direction
    parts, shadows = [], []
    for ob, cl in zip(scene.static_cars, car_looks(look, scene.static_cars, CAR_SHAPES)):
        T = _pose_T(ob.x, ob.y, ob.yaw)
        full = car_soup(ob.length, ob.width, ob.height, ob.model, cl.color, shape=cl.shape).transformed(T)
        far = car_soup(ob.length, ob.width, ob.height, ob.model, cl.color, detail=False, shape=cl.shape).transformed(T)
        if cl.metallic:
            full, far = paint_finish(full, cl.color, sun, True), paint_finish(far, cl.color, sun, True)
        parts.append((full, far, PHASE_SOLID))
        b, c = car_points(ob.length, ob.width, ob.height, ob.model, cl.shape)
        shadows.append(Polygon(shadow_polygon(np.vstack([b, c]) @ T[:3, :3].T + T[:3, 3], sun)))
    for ob in lot.curbs + lot.walls + lot.pillars:
        parts.append((box_soup(ob, CURB_WALL), None, PHASE_SOLID))
        if ob.kind != "curb":
            T = _pose_T(ob.x, ob.y, ob.yaw)
            shadows.append(Polygon(shadow_polygon(box_points(ob.length, ob.width, 0.0, ob.height) @ T[:3, :3].T + T[:3, 3], sun)))
    for ob in getattr(scene, "clutter", ()):
        soup, pts = clutter_soup(ob)
        parts.append((soup, None, PHASE_SOLID))
        shadows.append(Polygon(shadow_polygon(pts, sun)))
    x0, y0, x1, y1 = lot.bounds
    m = ground_margin
    lines = line_polygons(lot.line_segments, lot.config.line_width * look.line_width_scale)
    layers = ground_layers((x0 - m, y0 - m, x1 + m, y1 + m), lines, shadows, Polygon(scene.slot.corners()),
                           light.shadow_ratio, paint=look.line_color, asphalt=look.asphalt)
    for name, phase in (("lines", PHASE_LINES), ("marks", PHASE_MARKS), ("asphalt", PHASE_ASPHALT)):
        parts += [(t, None, phase) for t in layers[name]]
    ego, hull = ego_soup(scene.config.vehicle, ego_color)
    detail = ground_detail(look, (x0 - 2, y0 - 2, x1 + 2, y1 + 2), lines, [(s.x, s.y) for s in lot.slots],
                           look.line_color, look.asphalt)
    return SceneMesh.from_parts(parts, sky=sky_soup(((x0 + x1) / 2, (y0 + y1) / 2), light=light), ego=ego,
                                ego_hull=hull, light=light, look=look, ground_detail=detail,
                                ground_extent=(x0 - m, y0 - m, x1 + m, y1 + m))


_MESH_CACHE: OrderedDict[bytes, SceneMesh] = OrderedDict()
MESH_CACHE_SIZE = 2  # scenes kept; a closed-loop worker drives the spawns of one slot one after another


def scene_mesh(scene) -> SceneMesh:
    """:func:`build_scene_mesh` of ``scene`` under its look, kept for the next scene with the same
    lot, parked cars, target slot, vehicle, look and clutter (every spawn of a task's slot and seed: the closed loop
    drives them one after another). The same object is returned for such a scene, so its arrays are
    read-only. Building one costs ~0.1 s, about 4 closed-loop ticks."""
    key = hashlib.sha1(pickle.dumps((scene.lot, scene.static_cars, scene.slot, scene.config.vehicle,
                                     getattr(scene, "visual", PLAIN), getattr(scene, "clutter", ())))).digest()
    mesh = _MESH_CACHE.get(key)
    if mesh is None:
        mesh = build_scene_mesh(scene)
        for soup in (mesh.solids, mesh.sky, mesh.ego):
            for a in (soup.triangles, soup.albedo, soup.cls, soup.emissive):
                a.setflags(write=False)
        mesh.ego_hull.setflags(write=False)
        _MESH_CACHE[key] = mesh
        while len(_MESH_CACHE) > MESH_CACHE_SIZE:
            _MESH_CACHE.popitem(last=False)
    _MESH_CACHE.move_to_end(key)
    return mesh
