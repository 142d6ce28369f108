"""Tasks: (target slot, spawn cell, seed) -> a full scene with parked cars, start and goal.

Spawn grid (the paper's appendix), in the slot's own frame: a base pose (``Slot.spawn_base``) with
the ego's body centre on the aisle centre line in front of the slot (angled slots: 3 m upstream of
the slot mouth), heading along the lane (east, +x in ``map``, in every lot of the family); offsets
``x`` across the aisle (map +y) from ``SpawnConfig.x_offsets`` times the lot's ``spawn_scale`` (1 in
aisles of 5.5 m and more, smaller in narrower ones so that every cell fits) and ``y`` along it (map
+x) from ``y_offsets``; uniform jitter in both and in yaw. Cell ``J = i_x * len(y_offsets) + i_y``
(so J 0-10 lie 1 m south of the centre line, west to east; 11-21 on it; 22-32 1 m north).

Every random choice comes from one generator seeded by ``(seed, slot index, spawn)``; parked cars
use a generator seeded by ``(seed, slot index)`` only, so all spawns of a task share a lot. A look
with clutter (``varied``) adds its objects beside the slots (:mod:`parksim.clutter`, from the look's
own seed): the same for every spawn of a task, never in the aisle that holds the spawns.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import shapely

from parksim.clutter import place_clutter
from parksim.config import LotConfig, SimConfig
from parksim.errors import InvalidSpawn, UserError
from parksim.footprint import ego_footprint, rear_axle_from_centre
from parksim.geometry import wrap_angle, wrap_angle_f
from parksim.lot import Lot, Obstacle, Slot, build_lot
from parksim.visual import PLAIN, VisualConfig, scene_look

SCENARIO_SCHEMA = "parksim.scenario/1"

_PALETTE = (
    (0.80, 0.10, 0.10), (0.10, 0.20, 0.60), (0.92, 0.92, 0.92), (0.08, 0.08, 0.09), (0.55, 0.56, 0.58),
    (0.75, 0.76, 0.78), (0.10, 0.40, 0.20), (0.85, 0.55, 0.10), (0.30, 0.18, 0.12), (0.20, 0.55, 0.80),
)


@dataclass(frozen=True)
class Pose:
    """A rear-axle pose in ``map``: metres and radians."""

    x: float
    y: float
    yaw: float

    def as_array(self) -> np.ndarray:
        return np.array([self.x, self.y, self.yaw])

    def as_dict(self) -> dict:
        return {"x": self.x, "y": self.y, "yaw": self.yaw}


@dataclass(frozen=True)
class Task:
    """A planning task: ``slot`` is ``"0"``-``"15"`` (targets) or ``"H0"``-``"H15"`` (held out),
    ``spawn`` a spawn-grid cell, ``seed`` the scene seed; ``reverse_in`` (default) or head-in."""

    slot: str
    spawn: int
    seed: int
    reverse_in: bool = True

    def __post_init__(self) -> None:
        object.__setattr__(self, "slot", str(self.slot).upper() if str(self.slot).lower().startswith("h") else str(self.slot))
        if self.seed < 0:
            raise UserError(f"seed must be non-negative, got {self.seed}")


@dataclass(frozen=True)
class Scene:
    """Everything static about one task, plus its start and goal.

    ``obstacles`` holds every collidable box (parked cars first, then curbs, walls, pillars, then
    the look's ``clutter``, :mod:`parksim.clutter`; none under ``plain``).
    ``spawn_issue`` is ``None`` for a valid start, else why the start is unusable (callers skip it).
    ``visual`` is the look its cameras draw it with (``config.visual`` drawn for this scene).
    """

    task: Task
    config: SimConfig
    lot: Lot
    slot: Slot
    static_cars: tuple[Obstacle, ...]
    obstacles: tuple[Obstacle, ...]
    start: Pose
    goal: Pose
    spawn_offset: tuple[float, float]
    spawn_issue: str | None
    visual: VisualConfig = PLAIN
    clutter: tuple[Obstacle, ...] = ()


def _clipped_normal(rng: np.random.Generator, sigma: float, clip: float) -> float:
    return float(np.clip(rng.normal(0.0, sigma), -clip, clip)) if sigma > 0 else 0.0


def park_static_cars(lot: Lot, target: Slot, rng: np.random.Generator) -> tuple[Obstacle, ...]:
    """A parked car in every slot but ``target``: random catalogue model and colour, head-in or
    back-in, yaw jitter from a clipped normal, small lateral and depth offsets."""
    cfg = lot.config
    cars = []
    for slot in lot.slots:
        if slot.index == target.index:
            continue
        model = cfg.catalogue[int(rng.integers(len(cfg.catalogue)))]
        head_in = rng.random() < cfg.head_in_probability
        yaw = slot.yaw + (math.pi if head_in else 0.0) + _clipped_normal(rng, cfg.yaw_jitter_sigma, cfg.yaw_jitter_clip)
        lat = _clipped_normal(rng, cfg.lateral_offset_sigma, cfg.lateral_offset_clip)
        dep = _clipped_normal(rng, cfg.depth_offset_sigma, cfg.depth_offset_clip)
        c, s = math.cos(slot.yaw), math.sin(slot.yaw)
        x = slot.x + c * dep - s * lat
        y = slot.y + s * dep + c * lat
        color = _PALETTE[int(rng.integers(len(_PALETTE)))]
        cars.append(Obstacle(f"car_{slot.name}", "car", x, y, float(wrap_angle(yaw)), model.length, model.width,
                             model.height, model.name, color))
    return tuple(cars)


def goal_pose(slot: Slot, cfg: SimConfig, reverse_in: bool = True) -> Pose:
    """The rear-axle pose with the body centred in ``slot``: reverse-in faces out of the slot."""
    yaw = slot.yaw if reverse_in else wrap_angle(slot.yaw + math.pi)
    x, y = rear_axle_from_centre(slot.x, slot.y, float(yaw), cfg.vehicle.center_offset)
    return Pose(x, y, float(yaw))


def spawn_cell(cfg: SimConfig, spawn: int) -> tuple[float, float]:
    """``(x_offset across, y_offset along)`` of spawn cell ``spawn``; a bad index is a UserError."""
    sp = cfg.spawn
    if not 0 <= spawn < sp.n_cells:
        raise UserError(f"spawn index {spawn} out of range: the spawn grid has cells 0-{sp.n_cells - 1}")
    return sp.x_offsets[spawn // len(sp.y_offsets)], sp.y_offsets[spawn % len(sp.y_offsets)]


def make_scene(task: Task, cfg: SimConfig | None = None, lot: Lot | None = None) -> Scene:
    """Build the scene of ``task``. Never moves a bad spawn: it is reported in ``spawn_issue``."""
    cfg = cfg or SimConfig()
    lot = lot or build_lot(cfg.lot)
    slot = lot.slot_by_label(task.slot)
    ox, oy = spawn_cell(cfg, task.spawn)
    cars = park_static_cars(lot, slot, np.random.default_rng([task.seed, slot.index]))
    rng = np.random.default_rng([task.seed, slot.index, task.spawn, 1])
    j = cfg.spawn.xy_jitter
    jx, jy = rng.uniform(-j, j, size=2) if j > 0 else (0.0, 0.0)
    jyaw = rng.uniform(-cfg.spawn.yaw_jitter, cfg.spawn.yaw_jitter) if cfg.spawn.yaw_jitter > 0 else 0.0
    cx, cy, yaw = _spawn_pose(slot, ox * lot.spawn_scale, oy, (float(jx), float(jy), float(jyaw)))
    start = Pose(*rear_axle_from_centre(cx, cy, yaw, cfg.vehicle.center_offset), yaw)
    look = scene_look(cfg.visual, task.seed, slot.index)
    clutter = place_clutter(lot, slot, cars, look)
    obstacles = cars + lot.static + clutter
    issue = _spawn_issue(start, cfg, lot, obstacles)
    return Scene(task, cfg, lot, slot, cars, obstacles, start, goal_pose(slot, cfg, task.reverse_in), (ox, oy), issue,
                 look, clutter)


def task_scene(slot: str, spawn: int, seed: int, lot: str | LotConfig | None = None, head_in: bool | None = None,
               cfg: SimConfig | None = None, visual: str | None = None) -> Scene:
    """The scene of one task in the lot named by ``lot`` (``--lot``: a preset name or ``random:SEED``;
    None: ``cfg``'s lot); ``head_in`` None parks the lot's own way (:attr:`parksim.lot.Lot.reverse_in`);
    ``visual`` names the look (``--visual``; None: ``cfg``'s)."""
    from dataclasses import replace

    from parksim.layouts import with_lot

    cfg = with_lot(cfg, lot)
    if visual is not None and visual != cfg.visual:
        cfg = replace(cfg, visual=visual)
    built = build_lot(cfg.lot)
    reverse_in = built.reverse_in if head_in is None else not head_in
    return make_scene(Task(slot, spawn, seed, reverse_in), cfg, built)


def _spawn_pose(slot: Slot, across: float, along: float, jitter: tuple[float, float, float]) -> tuple[float, float, float]:
    """The body-centre pose of a spawn cell: ``along`` / ``across`` the lane from the slot's
    ``spawn_base`` (plus ``jitter`` (across, along, yaw)), heading along the lane."""
    bx, by, byaw = slot.spawn_base
    jx, jy, jyaw = jitter
    if byaw == 0.0:  # a lane heading east (+x): along is map x, across map y
        return float(bx + along + jy), float(by + across + jx), float(jyaw)
    c, s = math.cos(byaw), math.sin(byaw)
    a, b = along + jy, across + jx
    return float(bx + c * a - s * b), float(by + s * a + c * b), float(wrap_angle(byaw + jyaw))


def _spawn_issue(start: Pose, cfg: SimConfig, lot: Lot, obstacles) -> str | None:
    fp = ego_footprint(start.as_array(), cfg.vehicle)
    x0, y0, x1, y1 = lot.aisle
    if fp[:, 0].min() < x0 or fp[:, 0].max() > x1 or fp[:, 1].min() < y0 or fp[:, 1].max() > y1:
        return "spawn footprint leaves the access aisle"
    ego = shapely.polygons(fp)
    hit = [ob.id for ob in obstacles if shapely.intersects(ego, shapely.polygons(ob.corners()))]
    if hit:
        return f"spawn footprint overlaps {', '.join(hit)}"
    return None


def require_valid(scene: Scene) -> Scene:
    """Return ``scene`` or raise :class:`InvalidSpawn` naming why its start is unusable."""
    if scene.spawn_issue:
        t = scene.task
        raise InvalidSpawn(f"task slot {t.slot} spawn {t.spawn} seed {t.seed}: {scene.spawn_issue}")
    return scene


def scenario_dict(scene: Scene) -> dict:
    """The planning problem as the documented ``parksim.scenario/1`` JSON object; a lot other than
    the default (``town04_opt``) adds its layout under ``"lot"`` (the ``LotConfig`` as a dict)."""
    v = scene.config.vehicle
    b = scene.lot.bounds
    out = {
        "schema": SCENARIO_SCHEMA,
        "vehicle": {"length": v.length, "width": v.width, "wheelbase": v.wheelbase,
                    "rear_overhang": v.rear_overhang, "max_steer": v.max_steer},
        "start": scene.start.as_dict(),
        "goal": scene.goal.as_dict(),
        "obstacles": [ob.as_dict() for ob in scene.obstacles],
        "bounds": {"x_min": b[0], "y_min": b[1], "x_max": b[2], "y_max": b[3]},
    }
    if scene.lot.config != LotConfig():
        out["lot"] = scene.lot.config.to_dict()
    return out


def success_errors(pose, goal: Pose) -> tuple[float, float]:
    """(position error [m], absolute heading error [rad]) of rear-axle ``pose`` (x, y, yaw)."""
    x, y, yaw = (float(v) for v in pose)
    return math.hypot(x - goal.x, y - goal.y), abs(wrap_angle_f(yaw - goal.yaw))


def is_success(pose, speed: float, goal: Pose, cfg: SimConfig) -> bool:
    """The paper's success test: stopped, position error < 0.25 m and heading error < 2.5 deg."""
    pe, ye = success_errors(pose, goal)
    return success_from_errors(pe, ye, speed, cfg)


def success_from_errors(pos_err: float, yaw_err: float, speed: float, cfg: SimConfig) -> bool:
    """:func:`is_success` from :func:`success_errors`' position [m] and heading [rad] errors."""
    return abs(speed) < cfg.stop_speed and pos_err < cfg.success_pos_tol and yaw_err < cfg.success_yaw_tol
