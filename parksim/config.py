"""Typed, frozen configurations with named presets.

Every config checks itself in ``__post_init__``, serialises to a plain dict (``to_dict``) that is
written into every episode file, and rebuilds from it (``from_dict``). Units are SI, angles radians.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any, ClassVar

from parksim.errors import UserError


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


@dataclass(frozen=True)
class LotConfig(_Serialisable):
    """The parking lot, modelled on E2E Parking's CARLA Town04_Opt lot.

    Four rows of ``n_cols`` perpendicular slots. Rows 0-1 and 2-3 stand back to back across a
    curbed median; the one access aisle runs between rows 1 and 2. Outer lanes run in front of
    rows 0 and 3, end lanes join everything at both ends, and walls close the lot.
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
    pillar_spacing: float = 9.6
    line_width: float = 0.12
    catalogue: tuple[CarModel, ...] = DEFAULT_CATALOGUE
    head_in_probability: float = 0.5
    yaw_jitter_sigma: float = math.radians(3.0)
    yaw_jitter_clip: float = math.radians(8.0)

    @property
    def n_targets(self) -> int:
        """Target slots of the layout: every other slot of rows 1 and 2 (``n_cols // 2`` + ``(n_cols + 1) // 2``)."""
        return self.n_cols // 2 + (self.n_cols + 1) // 2
    lateral_offset_sigma: float = 0.08
    lateral_offset_clip: float = 0.2
    depth_offset_sigma: float = 0.08
    depth_offset_clip: float = 0.2

    PRESETS: ClassVar[dict[str, dict[str, Any]]] = {"town04_opt": {}}

    def __post_init__(self) -> None:
        if self.catalogue and isinstance(self.catalogue[0], dict):  # from_dict
            object.__setattr__(self, "catalogue", tuple(CarModel(**c) for c in self.catalogue))  # type: ignore[arg-type]
        _check(self.n_cols >= 2 and self.n_cols % 2 == 0, "n_cols must be even and >= 2")
        _check(0 < self.slot_width <= self.slot_pitch, "slot_width must be in (0, slot_pitch]")
        _check(self.slot_depth > 0 and self.aisle_width > 0, "slot depth and aisle width must be positive")
        _check(len(self.catalogue) > 0, "the car catalogue is empty")
        for c in self.catalogue:
            _check(c.length <= self.slot_depth and c.width <= self.slot_pitch, f"car model {c.name} does not fit a slot")
        _check(0 <= self.head_in_probability <= 1, "head_in_probability must be in [0, 1]")
        _check(self.yaw_jitter_clip >= 0 and self.yaw_jitter_sigma >= 0, "yaw jitter must be non-negative")

    @property
    def row_length(self) -> float:
        return self.n_cols * self.slot_pitch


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
