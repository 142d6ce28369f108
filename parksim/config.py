"""Typed, frozen configurations with named presets.

Every config checks itself in ``__post_init__``, serialises to a plain dict (``to_dict``) that is
written into every episode file, and rebuilds from it (``from_dict``). Units are SI, angles radians.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any, ClassVar

from parksim.errors import LotError, UserError
from parksim.visual import check_look_name


def _check(cond: bool, msg: str) -> None:
    if not cond:
        raise ValueError(msg)


class _Serialisable:
    PRESETS: ClassVar[dict[str, dict[str, Any]]] = {}

    def to_dict(self) -> dict[str, Any]:
        """Plain nested dict (JSON-serialisable) of every field."""
        out: dict[str, Any] = {}
        for f in dataclasses.fields(self):  # type: ignore[arg-type]
            v = getattr(self, f.name)
            if isinstance(v, _Serialisable):
                v = v.to_dict()
            elif isinstance(v, tuple):
                v = [x.to_dict() if isinstance(x, _Serialisable) else (list(x) if isinstance(x, tuple) else x) for x in v]
            out[f.name] = v
        return out

    @classmethod
    def preset(cls, name: str):
        """Build the named preset (``cls.PRESETS``); an unknown name is a :class:`UserError`."""
        if name not in cls.PRESETS:
            raise UserError(f"unknown {cls.__name__} preset {name!r}; choose one of {sorted(cls.PRESETS)}")
        return cls(**cls.PRESETS[name])


@dataclass(frozen=True)
class VehicleConfig(_Serialisable):
    """The ego car: a rear-axle kinematic bicycle with a longitudinal powertrain model.

    Preset ``model3`` follows a Tesla Model 3: body 4.69 x 1.85 m (mirrors excluded), 1.44 m tall,
    wheelbase 2.875 m, rear overhang 0.97 m (front overhang 0.845 m), steering limited to 30 deg of
    road-wheel angle (the paper's soft limit), so the rear-axle turning radius is 4.98 m.
    """

    name: str = "model3"
    length: float = 4.69
    width: float = 1.85
    height: float = 1.44
    wheelbase: float = 2.875
    rear_overhang: float = 0.97
    track: float = 1.58
    wheel_radius: float = 0.34
    max_steer: float = math.radians(30.0)
    max_steer_rate: float = math.radians(40.0)  # road-wheel angle rate, rad/s
    max_accel: float = 3.0  # full throttle at standstill, m/s^2
    max_decel: float = 8.0  # full brake, m/s^2
    creep_accel: float = 0.6  # idle creep in D/R at standstill, m/s^2
    creep_speed: float = 1.0  # creep fades out at this speed, m/s
    rolling_decel: float = 0.15  # m/s^2
    drag_coeff: float = 4e-4  # 1/m (decel = c * v^2)
    max_forward_speed: float = 12.0
    max_reverse_speed: float = 3.0
    shift_speed_limit: float = 0.3  # a gear change at |v| above this is refused, m/s

    PRESETS: ClassVar[dict[str, dict[str, Any]]] = {"model3": {}}

    def __post_init__(self) -> None:
        _check(self.length > 0 and self.width > 0 and self.height > 0, "vehicle size must be positive")
        _check(0 < self.wheelbase < self.length, "wheelbase must lie inside the body length")
        _check(0 <= self.rear_overhang < self.length - self.wheelbase + 1e-9, "rear overhang too long")
        _check(0 < self.max_steer < math.radians(60), "max_steer must be in (0, 60 deg)")
        _check(self.max_steer_rate > 0, "max_steer_rate must be positive")
        _check(self.max_accel > 0 and self.max_decel > 0, "accel and decel limits must be positive")
        _check(self.creep_accel >= 0 and self.creep_speed > 0, "creep settings must be non-negative")
        _check(self.max_forward_speed > 0 and self.max_reverse_speed > 0, "speed limits must be positive")

    @property
    def front_overhang(self) -> float:
        return self.length - self.wheelbase - self.rear_overhang

    @property
    def center_offset(self) -> float:
        """Distance from the rear axle forward to the body's centre, m."""
        return self.length / 2.0 - self.rear_overhang

    @property
    def min_turning_radius(self) -> float:
        """Rear-axle turning radius at full lock, m."""
        return self.wheelbase / math.tan(self.max_steer)


@dataclass(frozen=True)
class CarModel(_Serialisable):
    """One entry of the static-car catalogue (size in metres)."""

    name: str
    length: float
    width: float
    height: float

    def __post_init__(self) -> None:
        _check(self.length > 0 and self.width > 0 and self.height > 0, f"car model {self.name}: size must be positive")


DEFAULT_CATALOGUE = (
    CarModel("compact", 3.90, 1.75, 1.50),
    CarModel("hatchback", 4.25, 1.80, 1.48),
    CarModel("sedan", 4.70, 1.85, 1.45),
    CarModel("suv", 4.80, 1.95, 1.72),
    CarModel("van", 5.10, 1.95, 1.95),
    CarModel("pickup", 5.30, 2.00, 1.85),
)


LOT_KINDS = ("perpendicular", "angled", "parallel", "garage")
BAY_KINDS = ("perpendicular", "angled", "garage")  # slots entered through their short side
ANGLED_RANGE = (math.radians(45.0), math.radians(75.0))  # stall-line angle to the aisle of angled slots
# the family's ranges of (slot_width, slot_depth, aisle_width) [m] by kind; the aisle's lower end is the
# narrowest the car can turn in (angled slots: 4.0 m at 45 deg to 5.0 m at 75 deg, see `min_aisle_width`)
SIZE_RANGES = {
    "perpendicular": ((2.4, 3.2), (4.8, 6.0), (5.0, 7.5)),
    "garage": ((2.4, 3.2), (4.8, 6.0), (5.0, 7.5)),
    "angled": ((2.4, 3.2), (4.8, 6.0), (4.0, 7.5)),
    "parallel": ((2.0, 2.8), (5.5, 8.0), (4.0, 7.5)),
}
ROW_COUNTS = {"perpendicular": (2, 4), "angled": (2, 4), "garage": (2, 4), "parallel": (1, 2)}


def min_aisle_width(kind: str, angle: float) -> float:
    """The narrowest aisle [m] the ego can turn in for slots of ``kind`` at stall-line angle ``angle`` [rad]."""
    if kind == "angled":
        return 4.0 + (math.degrees(angle) - 45.0) / 30.0
    return SIZE_RANGES[kind][2][0]


def parked_car_extent(car: CarModel, yaw_clip: float, lateral_clip: float, depth_clip: float) -> tuple[float, float]:
    """Half extents (along, across) [m] in the slot frame of ``car`` parked with the worst jitter."""
    c, s = math.cos(yaw_clip), math.sin(yaw_clip)
    return (car.length / 2 * c + car.width / 2 * s + depth_clip, car.width / 2 * c + car.length / 2 * s + lateral_clip)


def car_fits(car: CarModel, lot) -> bool:
    """Whether ``car`` parked in a slot of ``lot`` (a :class:`LotConfig` or anything with its slot and
    jitter fields) is no longer than the slot and, at the worst jitter, stays within half the pitch
    of its slot's centre (so neighbours never touch)."""
    along, across = parked_car_extent(car, lot.yaw_jitter_clip, lot.lateral_offset_clip, lot.depth_offset_clip)
    return car.length <= lot.slot_depth and (along if lot.kind == "parallel" else across) <= lot.slot_pitch / 2


def _lot_check(cond: bool, field_name: str, value, msg: str) -> None:
    if not cond:
        shown = f"{value:g}" if isinstance(value, float) else repr(value)
        raise LotError(f"lot {field_name} = {shown}: {msg}")


@dataclass(frozen=True)
class LotConfig(_Serialisable):
    """A parking lot of the layout family (``parksim.lot`` builds it; the default is E2E Parking's
    CARLA Town04_Opt lot, preset ``town04_opt``).

    ``kind`` is ``perpendicular`` (today's lot), ``angled`` (stall lines at ``slot_angle`` to the
    aisle, 45-75 deg, aisles one-way east), ``parallel`` (slots along a kerb, one-way lane east) or
    ``garage`` (perpendicular slots in pairs with a pillar between pairs, walls behind the rows).
    Bay lots have ``n_rows`` 4 (rows 0-1 and 2-3 back to back across a median, the one access
    aisle between rows 1 and 2, outer lanes in front of rows 0 and 3) or 2 (one aisle between
    rows 0 and 1, a median behind each row); parallel lots have 1 or 2 kerbside rows along the
    lane. End lanes join everything at both ends, and walls close the lot. Sizes in the slot's own
    frame: ``slot_depth`` along the parked car, ``slot_width`` across it; ``slot_pitch`` is the
    spacing of neighbouring slots (bays: across, measured perpendicular to the stall lines;
    parallel: along the kerb). ``median_width`` is the median curb (bays), the kerb (parallel) or
    the wall behind the slots (garage). Targets are every other aisle-facing slot
    (``target_offset`` shifts which), the rest of them are held out.
    """

    n_cols: int = 16
    slot_pitch: float = 3.2
    slot_width: float = 3.1  # as drawn, between line centres minus a line
    slot_depth: float = 5.5
    aisle_width: float = 5.8  # between the slot mouths of rows 1 and 2
    outer_lane_width: float = 6.0
    end_lane_length: float = 12.0
    median_width: float = 0.4
    curb_height: float = 0.15
    wall_thickness: float = 0.3
    wall_height: float = 3.0
    pillar_size: float = 0.6
    pillar_spacing: float = 9.6  # pillars along the long walls (0: none)
    line_width: float = 0.12
    catalogue: tuple[CarModel, ...] = DEFAULT_CATALOGUE
    head_in_probability: float = 0.5
    yaw_jitter_sigma: float = math.radians(3.0)
    yaw_jitter_clip: float = math.radians(8.0)

    @property
    def n_targets(self) -> int:
        """Target slots of the layout: every other slot of the aisle-facing rows."""
        odd, even = self.n_cols // 2, (self.n_cols + 1) // 2
        first = even if self.target_offset else odd
        if self.kind == "parallel" and self.n_rows == 1:
            return first
        return first + (odd if self.target_offset else even)
    lateral_offset_sigma: float = 0.08
    lateral_offset_clip: float = 0.2
    depth_offset_sigma: float = 0.08
    depth_offset_clip: float = 0.2
    name: str = "town04_opt"
    kind: str = "perpendicular"
    slot_angle: float = math.pi / 2  # stall lines to the aisle [rad]: 45-75 deg for angled slots, else 90
    n_rows: int = 4
    pillar_gap: float = 0.0  # garage: the extra space between slot pairs that holds a pillar
    target_offset: int = 0  # 0: targets at odd columns south of the aisle and even ones north; 1: the other way

    PRESETS: ClassVar[dict[str, dict[str, Any]]] = {}  # filled below the class (parksim.config.LOT_PRESETS)

    def __post_init__(self) -> None:
        if self.catalogue and isinstance(self.catalogue[0], dict):  # from_dict
            object.__setattr__(self, "catalogue", tuple(CarModel(**c) for c in self.catalogue))  # type: ignore[arg-type]
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if isinstance(v, float) or (isinstance(v, int) and not isinstance(v, bool)):
                _lot_check(math.isfinite(v), f.name, v, "must be a finite number")
        self._check_kind()
        self._check_sizes()
        _lot_check(self.outer_lane_width >= 0, "outer_lane_width", self.outer_lane_width, "must be >= 0")
        _lot_check(self.median_width >= 0, "median_width", self.median_width, "must be >= 0: the rows would overlap")
        _lot_check(self.end_lane_length >= 6.0, "end_lane_length", self.end_lane_length,
                   "the car cannot turn at the row ends in less than 6 m")
        _lot_check(self.wall_thickness > 0 and self.wall_height > 0, "wall_thickness", self.wall_thickness,
                   "walls need a positive thickness and height")
        _lot_check(self.curb_height > 0, "curb_height", self.curb_height, "must be positive")
        _lot_check(self.pillar_size > 0, "pillar_size", self.pillar_size, "must be positive")
        _lot_check(self.pillar_spacing == 0 or self.pillar_spacing >= 2 * self.pillar_size, "pillar_spacing",
                   self.pillar_spacing, "must be 0 (no pillars) or at least two pillar sizes")
        _lot_check(0 < self.line_width < 0.5, "line_width", self.line_width, "must lie in (0, 0.5) m")
        _lot_check(self.target_offset in (0, 1), "target_offset", self.target_offset, "must be 0 or 1")
        _lot_check(self.n_targets >= 2, "n_cols", self.n_cols, "the layout needs at least two target slots")
        self._check_cars()
        _check(0 <= self.head_in_probability <= 1, "head_in_probability must be in [0, 1]")
        _check(self.yaw_jitter_clip >= 0 and self.yaw_jitter_sigma >= 0, "yaw jitter must be non-negative")

    def _check_kind(self) -> None:
        _lot_check(self.kind in LOT_KINDS, "kind", self.kind, f"choose one of {', '.join(LOT_KINDS)}")
        if self.kind == "angled":
            lo, hi = ANGLED_RANGE
            _lot_check(lo - 1e-9 <= self.slot_angle <= hi + 1e-9, "slot_angle", math.degrees(self.slot_angle),
                       "angled slots stand at 45-75 deg to the aisle (degrees shown; the field is radians)")
        else:
            _lot_check(abs(self.slot_angle - math.pi / 2) < 1e-9, "slot_angle", math.degrees(self.slot_angle),
                       f"{self.kind} slots stand at 90 deg (degrees shown; the field is radians)")
        rows = ROW_COUNTS[self.kind]
        _lot_check(self.n_rows in rows, "n_rows", self.n_rows, f"{self.kind} lots have {' or '.join(map(str, rows))} rows")
        _lot_check(self.n_cols >= 2 and self.n_cols % 2 == 0, "n_cols", self.n_cols, "must be even and >= 2")
        if self.kind == "garage":
            _lot_check(self.pillar_gap >= self.pillar_size + 0.1, "pillar_gap", self.pillar_gap,
                       "a garage's pillar gap must hold a pillar plus 0.1 m")
        else:
            _lot_check(self.pillar_gap == 0, "pillar_gap", self.pillar_gap, "only garages have pillars between slots")

    def _check_sizes(self) -> None:
        (w0, w1), (d0, d1), (_, a1) = SIZE_RANGES[self.kind]
        _lot_check(w0 - 1e-9 <= self.slot_width <= w1 + 1e-9, "slot_width", self.slot_width,
                   f"{self.kind} slots are {w0:g}-{w1:g} m wide")
        _lot_check(d0 - 1e-9 <= self.slot_depth <= d1 + 1e-9, "slot_depth", self.slot_depth,
                   f"{self.kind} slots are {d0:g}-{d1:g} m deep (along the parked car)")
        if self.kind == "parallel":
            _lot_check(self.slot_depth <= self.slot_pitch <= self.slot_depth + 1.0, "slot_pitch", self.slot_pitch,
                       "parallel slots do not fit: the pitch must lie in [slot_depth, slot_depth + 1]")
        else:
            _lot_check(self.slot_width <= self.slot_pitch <= self.slot_width + 0.5, "slot_pitch", self.slot_pitch,
                       "slots do not fit: the pitch must lie in [slot_width, slot_width + 0.5]")
        a0 = min_aisle_width(self.kind, self.slot_angle)
        _lot_check(self.aisle_width >= a0 - 1e-9, "aisle_width", self.aisle_width,
                   f"the car cannot turn in an aisle narrower than {a0:.2f} m here")
        _lot_check(self.aisle_width <= a1 + 1e-9, "aisle_width", self.aisle_width, f"the family's aisles end at {a1:g} m")

    def _check_cars(self) -> None:
        _lot_check(len(self.catalogue) > 0, "catalogue", (), "the car catalogue is empty")
        for c in self.catalogue:
            _lot_check(car_fits(c, self), "catalogue", c.name, "this car does not fit a slot (with the parking "
                                                               "jitter it could touch its neighbour)")

    @property
    def row_length(self) -> float:
        return self.n_cols * self.slot_pitch


def _cars(*names: str) -> tuple[CarModel, ...]:
    return tuple(c for c in DEFAULT_CATALOGUE if c.name in names)


_TIGHT_JITTER = {"yaw_jitter_sigma": math.radians(2.0), "yaw_jitter_clip": math.radians(4.0),
                 "lateral_offset_sigma": 0.05, "lateral_offset_clip": 0.1, "depth_offset_sigma": 0.05,
                 "depth_offset_clip": 0.1}
# the named layouts (``LotConfig.preset(name)``, ``--lot NAME``); ``town04_opt`` is the default config
LOT_PRESETS: dict[str, dict[str, Any]] = {
    "town04_opt": {},
    "narrow": {"name": "narrow", "aisle_width": 5.0},
    "wide": {"name": "wide", "aisle_width": 7.5, "slot_width": 3.2, "slot_pitch": 3.3, "slot_depth": 6.0},
    "compact": {"name": "compact", "n_cols": 20, "slot_width": 2.5, "slot_pitch": 2.6, "slot_depth": 5.0,
                "aisle_width": 5.5, "catalogue": _cars("compact", "hatchback", "sedan"), **_TIGHT_JITTER},
    "angled60": {"name": "angled60", "kind": "angled", "slot_angle": math.radians(60.0), "n_cols": 14,
                 "slot_width": 2.7, "slot_pitch": 2.8, "aisle_width": 5.2, "end_lane_length": 15.0, **_TIGHT_JITTER},
    "angled45": {"name": "angled45", "kind": "angled", "slot_angle": math.radians(45.0), "n_cols": 12,
                 "slot_width": 2.7, "slot_pitch": 2.8, "aisle_width": 4.8, "end_lane_length": 15.0, **_TIGHT_JITTER},
    "parallel": {"name": "parallel", "kind": "parallel", "n_rows": 2, "n_cols": 8, "slot_width": 2.4,
                 "slot_depth": 6.5, "slot_pitch": 6.6, "aisle_width": 5.0, "outer_lane_width": 2.0,
                 "median_width": 0.3, "end_lane_length": 14.0, "pillar_spacing": 0.0, "head_in_probability": 0.0,
                 "yaw_jitter_sigma": math.radians(1.0), "yaw_jitter_clip": math.radians(2.0),
                 "lateral_offset_sigma": 0.05, "lateral_offset_clip": 0.1},
    "garage": {"name": "garage", "kind": "garage", "median_width": 0.3, "aisle_width": 6.0, "slot_width": 2.6,
               "slot_pitch": 2.7, "slot_depth": 5.3, "pillar_gap": 0.9, "pillar_size": 0.6,
               "catalogue": _cars("compact", "hatchback", "sedan", "suv", "van"), **_TIGHT_JITTER},
}
LotConfig.PRESETS = LOT_PRESETS


@dataclass(frozen=True)
class SpawnConfig(_Serialisable):
    """The paper's spawn grid (appendix): offsets across (x) and along (y) the aisle plus jitter."""

    x_offsets: tuple[float, ...] = (-1.0, 0.0, 1.0)
    y_offsets: tuple[float, ...] = tuple(float(v) for v in range(-10, 11, 2))
    xy_jitter: float = 0.2
    yaw_jitter: float = math.radians(15.0)

    def __post_init__(self) -> None:
        object.__setattr__(self, "x_offsets", tuple(float(v) for v in self.x_offsets))
        object.__setattr__(self, "y_offsets", tuple(float(v) for v in self.y_offsets))
        _check(len(self.x_offsets) > 0 and len(self.y_offsets) > 0, "spawn grid is empty")
        _check(self.xy_jitter >= 0 and self.yaw_jitter >= 0, "spawn jitter must be non-negative")

    @property
    def n_cells(self) -> int:
        return len(self.x_offsets) * len(self.y_offsets)


@dataclass(frozen=True)
class SimConfig(_Serialisable):
    """Everything the simulator needs: rates, vehicle, lot, spawn grid, success test, geodesy."""

    physics_hz: float = 50.0
    control_hz: float = 10.0
    vehicle: VehicleConfig = field(default_factory=VehicleConfig)
    lot: LotConfig = field(default_factory=LotConfig)
    spawn: SpawnConfig = field(default_factory=SpawnConfig)
    success_pos_tol: float = 0.25  # m
    success_yaw_tol: float = math.radians(2.5)
    stop_speed: float = 0.05  # |v| below this counts as stopped, m/s
    geo_origin_lat: float = 48.1374  # WGS84 degrees of the map origin (documented in README)
    geo_origin_lon: float = 11.5755
    geo_origin_alt: float = 520.0
    visual: str = "plain"  # the look (parksim.visual.LOOKS), drawn per scene; left out of to_dict when plain

    PRESETS: ClassVar[dict[str, dict[str, Any]]] = {"default": {}, "fast": {"physics_hz": 20.0, "control_hz": 10.0}}

    def __post_init__(self) -> None:
        for name, typ in (("vehicle", VehicleConfig), ("lot", LotConfig), ("spawn", SpawnConfig)):
            v = getattr(self, name)
            if isinstance(v, dict):
                object.__setattr__(self, name, typ(**v))
        _check(self.physics_hz > 0 and self.control_hz > 0, "rates must be positive")
        ratio = self.physics_hz / self.control_hz
        _check(abs(ratio - round(ratio)) < 1e-9 and ratio >= 1, "physics_hz must be an integer multiple of control_hz")
        _check(self.success_pos_tol > 0 and self.success_yaw_tol > 0, "success tolerances must be positive")
        check_look_name(self.visual)

    def to_dict(self) -> dict[str, Any]:
        """As every config's, without ``visual`` when it is ``plain`` (as in files written before looks)."""
        out = super().to_dict()
        if self.visual == "plain":
            del out["visual"]
        return out

    @property
    def physics_dt(self) -> float:
        return 1.0 / self.physics_hz

    @property
    def substeps(self) -> int:
        """Physics steps per control step."""
        return int(round(self.physics_hz / self.control_hz))

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> SimConfig:
        """Rebuild from :meth:`to_dict` output (as stored in episode files)."""
        d = dict(d)
        lot = dict(d.get("lot", {}))
        if "catalogue" in lot:
            lot["catalogue"] = tuple(CarModel(**c) for c in lot["catalogue"])
        d["lot"] = LotConfig(**lot)
        d["vehicle"] = VehicleConfig(**d.get("vehicle", {}))
        d["spawn"] = SpawnConfig(**d.get("spawn", {}))
        return cls(**d)
