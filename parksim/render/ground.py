"""The ground plane: plain asphalt tiles plus flat decals for the painted lines, the target slot
and the static shadows; and :func:`background`, what a camera sees of the infinite flat ground and
the sky (the renderer copies that in instead of drawing the asphalt and a sky dome).

Decals are cut (shapely) into pieces that never overlap within a layer, so each layer is drawn
with one polygon offset and no blending: layer ``lines`` (lit and shadowed paint) lies over layer
``marks`` (the target slot, lit and shadowed, and shadowed asphalt), which lies over the asphalt.
The renderer draws the nearest layer first, so every ground pixel is shaded once. Pieces are
triangulated with a constrained Delaunay triangulation and grouped into square tiles (culling
chunks).
"""

from __future__ import annotations

import functools
import math

import numpy as np
import shapely
from shapely.geometry import Polygon, box
from shapely.ops import unary_union

from parksim.render.soup import (
    ASPHALT,
    GROUND,
    LINE,
    PAINT,
    SKY,
    SKY_HORIZON,
    SKY_ZENITH,
    TARGET_SLOT,
    TriSoup,
    shade,
)


def line_polygons(segments: np.ndarray, width: float) -> list[Polygon]:
    """Painted line rectangles (``width`` wide, ends extended by half a width) from (M, 2, 2)
    centrelines."""
    hw = width / 2
    out = []
    for a, b in np.asarray(segments, dtype=float):
        d = b - a
        u = d / max(np.linalg.norm(d), 1e-9)
        n = np.array([-u[1], u[0]]) * hw
        a2, b2 = a - u * hw, b + u * hw
        out.append(Polygon([a2 - n, b2 - n, b2 + n, a2 + n]))
    return out


def _triangles(geom) -> np.ndarray:
    """(K, 3, 3) counter-clockwise triangles on z = 0 covering a (multi)polygon."""
    if geom.is_empty:
        return np.zeros((0, 3, 3))
    tris = shapely.constrained_delaunay_triangles(geom)
    tri = np.array([np.asarray(t.exterior.coords)[:3] for t in tris.geoms], dtype=float).reshape(-1, 3, 2)
    e1, e2 = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
    cw = e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0] < 0
    tri[cw] = tri[cw][:, [0, 2, 1]]
    return np.concatenate([tri, np.zeros((*tri.shape[:2], 1))], axis=2)


def _by_tile(soup: TriSoup, origin: tuple[float, float], tile: float) -> list[TriSoup]:
    """Split ``soup`` into per-tile soups by triangle centroid."""
    if not len(soup):
        return []
    c = soup.triangles.mean(axis=1)
    key = np.floor((c[:, 0] - origin[0]) / tile).astype(np.int64) * 100003 + np.floor((c[:, 1] - origin[1]) / tile).astype(np.int64)
    out = []
    for k in np.unique(key):
        m = key == k
        out.append(TriSoup(soup.triangles[m], soup.albedo[m], soup.cls[m], soup.emissive[m]))
    return out


def ground_layers(extent: tuple[float, float, float, float], lines: list[Polygon], shadows: list[Polygon],
                  target: Polygon, shadow_ratio, tile: float = 16.0, paint=PAINT, asphalt=ASPHALT) -> dict[str, list[TriSoup]]:
    """The ground over ``extent`` (x0, y0, x1, y1) as three layers of per-tile soups on z = 0:
    ``"lines"`` (class LINE), ``"marks"`` (TARGET_SLOT inside ``target``, else shadowed GROUND) and
    ``"asphalt"`` (GROUND, two triangles per tile). Shadowed pieces have their albedo scaled by
    ``shadow_ratio`` (sky-only over full irradiance of flat ground), so that baked lighting gives
    them sky light only (``shadow_ratio`` a float or (3,) per channel); ``paint`` and ``asphalt`` are the
    linear albedos of the lines and the ground."""
    x0, y0, x1, y1 = extent
    ground = box(x0, y0, x1, y1)
    L = unary_union(lines) if lines else Polygon()
    S = unary_union(shadows).intersection(ground) if shadows else Polygon()
    pieces = {
        "lines": [(L.difference(S), paint, 1.0, LINE), (L.intersection(S), paint, shadow_ratio, LINE)],
        "marks": [(target.difference(S), asphalt, 1.0, TARGET_SLOT), (target.intersection(S), asphalt, shadow_ratio, TARGET_SLOT),
                  (S.difference(target), asphalt, shadow_ratio, GROUND)],
    }
    out: dict[str, list[TriSoup]] = {}
    for layer, items in pieces.items():
        soups = [TriSoup.make(_triangles(g), np.asarray(a) * k, cls) for g, a, k, cls in items if not g.is_empty]
        out[layer] = _by_tile(TriSoup.concat(soups), (x0, y0), tile)
    nx, ny = max(1, math.ceil((x1 - x0) / tile)), max(1, math.ceil((y1 - y0) / tile))
    xs, ys = np.linspace(x0, x1, nx + 1), np.linspace(y0, y1, ny + 1)
    out["asphalt"] = [TriSoup.make(np.array([[(xs[i], ys[j], 0), (xs[i + 1], ys[j], 0), (xs[i + 1], ys[j + 1], 0)],
                                             [(xs[i], ys[j], 0), (xs[i + 1], ys[j + 1], 0), (xs[i], ys[j + 1], 0)]]),
                                   asphalt, GROUND) for i in range(nx) for j in range(ny)]
    return out


def sky_color(elevation: np.ndarray, horizon=SKY_HORIZON, zenith=SKY_ZENITH) -> np.ndarray:
    """(..., 3) sRGB in [0, 1] of the sky at ``elevation`` [rad]: ``horizon`` (default the clear sky's
    haze) to ``zenith`` (default its blue)."""
    t = np.clip(np.asarray(elevation) / (np.pi / 2), 0.0, 1.0)[..., None] ** 0.6
    return (1 - t) * np.asarray(horizon) + t * np.asarray(zenith)


def background(cam, light, asphalt=ASPHALT) -> tuple[np.ndarray, np.ndarray]:
    """What ``cam`` sees of the infinite flat ground (z = 0 of ``base_link``) and the sky at
    infinity: (H, W, 4) uint8 sRGB + class (GROUND or SKY) and (H, W) float32 optical z [m]
    (``inf`` for sky). It depends only on the camera's height, pitch and roll, which a car on flat
    ground never changes, so it is computed once per camera and light in a process (~20 ms each)
    and kept; the arrays are read-only. ``asphalt``: the ground's linear albedo; the sky is ``light``'s."""
    K, T = np.asarray(cam.K, float), np.asarray(cam.T_base_cam, float)
    return _background(int(cam.width), int(cam.height), K.tobytes(), T.tobytes(), light,
                       tuple(float(a) for a in asphalt))


@functools.lru_cache(maxsize=16)
def _background(W: int, H: int, K_bytes: bytes, T_bytes: bytes, light, asphalt) -> tuple[np.ndarray, np.ndarray]:
    out, z = _compute_background(W, H, np.frombuffer(K_bytes).reshape(3, 3), np.frombuffer(T_bytes).reshape(4, 4),
                                 light, asphalt)
    out.setflags(write=False)
    z.setflags(write=False)
    return out, z


def _compute_background(W: int, H: int, K: np.ndarray, T_base_cam: np.ndarray, light, asphalt) -> tuple[np.ndarray, np.ndarray]:
    u, v = np.meshgrid(np.arange(W, dtype=float), np.arange(H, dtype=float))
    rays = np.stack([u, v, np.ones_like(u)], -1) @ np.linalg.inv(K).T  # optical, z = 1
    R, h = T_base_cam[:3, :3], T_base_cam[2, 3]
    d = rays @ R.T  # base_link directions
    down = d[..., 2] < -1e-12
    z = np.full((H, W), np.inf, np.float32)
    z[down] = (h / -d[..., 2][down]).astype(np.float32)  # ray parameter = optical z (rays have z = 1)
    flat = TriSoup.make(np.array([[(0, 0, 0), (1, 0, 0), (0, 1, 0)]]), asphalt, GROUND)
    ground = shade(flat, light)[0, 0]
    elev = np.arctan2(d[..., 2], np.hypot(d[..., 0], d[..., 1]))
    sky = np.round(sky_color(elev, light.sky_horizon, light.sky_zenith) * 255).astype(np.uint8)
    out = np.empty((H, W, 4), np.uint8)
    out[..., :3] = np.where(down[..., None], ground[:3], sky)
    out[..., 3] = np.where(down, GROUND, SKY)
    return out, z
