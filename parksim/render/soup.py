"""Triangle soups and their baked lighting: the per-pixel semantic classes, the palette, the sun-and-sky
:class:`Light`, :class:`TriSoup` and :func:`shade`.

Colours (``albedo``) are linear RGB in [0, 1]; :func:`shade` turns them into sRGB bytes with the
semantic class in the alpha byte. :mod:`parksim.render.scene_mesh` builds a scene's soups from
these, :mod:`parksim.render.ground` the ground's.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import trimesh

# per-pixel semantic classes (the alpha byte of the colour attachment)
SKY, GROUND, LINE, CAR, CURB_WALL, TARGET_SLOT, EGO = range(7)
CLASS_NAMES = ("sky", "ground", "line", "car", "curb_wall", "target_slot", "ego")

# the palette: albedos (linear RGB) and the sky's gradient (sRGB)
ASPHALT = (0.16, 0.16, 0.165)
PAINT = (0.80, 0.80, 0.78)
GLASS = (0.025, 0.03, 0.04)
TYRE = (0.03, 0.03, 0.03)
HUB = (0.35, 0.35, 0.36)
TRIM = (0.04, 0.04, 0.045)
HEADLIGHT = (0.95, 0.93, 0.85)
TAILLIGHT = (0.70, 0.02, 0.02)
PLATE = (0.85, 0.85, 0.80)
EGO_COLOR = (0.50, 0.03, 0.03)
SKY_HORIZON = (0.80, 0.87, 0.95)  # sRGB
SKY_ZENITH = (0.27, 0.50, 0.85)  # sRGB


@dataclass(frozen=True)
class Light:
    """Sunny midday: a sun (``direction`` points towards it, in ``map``) and a hemispherical
    sky/ground ambient, as linear irradiance factors, each with a linear RGB colour (white: the
    plain look, which shades with scalars); the sky dome's sRGB gradient from the horizon to the
    zenith."""

    elevation: float = math.radians(58.0)
    azimuth: float = math.radians(-100.0)  # from map +x (east), counter-clockwise; -90 deg = south
    sun: float = 0.85
    sky: float = 0.45
    ground: float = 0.18
    sun_color: tuple[float, float, float] = (1.0, 1.0, 1.0)
    sky_color: tuple[float, float, float] = (1.0, 1.0, 1.0)
    sky_horizon: tuple[float, float, float] = SKY_HORIZON
    sky_zenith: tuple[float, float, float] = SKY_ZENITH

    def __post_init__(self) -> None:
        if not 0.0 < self.elevation <= math.pi / 2:
            raise ValueError("the sun's elevation must be in (0, 90 deg]")
        if min(self.sun, self.sky, self.ground) < 0:
            raise ValueError("light intensities must be non-negative")

    @property
    def white(self) -> bool:
        return self.sun_color == (1.0, 1.0, 1.0) and self.sky_color == (1.0, 1.0, 1.0)

    @property
    def bounce_color(self) -> np.ndarray:
        """Colour of the light bounced up from the ground: the mean of the sun's and the sky's."""
        return (np.asarray(self.sun_color) + np.asarray(self.sky_color)) / 2

    @property
    def direction(self) -> np.ndarray:
        ce = math.cos(self.elevation)
        return np.array([ce * math.cos(self.azimuth), ce * math.sin(self.azimuth), math.sin(self.elevation)])

    @property
    def shadow_ratio(self):
        """Linear irradiance of flat ground in shadow (sky only) over that in full light: a float
        under white light, else (3,) per channel."""
        if self.white:
            return self.sky / (self.sky + self.sun * math.sin(self.elevation))
        sky = self.sky * np.asarray(self.sky_color)
        return sky / (sky + self.sun * math.sin(self.elevation) * np.asarray(self.sun_color))

    @property
    def shadow(self) -> tuple[float, float, float]:
        """The same ratio as factors on sRGB values (for multiplying a rendered image)."""
        return tuple(float(v) for v in np.broadcast_to(linear_to_srgb(self.shadow_ratio), 3))


@dataclass(frozen=True)
class TriSoup:
    """``triangles`` (M, 3, 3) float32 vertices; ``albedo`` (M, 3, 3) linear RGB per corner;
    ``cls`` (M,) uint8 semantic class; ``emissive`` (M,) bool (unlit: albedo is shown as is)."""

    triangles: np.ndarray
    albedo: np.ndarray
    cls: np.ndarray
    emissive: np.ndarray

    @staticmethod
    def empty() -> TriSoup:
        return TriSoup(np.zeros((0, 3, 3), np.float32), np.zeros((0, 3, 3), np.float32),
                       np.zeros(0, np.uint8), np.zeros(0, bool))

    @staticmethod
    def make(triangles, albedo, cls: int, emissive: bool = False) -> TriSoup:
        """``albedo``: one (3,) colour, (M, 3) per face or (M, 3, 3) per corner."""
        tri = np.asarray(triangles, np.float32).reshape(-1, 3, 3)
        m = len(tri)
        a = np.asarray(albedo, np.float32)
        a = np.broadcast_to(a.reshape((1, 1, 3)) if a.ndim == 1 else (a[:, None, :] if a.ndim == 2 else a), (m, 3, 3))
        return TriSoup(tri, a.copy(), np.full(m, cls, np.uint8), np.full(m, emissive, bool))

    @staticmethod
    def concat(parts) -> TriSoup:
        parts = [p for p in parts if len(p)]
        if not parts:
            return TriSoup.empty()
        return TriSoup(*(np.concatenate([getattr(p, f) for p in parts]) for f in ("triangles", "albedo", "cls", "emissive")))

    def __len__(self) -> int:
        return len(self.triangles)

    def transformed(self, T: np.ndarray) -> TriSoup:
        """Vertices moved by the (4, 4) rigid transform ``T``."""
        tri = self.triangles.reshape(-1, 3) @ T[:3, :3].T.astype(np.float32) + T[:3, 3].astype(np.float32)
        return TriSoup(tri.reshape(-1, 3, 3).astype(np.float32), self.albedo, self.cls, self.emissive)

    @property
    def normals(self) -> np.ndarray:
        """(M, 3) unit face normals (right-hand rule on the winding)."""
        t = self.triangles.astype(np.float64)
        n = np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0])
        return n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)

    def to_trimesh(self) -> trimesh.Trimesh:
        """Unlit mesh with sRGB face colours (for export and inspection)."""
        v = self.triangles.reshape(-1, 3).astype(np.float64)
        f = np.arange(len(v)).reshape(-1, 3)
        rgb = (linear_to_srgb(self.albedo.mean(axis=1)) * 255 + 0.5).astype(np.uint8)
        colors = np.concatenate([rgb, np.full((len(f), 1), 255, np.uint8)], axis=1)
        return trimesh.Trimesh(v, f, face_colors=colors, process=False)


def linear_to_srgb(c):
    c = np.clip(np.asarray(c, dtype=np.float64), 0.0, 1.0)
    return np.where(c <= 0.0031308, 12.92 * c, 1.055 * np.power(c, 1 / 2.4) - 0.055)


def shade(soup: TriSoup, light: Light, sun_dir: np.ndarray | None = None) -> np.ndarray:
    """Bake lighting: (M, 3, 4) uint8, sRGB colour and the class in alpha. ``sun_dir`` (3,) is the
    direction towards the sun in the soup's frame (default ``light.direction``, i.e. ``map``)."""
    sun = light.direction if sun_dir is None else np.asarray(sun_dir, dtype=float)
    n = soup.normals
    if light.white:
        amb = light.sky * (0.5 + 0.5 * n[:, 2]) + light.ground * (0.5 - 0.5 * n[:, 2])
        k = amb + light.sun * np.maximum(n @ sun, 0.0)
        k = np.where(soup.emissive, 1.0, k)[:, None, None]
    else:
        k = (np.outer(light.sky * (0.5 + 0.5 * n[:, 2]), light.sky_color)
             + np.outer(light.ground * (0.5 - 0.5 * n[:, 2]), light.bounce_color)
             + np.outer(light.sun * np.maximum(n @ sun, 0.0), light.sun_color))
        k = np.where(soup.emissive[:, None], 1.0, k)[:, None, :]
    rgb = (linear_to_srgb(soup.albedo * k) * 255 + 0.5).astype(np.uint8)
    out = np.empty((len(soup), 3, 4), np.uint8)
    out[..., :3] = rgb
    out[..., 3] = soup.cls[:, None]
    return out


def srgb_to_linear(c):
    c = np.asarray(c, dtype=np.float64)
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)
