"""How a scene looks: :class:`VisualConfig`, plain data with named looks, drawn per scene from its seed.

A look changes only what the cameras' RGB shows; the geometry that depth, semantics, the BEV, the
contacts and the planner read is the same under every look, except that parked cars may take
another body style of the same footprint box (the exported mesh carries it) and that a look with
``clutter`` (``varied``) adds cones, bollards, trolleys and kerb stones beside the slots, which are
obstacles everywhere: contacts, the planner's scenario, the BEV, the mesh (:mod:`parksim.clutter`).
Named looks
(``--visual NAME``, :data:`LOOKS`):

* ``plain``: the renderer's reference look (one midday sun, grey asphalt, white unworn lines,
  flat paint, no camera effects);
* ``varied``: a look drawn per scene from :data:`VARIED_RANGES` (below), one per task and stable
  over its frames;
* ``dusk`` and ``overcast``: fixed held-out looks that lie outside ``varied``'s ranges (a low warm
  sun; a dim sun under a bright grey sky), to measure transfer.

:data:`VARIED_RANGES`, each drawn uniformly unless noted (angles here in degrees, in the config in
radians; colour temperatures in kelvin, 6504 K being neutral white):

=====================  ===================  =========================================================
field                  range                what
=====================  ===================  =========================================================
sun_elevation          15 - 75 deg          height of the sun above the horizon
sun_azimuth            0 - 360 deg          direction of the sun (from map +x, counter-clockwise)
sun_intensity          0.55 - 1.0           direct sunlight (linear irradiance factor)
sun_temperature        4300 - 6504 K        sun colour (lower is warmer)
sky_intensity          0.30 - 0.60          sky (ambient) light from above
sky_temperature        6504 - 11000 K       sky light colour (higher is bluer)
ground_bounce          0.12 - 0.24          light bounced up from the ground
sky_haze               0.0 - 0.6            the sky dome from deep blue (0) to pale and hazy (1)
asphalt_tone           0.08 - 0.21          linear albedo of the asphalt (grey, +-0.01 warm or cool)
grain                  0.05 - 0.16          depth of the fine procedural asphalt grain
patches                0.0 - 1.2            repair patches per 100 m^2 (1 - 4 m rectangles)
stains                 0.0 - 3.0            oil stains per parking slot (0.3 - 1 m blots)
wet                    0.0 - 0.3            fraction of the ground in darker, wet-looking areas
line_color             white 70 %, yellow   painted lines, linear albedo 0.55 - 0.85
line_width_scale       0.85 - 1.25          painted width over the lot's line width
line_wear              0.0 - 0.5            fraction of the paint worn away (in blotches)
metallic               0.2 - 0.8            fraction of parked cars in metallic paint (else matte)
body_jitter            0.0 - 0.05           body-profile change per car (fraction of its size)
exposure               -0.5 - 0.5 EV        camera exposure
noise                  0.004 - 0.02         sensor noise (standard deviation, fraction of full scale)
blur                   0.0 - 0.7 px         optical blur (Gaussian sigma)
vignetting             0.05 - 0.35          darkening at the image corners
clutter                3 - 10 (integer)     objects tried beside the slots (:mod:`parksim.clutter`)
=====================  ===================  =========================================================

Parked cars under any look other than ``plain`` are painted from :data:`CAR_PAINTS` (the common
car colours with their market shares) and each may be drawn in another body style that fits its
catalogue model (sedan <-> hatchback, compact <-> hatchback). The look is drawn with its own
generator seeded by ``(scene seed, slot index, LOOK_STREAM)``, never the streams that park the cars
or jitter the spawn, and every detail of it (stains, paints, noise, where the clutter stands) from its
``seed`` field. ``clutter`` is drawn last (after ``seed``), so the other fields of a ``varied`` look are
those drawn before clutter existed; ``plain`` and the held-out looks have none, and :meth:`VisualConfig.to_dict`
leaves ``clutter`` out when it is 0 (as in the files written before it; :meth:`VisualConfig.from_dict`
reads such a dict as 0).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from parksim.errors import UserError

MAX_CLUTTER = 40  # the most clutter objects a look may ask for
NEUTRAL_K = 6504.0  # colour temperature [K] that is neutral white (D65)
LOOK_STREAM = 0x4C4F4F4B  # the look generator's stream key ("LOOK")
WHITE_LINE = (0.80, 0.80, 0.78)  # linear albedo of plain's paint
YELLOW_HUE = (1.0, 0.72, 0.08)  # yellow paint per unit of brightness

# common car colours (linear albedo) and their shares: white, black, grey, silver, blue, red, ...
CAR_PAINTS: tuple[tuple[tuple[float, float, float], float], ...] = (
    ((0.78, 0.78, 0.76), 0.25), ((0.015, 0.015, 0.017), 0.19), ((0.16, 0.165, 0.17), 0.17),
    ((0.42, 0.43, 0.45), 0.12), ((0.03, 0.07, 0.22), 0.09), ((0.45, 0.02, 0.02), 0.08),
    ((0.20, 0.13, 0.07), 0.03), ((0.05, 0.14, 0.07), 0.02), ((0.60, 0.45, 0.28), 0.02),
    ((0.75, 0.35, 0.02), 0.01), ((0.12, 0.30, 0.55), 0.02),
)


@dataclass(frozen=True)
class VisualConfig:
    """One look (SI units, radians; see the module docstring for ``varied``'s ranges). The defaults
    are ``plain``. ``seed`` draws the look's details (stains, paints, body styles, sensor noise)."""

    name: str = "plain"
    seed: int = 0
    sun_elevation: float = math.radians(58.0)
    sun_azimuth: float = math.radians(-100.0)
    sun_intensity: float = 0.85
    sun_temperature: float = NEUTRAL_K
    sky_intensity: float = 0.45
    sky_temperature: float = NEUTRAL_K
    ground_bounce: float = 0.18
    sky_horizon: tuple[float, float, float] = (0.80, 0.87, 0.95)  # sRGB
    sky_zenith: tuple[float, float, float] = (0.27, 0.50, 0.85)  # sRGB
    asphalt: tuple[float, float, float] = (0.16, 0.16, 0.165)  # linear albedo
    grain: float = 0.0
    patches: float = 0.0
    stains: float = 0.0
    wet: float = 0.0
    line_color: tuple[float, float, float] = WHITE_LINE
    line_width_scale: float = 1.0
    line_wear: float = 0.0
    paints: str = "classic"  # "classic" (the scene's own colours, flat) or "realistic" (CAR_PAINTS)
    metallic: float = 0.0
    body_jitter: float = 0.0
    exposure: float = 0.0  # EV
    noise: float = 0.0
    blur: float = 0.0  # px
    vignetting: float = 0.0
    clutter: int = 0  # objects tried beside the slots (parksim.clutter); left out of to_dict when 0

    FIELDS: ClassVar[tuple[str, ...]] = ()  # filled below the class

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if f.type.startswith("tuple"):
                v = tuple(float(x) for x in v)
                object.__setattr__(self, f.name, v)
                _need(len(v) == 3 and all(0.0 <= x <= 1.0 for x in v), f.name, v, "must be 3 numbers in [0, 1]")
            elif f.type == "float":
                _need(isinstance(v, (int, float)) and math.isfinite(v), f.name, v, "must be a finite number")
        _need(isinstance(self.name, str) and self.name != "", "name", self.name, "must be a non-empty string")
        _need(isinstance(self.seed, int) and self.seed >= 0, "seed", self.seed, "must be a non-negative integer")
        _need(0.0 < self.sun_elevation <= math.pi / 2, "sun_elevation", self.sun_elevation, "must be in (0, pi/2] rad")
        _need(1000.0 <= self.sun_temperature <= 40000.0, "sun_temperature", self.sun_temperature, "must be 1000-40000 K")
        _need(1000.0 <= self.sky_temperature <= 40000.0, "sky_temperature", self.sky_temperature, "must be 1000-40000 K")
        for name in ("sun_intensity", "sky_intensity", "ground_bounce", "patches", "stains", "noise", "blur"):
            _need(getattr(self, name) >= 0.0, name, getattr(self, name), "must be non-negative")
        for name in ("grain", "wet", "line_wear", "metallic", "vignetting"):
            _need(0.0 <= getattr(self, name) <= 1.0, name, getattr(self, name), "must be in [0, 1]")
        _need(0.5 <= self.line_width_scale <= 2.0, "line_width_scale", self.line_width_scale, "must be in [0.5, 2]")
        _need(0.0 <= self.body_jitter <= 0.1, "body_jitter", self.body_jitter, "must be in [0, 0.1]")
        _need(abs(self.exposure) <= 3.0, "exposure", self.exposure, "must be within +-3 EV")
        _need(self.blur <= 3.0, "blur", self.blur, "must be at most 3 px")
        _need(self.paints in ("classic", "realistic"), "paints", self.paints, "must be 'classic' or 'realistic'")
        _need(isinstance(self.clutter, int) and not isinstance(self.clutter, bool) and 0 <= self.clutter <= MAX_CLUTTER,
              "clutter", self.clutter, f"must be an integer in 0-{MAX_CLUTTER}")

    @property
    def is_plain(self) -> bool:
        """The reference look (any name): the renderer takes its plain, byte-for-byte path."""
        return dataclasses.replace(self, name="plain", seed=0) == PLAIN

    @property
    def has_ground_detail(self) -> bool:
        return self.grain > 0 or self.patches > 0 or self.stains > 0 or self.wet > 0 or self.line_wear > 0

    @property
    def has_camera_effects(self) -> bool:
        return self.exposure != 0 or self.noise > 0 or self.blur > 0 or self.vignetting > 0

    def to_dict(self) -> dict[str, Any]:
        """Plain dict (JSON-serialisable) of every field, without ``clutter`` when it is 0 (the dicts of
        the looks without clutter stay those written before the field existed)."""
        out = {f.name: list(v) if isinstance(v := getattr(self, f.name), tuple) else v for f in dataclasses.fields(self)}
        if self.clutter == 0:
            del out["clutter"]
        return out

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> VisualConfig:
        """Rebuild from :meth:`to_dict`; an unknown field or a bad value is a :class:`UserError` naming it."""
        unknown = sorted(set(d) - set(cls.FIELDS))
        if unknown:
            raise UserError(f"VisualConfig has no field {unknown[0]!r}; fields: {', '.join(cls.FIELDS)}")
        return cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in d.items()})


def _need(cond: bool, name: str, value, msg: str) -> None:
    if not cond:
        raise UserError(f"VisualConfig.{name} = {value!r}: {msg}")


VisualConfig.FIELDS = tuple(f.name for f in dataclasses.fields(VisualConfig))
PLAIN = VisualConfig()

# the held-out looks: each lies outside VARIED_RANGES in at least one field (tests/test_visual.py checks)
HELD_OUT: dict[str, VisualConfig] = {
    "dusk": VisualConfig(
        name="dusk", seed=1, sun_elevation=math.radians(6.0), sun_azimuth=math.radians(200.0), sun_intensity=0.45,
        sun_temperature=2600.0, sky_intensity=0.22, sky_temperature=5200.0, ground_bounce=0.08,
        sky_horizon=(0.95, 0.62, 0.40), sky_zenith=(0.20, 0.24, 0.45), asphalt=(0.13, 0.13, 0.135), grain=0.1,
        patches=0.4, stains=1.0, wet=0.05, line_wear=0.2, paints="realistic", metallic=0.5, body_jitter=0.03,
        exposure=0.4, noise=0.03, blur=0.5, vignetting=0.3),
    "overcast": VisualConfig(
        name="overcast", seed=2, sun_elevation=math.radians(50.0), sun_azimuth=math.radians(30.0), sun_intensity=0.06,
        sun_temperature=6504.0, sky_intensity=0.85, sky_temperature=7000.0, ground_bounce=0.2,
        sky_horizon=(0.80, 0.81, 0.82), sky_zenith=(0.62, 0.64, 0.67), asphalt=(0.12, 0.12, 0.12), grain=0.08,
        patches=0.5, stains=1.5, wet=0.45, line_color=(0.70, 0.70, 0.68), line_wear=0.3, paints="realistic",
        metallic=0.4, body_jitter=0.03, exposure=-0.2, noise=0.01, blur=0.3, vignetting=0.15),
}

_D = math.radians
# field -> (low, high) of the uniform draw of ``varied`` (line_color and the asphalt tint: see draw_varied)
VARIED_RANGES: dict[str, tuple[float, float]] = {
    "sun_elevation": (_D(15.0), _D(75.0)), "sun_azimuth": (0.0, 2 * math.pi), "sun_intensity": (0.55, 1.0),
    "sun_temperature": (4300.0, NEUTRAL_K), "sky_intensity": (0.30, 0.60), "sky_temperature": (NEUTRAL_K, 11000.0),
    "ground_bounce": (0.12, 0.24), "sky_haze": (0.0, 0.6), "asphalt_tone": (0.08, 0.21), "grain": (0.05, 0.16),
    "patches": (0.0, 1.2), "stains": (0.0, 3.0), "wet": (0.0, 0.3), "line_brightness": (0.55, 0.85),
    "line_width_scale": (0.85, 1.25), "line_wear": (0.0, 0.5), "metallic": (0.2, 0.8), "body_jitter": (0.0, 0.05),
    "exposure": (-0.5, 0.5), "noise": (0.004, 0.02), "blur": (0.0, 0.7), "vignetting": (0.05, 0.35),
}
YELLOW_SHARE = 0.3
CLUTTER_RANGE = (3, 10)  # varied's clutter objects, both ends included (drawn after every other field)
_CLEAR_SKY = ((0.80, 0.87, 0.95), (0.27, 0.50, 0.85))  # horizon, zenith (sRGB)
_HAZY_SKY = ((0.86, 0.88, 0.90), (0.60, 0.68, 0.78))


def _mix(a, b, t: float) -> tuple[float, float, float]:
    return tuple(float((1 - t) * x + t * y) for x, y in zip(a, b))


def draw_varied(rng: np.random.Generator) -> VisualConfig:
    """One look from :data:`VARIED_RANGES`, every choice from ``rng``."""
    u = {k: float(rng.uniform(lo, hi)) for k, (lo, hi) in VARIED_RANGES.items()}
    haze = u.pop("sky_haze")
    tone, tint = u.pop("asphalt_tone"), float(rng.uniform(-0.01, 0.01))
    bright = u.pop("line_brightness")
    yellow = rng.random() < YELLOW_SHARE
    line = tuple(bright * c for c in YELLOW_HUE) if yellow else (bright, bright, bright * 0.98)
    seed = int(rng.integers(2**31))
    clutter = int(rng.integers(CLUTTER_RANGE[0], CLUTTER_RANGE[1] + 1))
    return VisualConfig(name="varied", seed=seed, sky_horizon=_mix(_CLEAR_SKY[0], _HAZY_SKY[0], haze),
                        sky_zenith=_mix(_CLEAR_SKY[1], _HAZY_SKY[1], haze), asphalt=(tone + tint, tone, tone - tint),
                        line_color=line, paints="realistic", clutter=clutter, **u)


def in_varied_ranges(v: VisualConfig) -> bool:
    """Whether ``v`` is a look :func:`draw_varied` can draw (every range field within its range)."""
    r = VARIED_RANGES
    fields = [k for k in r if k in VisualConfig.FIELDS]
    tone = v.asphalt[1]
    return (all(r[k][0] <= getattr(v, k) <= r[k][1] for k in fields) and r["asphalt_tone"][0] <= tone <= r["asphalt_tone"][1]
            and abs(v.asphalt[0] - tone) <= 0.01 + 1e-12 and r["line_brightness"][0] - 1e-9 <= v.line_color[0]
            <= r["line_brightness"][1] + 1e-9 and CLUTTER_RANGE[0] <= v.clutter <= CLUTTER_RANGE[1])


LOOKS = ("plain", "varied", *HELD_OUT)


def check_look_name(name: str) -> str:
    """``name`` if it is one of :data:`LOOKS`, else a :class:`UserError` naming it."""
    if name not in LOOKS:
        raise UserError(f"unknown look {name!r} (--visual); choose one of {', '.join(LOOKS)}")
    return name


def scene_look(name: str, seed: int, slot_index: int) -> VisualConfig:
    """The look ``name`` of the scene with seed ``seed`` and target slot ``slot_index``: ``plain`` and
    the held-out looks are fixed; ``varied`` is drawn from its own generator (one look per task, the
    same for every spawn of its slot and seed)."""
    check_look_name(name)
    if name == "plain":
        return PLAIN
    if name in HELD_OUT:
        return HELD_OUT[name]
    return draw_varied(np.random.default_rng([int(seed), int(slot_index), LOOK_STREAM]))
