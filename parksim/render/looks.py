"""What a :class:`parksim.visual.VisualConfig` makes of a scene's mesh: its :class:`Light`, the parked
cars' body styles and paint, and :class:`GroundDetail`, the textures of the asphalt (grain, tone,
repair patches, oil stains, wet areas, worn paint) that the renderer multiplies onto the ground.

Plain numpy and OpenCV; every random choice comes from a generator seeded by the look's ``seed``
(one stream per part, so a part's draws never shift another's). Nothing here changes the geometry
that depth and semantics report, except the cars' body profiles (inside their boxes), which the
mesh and its export both carry.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import cv2
import numpy as np

from parksim.render.soup import Light, TriSoup, linear_to_srgb
from parksim.visual import CAR_PAINTS, NEUTRAL_K, VisualConfig

# a catalogue model -> the body styles (parksim.render.scene_mesh.CAR_SHAPES) it may be drawn as
BODY_STYLES = {"sedan": ("sedan", "hatchback"), "compact": ("compact", "hatchback"), "hatchback": ("hatchback", "compact")}
LOT_TEXEL = 0.05  # m per texel of the lot texture (coarser for lots over 100 m)
MAX_LOT_TEXELS = 2048
_STREAMS = {"cars": 1, "ground": 2}


def _rng(look: VisualConfig, part: str) -> np.random.Generator:
    return np.random.default_rng([look.seed, _STREAMS[part]])


def kelvin_rgb(kelvin: float) -> tuple[float, float, float]:
    """Linear RGB of a black body at ``kelvin`` relative to :data:`NEUTRAL_K` (which is exactly
    white); Tanner Helland's fit of the CIE data, 1000-40000 K."""
    def srgb(t: float) -> np.ndarray:
        t = t / 100.0
        r = 255.0 if t <= 66 else 329.698727446 * (t - 60) ** -0.1332047592
        g = 99.4708025861 * math.log(t) - 161.1195681661 if t <= 66 else 288.1221695283 * (t - 60) ** -0.0755148492
        b = 255.0 if t >= 66 else (0.0 if t <= 19 else 138.5177312231 * math.log(t - 10) - 305.0447927307)
        return np.clip(np.array([r, g, b]) / 255.0, 1e-3, 1.0) ** 2.2

    c, w = srgb(kelvin), srgb(NEUTRAL_K)
    rel = c / w
    return tuple(float(v) for v in rel / rel.max())


def look_light(look: VisualConfig) -> Light:
    """The :class:`Light` of ``look`` (the plain look gives ``Light()`` exactly)."""
    return Light(look.sun_elevation, look.sun_azimuth, look.sun_intensity, look.sky_intensity, look.ground_bounce,
                 kelvin_rgb(look.sun_temperature), kelvin_rgb(look.sky_temperature), look.sky_horizon, look.sky_zenith)


@dataclass(frozen=True)
class CarLook:
    """A parked car's body style (a CarShape, or None for its model's own), paint and finish."""

    shape: object
    color: tuple[float, float, float]
    metallic: bool


def car_looks(look: VisualConfig, cars, shapes: dict) -> list[CarLook]:
    """One :class:`CarLook` per parked car: under ``plain`` the cars' own; else a body style fitting
    the model (:data:`BODY_STYLES`) with its profile jittered by ``look.body_jitter``, a paint from
    :data:`parksim.visual.CAR_PAINTS` (``paints == "realistic"``) and metallic with probability
    ``look.metallic``. ``shapes``: the body styles by name (``CAR_SHAPES``)."""
    if look.is_plain:
        return [CarLook(None, ob.color, False) for ob in cars]
    rng = _rng(look, "cars")
    cols = np.array([c for c, _ in CAR_PAINTS])
    share = np.array([w for _, w in CAR_PAINTS])
    out = []
    for ob in cars:
        styles = BODY_STYLES.get(ob.model, (ob.model,))
        base = shapes.get(styles[int(rng.integers(len(styles)))], shapes.get(ob.model, shapes["sedan"]))
        j = look.body_jitter * rng.uniform(-1.0, 1.0, 5)
        b0, b1 = base.base[0] + j[1], base.base[1] + j[2]
        r0, r1 = max(b0 + 0.02, base.roof[0] + j[3]), min(b1 - 0.04, base.roof[1] + j[4])
        shape = dataclasses.replace(base, belt=base.belt * (1 + j[0]), base=(b0, b1), roof=(r0, max(r1, r0 + 0.1)))
        paint = tuple(float(v) for v in cols[rng.choice(len(cols), p=share / share.sum())]) if look.paints == "realistic" else ob.color
        tint = rng.uniform(0.9, 1.1)
        out.append(CarLook(shape, tuple(min(1.0, c * tint) for c in paint), bool(rng.random() < look.metallic)))
    return out


def paint_finish(soup: TriSoup, color, sun: np.ndarray, metallic: bool) -> TriSoup:
    """``soup`` (map frame) with its faces of paint ``color`` given a metallic finish: darker away
    from the light, a highlight where a face turns to the sun, a sheen on top (matte: unchanged)."""
    if not metallic:
        return soup
    paint = np.all(np.abs(soup.albedo - np.asarray(color, np.float32)) < 1e-6, axis=(1, 2))
    n = soup.normals[paint]
    f = 0.7 + 1.1 * np.maximum(n @ sun, 0.0) ** 6 + 0.25 * np.maximum(n[:, 2], 0.0) ** 4
    alb = soup.albedo.copy()
    alb[paint] = np.clip(alb[paint] * f[:, None, None] + 0.04 * (f[:, None, None] > 1.2), 0.0, 1.0)
    return TriSoup(soup.triangles, alb, soup.cls, soup.emissive)


@dataclass(frozen=True)
class GroundDetail:
    """Ground textures, as sRGB multipliers (uint8, 255 = unchanged): ``lot`` (H, W, 3) over the
    rectangle from ``origin`` (x, y) [m], ``texel`` [m] per texel, row 0 at ``origin``'s y (grain,
    tone, patches, stains, wet areas and worn paint)."""

    lot: np.ndarray
    origin: tuple[float, float]
    texel: float


def _smooth_noise(rng: np.random.Generator, shape: tuple[int, int], cells: float) -> np.ndarray:
    """(H, W) smooth noise in about [-1, 1] with features ``cells`` texels apart (a bicubic
    upsampling of a coarse random grid)."""
    h, w = shape
    g = rng.standard_normal((max(2, int(h / cells) + 3), max(2, int(w / cells) + 3))).astype(np.float32)
    up = cv2.resize(g, (int((g.shape[1] - 1) * cells), int((g.shape[0] - 1) * cells)), interpolation=cv2.INTER_CUBIC)
    return np.clip(up[:h, :w] / 1.5, -1.0, 1.0)


def ground_detail(look: VisualConfig, extent, line_polygons, slot_centres, paint, asphalt) -> GroundDetail | None:
    """The :class:`GroundDetail` of ``look`` over ``extent`` (x0, y0, x1, y1) [m], with worn paint on
    ``line_polygons`` (shapely) and oil stains near ``slot_centres`` (K, 2); None without any."""
    if not look.has_ground_detail:
        return None
    rng = _rng(look, "ground")
    x0, y0, x1, y1 = extent
    texel = max(LOT_TEXEL, max(x1 - x0, y1 - y0) / MAX_LOT_TEXELS)
    W, H = math.ceil((x1 - x0) / texel), math.ceil((y1 - y0) / texel)
    f = np.ones((H, W, 3), np.float32)
    px = 1.0 / texel  # texels per metre
    f *= (1.0 + 0.25 * look.grain * _smooth_noise(rng, (H, W), 4.0 * px))[..., None]  # broad tone
    f *= (1.0 + 0.15 * look.grain * _smooth_noise(rng, (H, W), 0.7 * px))[..., None]
    fine = rng.random((H, W), dtype=np.float32)
    f *= (1.0 - look.grain * (0.6 * fine + 0.4 * cv2.GaussianBlur(fine, (0, 0), 1.5) * 2 - 0.4))[..., None]  # grain
    area = (x1 - x0) * (y1 - y0)
    for _ in range(rng.poisson(look.patches * area / 100.0)):  # repair patches: darker, smoother rectangles
        c = rng.uniform((0, 0), (W, H))
        size = rng.uniform(1.0, 4.0, 2) * px
        box = cv2.boxPoints(((float(c[0]), float(c[1])), (float(size[0]), float(size[1])), float(rng.uniform(-8, 8))))
        k = rng.uniform(0.78, 0.93)
        cv2.fillPoly(f, [np.round(box).astype(np.int32)], (k, k * rng.uniform(0.98, 1.02), k * rng.uniform(0.98, 1.04)))
    if look.wet > 0:  # wet areas: the darkest parts of a broad noise field, soft edged
        n = _smooth_noise(rng, (H, W), 6.0 * px)
        t = np.quantile(n[:: 8, :: 8], 1.0 - look.wet)
        w = np.clip((n - t) / 0.15, 0.0, 1.0)
        f *= (1.0 - 0.38 * w)[..., None] * np.array([1.0, 1.0, 1.02], np.float32)
    stains = np.ones((H, W), np.float32)
    for cx, cy in np.asarray(slot_centres, float).reshape(-1, 2):
        for _ in range(rng.poisson(look.stains)):
            p = ((cx - x0 + rng.normal(0, 0.5)) * px, (cy - y0 + rng.normal(0, 0.5)) * px)
            ax = rng.uniform(0.15, 0.5, 2) * px
            cv2.ellipse(stains, (p, tuple(float(a) * 2 for a in ax), float(rng.uniform(0, 180))),
                        float(rng.uniform(0.45, 0.8)), -1)
    f *= cv2.GaussianBlur(stains, (0, 0), 0.06 * px)[..., None]
    if look.line_wear > 0 and line_polygons:
        f *= _wear(look, rng, (H, W), (x0, y0), texel, line_polygons, paint, asphalt)
    f[0, :] = f[-1, :] = f[:, 0] = f[:, -1] = 1.0  # clamped at the edge: unchanged outside
    lot = np.clip(f * 255.0 + 0.5, 0, 255).astype(np.uint8)
    return GroundDetail(lot, (float(x0), float(y0)), float(texel))


def _wear(look, rng, shape, origin, texel, line_polygons, paint, asphalt) -> np.ndarray:
    """(H, W, 3) multipliers that fade the paint towards the asphalt in blotches covering about
    ``look.line_wear`` of the lines (inside the lines' rasterised mask, one texel in from its edge)."""
    H, W = shape
    mask = np.zeros((H, W), np.uint8)
    polys = [np.round((np.asarray(p.exterior.coords) - origin) / texel).astype(np.int32) for p in line_polygons]
    cv2.fillPoly(mask, polys, 1)
    mask = cv2.erode(mask, np.ones((3, 3), np.uint8))
    n = _smooth_noise(rng, (H, W), 0.25 / texel) + 0.5 * _smooth_noise(rng, (H, W), 0.06 / texel)
    on = mask.astype(bool)
    if not on.any():
        return np.ones((H, W, 3), np.float32)
    t = np.quantile(n[on], 1.0 - look.line_wear)
    w = np.clip((n - t) / 0.2, 0.0, 1.0) * mask
    ratio = linear_to_srgb(0.9 * np.asarray(asphalt)) / linear_to_srgb(0.9 * np.asarray(paint))
    return (1.0 - w[..., None] * (1.0 - 0.9 * ratio.astype(np.float32))).astype(np.float32)
