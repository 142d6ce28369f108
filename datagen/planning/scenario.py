"""The planning problem as typed data, built from the ``parksim.scenario/1`` dict.

The dict (written by ``parksim task --export``; see ``parksim.tasks.scenario_dict``)::

    {"schema": "parksim.scenario/1",
     "vehicle": {"length", "width", "wheelbase", "rear_overhang", "max_steer"},
     "start": {"x", "y", "yaw"}, "goal": {"x", "y", "yaw"},
     "obstacles": [{"id", "kind", "x", "y", "yaw", "length", "width"}, ...],  # kind: car, curb, wall, pillar, clutter
     "bounds": {"x_min", "y_min", "x_max", "y_max"},
     "lot": {...}}  # optional: the layout (a ``parksim.config.LotConfig`` as a dict); absent: town04_opt

Metres and radians in ``map``; poses at the rear axle; boxes by centre. Every number must be
finite. ``lot`` is checked and rebuilt (:attr:`Scenario.lot`; the planner itself needs only the
obstacles and bounds). Other extra keys (``task``) are kept in ``extra`` and ignored by the planner.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field, fields, replace
from pathlib import Path as FsPath
from typing import Any

import numpy as np

from datagen.planning.collision import car_geometry, pack_obstacles
from parksim.config import LotConfig
from parksim.errors import UserError

SCHEMA = "parksim.scenario/1"
OBSTACLE_KINDS = ("car", "curb", "wall", "pillar", "clutter")  # cars get the planner's car margin, the rest the static one


def _lot(d) -> LotConfig | None:
    """The scenario's ``lot`` record as a checked :class:`LotConfig` (None when absent)."""
    if d is None:
        return None
    if not isinstance(d, dict):
        raise UserError("scenario lot must be a JSON object (a LotConfig as a dict)")
    known = {f.name for f in fields(LotConfig)}
    unknown = sorted(set(d) - known)
    if unknown:
        raise UserError(f"scenario lot: unknown field {unknown[0]!r}")
    try:
        return LotConfig(**d)
    except (TypeError, ValueError) as e:
        raise UserError(f"scenario {str(e).splitlines()[0]}") from None


@dataclass(frozen=True)
class VehicleDims:
    """Footprint and steering of the car [m, rad]."""

    length: float
    width: float
    wheelbase: float
    rear_overhang: float
    max_steer: float

    def __post_init__(self) -> None:
        if not all(math.isfinite(v) for v in (self.length, self.width, self.wheelbase, self.rear_overhang,
                                              self.max_steer)):
            raise UserError("scenario vehicle: every dimension must be a finite number")
        if not (self.length > 0 and self.width > 0 and 0 < self.wheelbase < self.length):
            raise UserError("scenario vehicle: length, width and wheelbase must be positive, wheelbase < length")
        if not 0 <= self.rear_overhang < self.length:
            raise UserError("scenario vehicle: rear_overhang must lie in [0, length)")
        if not 0 < self.max_steer < math.radians(60):
            raise UserError("scenario vehicle: max_steer must lie in (0, 60 deg) (radians)")

    @property
    def center_offset(self) -> float:
        return self.length / 2 - self.rear_overhang

    @property
    def min_radius(self) -> float:
        return self.wheelbase / math.tan(self.max_steer)

    @property
    def car(self) -> np.ndarray:
        """``(3,)`` half length, half width, centre offset (see :mod:`datagen.planning.collision`)."""
        return car_geometry(self.length, self.width, self.rear_overhang)

    @property
    def dims(self) -> tuple[float, float, float]:
        return (self.length, self.width, self.rear_overhang)


@dataclass(frozen=True)
class Scenario:
    """``start``/``goal`` (3,) rear-axle poses; ``obstacles`` (M, 7) packed rows
    (:func:`datagen.planning.collision.pack_obstacles`); ``obstacle_ids`` (M,); ``bounds`` (4,)
    ``x_min, y_min, x_max, y_max``."""

    vehicle: VehicleDims
    start: np.ndarray
    goal: np.ndarray
    obstacles: np.ndarray
    obstacle_ids: tuple[str, ...]
    obstacle_kinds: tuple[str, ...]
    bounds: np.ndarray
    raw_obstacles: tuple[dict, ...] = field(repr=False, default=())
    extra: dict = field(default_factory=dict, repr=False)
    lot: LotConfig | None = field(default=None, repr=False)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Scenario:
        """Validate and convert; a malformed dict raises :class:`UserError` naming the problem."""
        if not isinstance(d, dict):
            raise UserError("scenario must be a JSON object")
        if d.get("schema") != SCHEMA:
            raise UserError(f"scenario schema is {d.get('schema')!r}, expected {SCHEMA!r}")
        try:
            v = d["vehicle"]
            veh = VehicleDims(*(float(v[k]) for k in ("length", "width", "wheelbase", "rear_overhang", "max_steer")))
            start = np.array([float(d["start"][k]) for k in ("x", "y", "yaw")])
            goal = np.array([float(d["goal"][k]) for k in ("x", "y", "yaw")])
            obs = [dict(o) for o in d["obstacles"]]
            for o in obs:
                for k in ("x", "y", "yaw", "length", "width"):
                    o[k] = float(o[k])
                    if not math.isfinite(o[k]):
                        raise UserError(f"scenario obstacle {o.get('id')!r}: {k} must be a finite number, got {o[k]}")
                if o["length"] <= 0 or o["width"] <= 0:
                    raise UserError(f"scenario obstacle {o.get('id')!r} has a non-positive size")
                if o.get("kind") not in OBSTACLE_KINDS:
                    raise UserError(f"scenario obstacle {o.get('id')!r}: kind {o.get('kind')!r} is not one of "
                                    f"{', '.join(OBSTACLE_KINDS)}")
            b = d["bounds"]
            bounds = np.array([float(b[k]) for k in ("x_min", "y_min", "x_max", "y_max")])
        except (KeyError, TypeError, ValueError) as e:
            raise UserError(f"malformed scenario: missing or bad field {e}") from None
        if not np.isfinite(bounds).all():
            raise UserError(f"scenario bounds must be finite, got {bounds.tolist()}")
        if not (bounds[0] < bounds[2] and bounds[1] < bounds[3]):
            raise UserError("scenario bounds are empty")
        if not (np.isfinite(start).all() and np.isfinite(goal).all()):
            raise UserError("scenario start and goal must be finite")
        extra = {k: v for k, v in d.items() if k not in ("schema", "vehicle", "start", "goal", "obstacles", "bounds", "lot")}
        return cls(veh, start, goal, pack_obstacles(obs), tuple(str(o.get("id", i)) for i, o in enumerate(obs)),
                   tuple(str(o.get("kind", "")) for o in obs), bounds, tuple(obs), extra, _lot(d.get("lot")))

    @classmethod
    def load(cls, path: str | FsPath) -> Scenario:
        """Read a scenario JSON file (missing or invalid files are a :class:`UserError`)."""
        p = FsPath(path)
        if not p.is_file():
            raise UserError(f"scenario file not found: {p}")
        try:
            d = json.loads(p.read_text(encoding="utf-8"))
        except UnicodeDecodeError:
            raise UserError(f"scenario file {p} is not a text (UTF-8 JSON) file") from None
        except json.JSONDecodeError as e:
            raise UserError(f"scenario file {p} is not valid JSON: {e.msg} at line {e.lineno}") from None
        except OSError as e:
            raise UserError(f"cannot read scenario file {p}: {e.strerror or e}") from None
        return cls.from_dict(d)

    def with_start(self, start) -> Scenario:
        """The same problem from another start pose (used for correction shots)."""
        return replace(self, start=np.asarray(start, dtype=float)[:3].copy())
