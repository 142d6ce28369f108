"""The parking lot: slots, painted lines, curbs, kerbs, walls and pillars (all static, all plain data).

:func:`build_lot` lays out a :class:`parksim.config.LotConfig` (the family's kinds, presets and
sampler: :mod:`parksim.layouts`). Every lot is in the ``map`` frame (x east along the rows, y
north; origin at the inner south-west corner of the walls), its rows run east-west and the one
access aisle (or lane) between the two aisle-facing rows runs east. The default, from south to
north::

    south wall | outer lane | row 0 (mouths south) | median curb | row 1 (mouths north)
               | ACCESS AISLE | row 2 (mouths south) | median curb | row 3 (mouths north)
               | outer lane | north wall

A two-row bay lot is ``outer lane | median | row 0 (mouths north) | AISLE | row 1 (mouths south) |
median | outer lane``; a parallel lot is ``sidewalk | kerb | row 0 | LANE | row 1 | kerb | sidewalk``
(one row: the lane's north side is a bare kerb). End lanes of ``end_lane_length`` join the lanes
at the west and east ends. Target slots: every other slot of the aisle-facing rows, west to east,
first the row south of the aisle (odd columns; even ones with ``target_offset`` 1), then the row
north of it (even columns); the other aisle-facing slots are the held-out set ``H0``, ``H1``, ...
in the same order. In the default lot: targets 0-7 are the odd columns of row 1, 8-15 the even
columns of row 2.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from parksim.config import LotConfig
from parksim.errors import LotError, UserError
from parksim.geometry import box_corners

N_ROWS = 4  # rows of the default lot
N_TARGETS = LotConfig().n_targets  # target slots of the default lot (16)
SPAWN_MARGIN = 1.75  # half the ego's across-aisle reach at the spawn's worst yaw and xy jitter, plus 5 cm
ANGLED_SPAWN_LEAD = 3.0  # angled slots: the spawn grid's centre lies this far upstream of the slot mouth [m]


@dataclass(frozen=True)
class Slot:
    """A parking slot in its own frame: ``(x, y)`` its centre in ``map``, ``yaw`` the heading of a
    car parked reverse-in (bays: out of the slot through its mouth; parallel slots: along the kerb,
    the lane's direction). ``depth`` x ``width`` is the rectangle a parked car takes (``depth``
    along ``yaw``). The painted outline (:meth:`corners`) is that rectangle for perpendicular and
    parallel slots and, for angled ones, the parallelogram around it whose mouth and back lines
    run along the row: in the slot frame they run along ``(shear, 1)`` (``shear`` 0 for a
    rectangle). ``mouth`` is the direction of the open side in the slot frame (0 for bays,
    +-pi/2 for parallel slots). ``spawn_base`` is the body-centre pose ``(x, y, yaw)`` in ``map``
    of the spawn grid's centre: on the aisle's centre line, heading along the lane.
    """

    index: int
    name: str
    row: int
    col: int
    x: float
    y: float
    yaw: float
    width: float
    depth: float
    target_index: int | None = None
    heldout_index: int | None = None
    shear: float = 0.0
    mouth: float = 0.0
    spawn_base: tuple[float, float, float] = (0.0, 0.0, 0.0)

    @property
    def label(self) -> str:
        """The command-line name: ``"K"`` for target K, ``"HK"`` for held-out K, else the slot name."""
        if self.target_index is not None:
            return str(self.target_index)
        if self.heldout_index is not None:
            return f"H{self.heldout_index}"
        return self.name

    def corners(self) -> np.ndarray:
        """(4, 2) corners of the painted outline in ``map``: front-left, rear-left, rear-right, front-right
        in the slot frame (counter-clockwise, convex)."""
        if self.shear == 0.0:
            return box_corners(self.x, self.y, self.yaw, self.depth, self.width)
        k, hw = self.shear, self.width / 2
        ext = self.depth / 2 + abs(k) * hw
        local = np.array([[ext + k * hw, hw], [-ext + k * hw, hw], [-ext - k * hw, -hw], [ext - k * hw, -hw]])
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        return np.column_stack([self.x + c * local[:, 0] - s * local[:, 1], self.y + s * local[:, 0] + c * local[:, 1]])

    def rectangle(self) -> np.ndarray:
        """(4, 2) corners of the ``depth`` x ``width`` rectangle a parked car takes, in ``map``."""
        return box_corners(self.x, self.y, self.yaw, self.depth, self.width)

    def mouth_center(self) -> np.ndarray:
        """(2,) the middle of the slot's open side."""
        reach = self.depth / 2 + abs(self.shear) * self.width / 2 if self.mouth == 0.0 else self.width / 2
        a = self.yaw + self.mouth
        return np.array([self.x + math.cos(a) * reach, self.y + math.sin(a) * reach])


@dataclass(frozen=True)
class Obstacle:
    """A static collidable box: a parked car, a curb, a wall segment or a pillar.

    ``(x, y, yaw)`` is the box centre and heading in ``map``; ``length`` runs along the heading.
    ``model`` names the car-catalogue entry (``""`` for non-cars); ``color`` is linear RGB in [0, 1].
    """

    id: str
    kind: str
    x: float
    y: float
    yaw: float
    length: float
    width: float
    height: float
    model: str = ""
    color: tuple[float, float, float] = (0.5, 0.5, 0.5)

    def corners(self) -> np.ndarray:
        """(4, 2) footprint corners in ``map``."""
        return box_corners(self.x, self.y, self.yaw, self.length, self.width)

    def as_dict(self) -> dict:
        return {"id": self.id, "kind": self.kind, "x": self.x, "y": self.y, "yaw": self.yaw,
                "length": self.length, "width": self.width}


@dataclass(frozen=True)
class Lot:
    """The static lot. ``line_segments`` is (M, 2, 2): painted line centrelines in ``map``.

    ``aisle`` is ``(x_min, y_min, x_max, y_max)`` of the access aisle between the slot mouths of
    the two aisle-facing rows (rows 1 and 2 of the default lot), extended through the end lanes;
    ``bounds`` the inner faces of the walls. ``reverse_in`` is how its slots are parked by default
    (angled slots head-in, the others reverse-in); ``spawn_scale`` scales the spawn grid's
    across-aisle offsets so that every cell fits the aisle (1 from a 5.5 m aisle up).
    """

    config: LotConfig
    slots: tuple[Slot, ...]
    curbs: tuple[Obstacle, ...]
    walls: tuple[Obstacle, ...]
    pillars: tuple[Obstacle, ...]
    line_segments: np.ndarray
    aisle: tuple[float, float, float, float]
    bounds: tuple[float, float, float, float]
    row_y: tuple[tuple[float, float], ...]  # (y_min, y_max) of each row's slots
    reverse_in: bool = True
    spawn_scale: float = 1.0

    @property
    def kind(self) -> str:
        return self.config.kind

    @property
    def name(self) -> str:
        return self.config.name

    def slot_by_label(self, label: str | int) -> Slot:
        """Look a slot up by command-line name: ``K`` (target 0-15), ``HK`` (held-out) or ``rRcCC``."""
        s = str(label).strip()
        for slot in self.slots:
            if slot.label.lower() == s.lower() or slot.name == s:
                return slot
        nt, nh = len(self.target_slots), len(self.heldout_slots)
        raise UserError(f"unknown slot {label!r} in lot {self.config.name}: use 0-{nt - 1} for target slots or "
                        f"H0-H{nh - 1} for held-out slots")

    @property
    def target_slots(self) -> tuple[Slot, ...]:
        return tuple(sorted((s for s in self.slots if s.target_index is not None), key=lambda s: s.target_index))

    @property
    def heldout_slots(self) -> tuple[Slot, ...]:
        return tuple(sorted((s for s in self.slots if s.heldout_index is not None), key=lambda s: s.heldout_index))

    @property
    def static(self) -> tuple[Obstacle, ...]:
        """Every collidable part of the lot itself (curbs, walls, pillars)."""
        return self.curbs + self.walls + self.pillars




_GREY = (0.72, 0.71, 0.68)
_CURB = (0.62, 0.62, 0.6)


@dataclass(frozen=True)
class _Rows:
    """The rows of a lot, south to north: ``ys`` their (y_min, y_max), ``yaw`` the reverse-in heading of
    their slots, ``barriers`` the (y_min, y_max) of the medians / kerbs / walls behind them, ``aisle_rows``
    the indices of the rows south and north of the access aisle (one for a one-row parallel lot), ``y_max``
    the inner face of the north wall."""

    ys: tuple[tuple[float, float], ...]
    yaw: tuple[float, ...]
    barriers: tuple[tuple[float, float], ...]
    aisle_rows: tuple[int, ...]
    aisle_y: tuple[float, float]
    y_max: float


def _row_height(cfg: LotConfig) -> float:
    """The rows' extent across the aisle [m]."""
    if cfg.kind == "parallel":
        return cfg.slot_width
    if cfg.kind == "angled":
        return cfg.slot_depth * math.sin(cfg.slot_angle) + cfg.slot_width * math.cos(cfg.slot_angle)
    return cfg.slot_depth


def _layout_rows(cfg: LotConfig) -> _Rows:
    d, m = _row_height(cfg), cfg.median_width
    south, north = -math.pi / 2, math.pi / 2  # mouths of bay rows
    if cfg.kind == "angled":
        south, north = cfg.slot_angle - math.pi, math.pi - cfg.slot_angle
    elif cfg.kind == "parallel":
        south = north = 0.0
    ys: list[tuple[float, float]] = []
    if cfg.n_rows == 4:  # outer lane | row (S) | median | row (N) | aisle | row (S) | median | row (N) | outer lane
        y = cfg.outer_lane_width
        for gap in (cfg.median_width, cfg.aisle_width, cfg.median_width, 0.0):
            ys.append((y, y + d)); y += d + gap
        y_max = y + cfg.outer_lane_width
        return _Rows(tuple(ys), (south, north, south, north), ((ys[0][1], ys[1][0]), (ys[2][1], ys[3][0])), (1, 2),
                     (ys[1][1], ys[2][0]), y_max)
    y = cfg.outer_lane_width + m
    if cfg.n_rows == 2:  # outer lane | median | row (N) | aisle | row (S) | median | outer lane
        ys.append((y, y + d)); y += d + cfg.aisle_width
        ys.append((y, y + d)); y += d
        barriers = ((ys[0][0] - m, ys[0][0]), (y, y + m))
        return _Rows(tuple(ys), (north, south), barriers, (0, 1), (ys[0][1], ys[1][0]), y + m + cfg.outer_lane_width)
    ys.append((y, y + d)); y += d + cfg.aisle_width  # one parallel row: sidewalk | kerb | row | lane | kerb | sidewalk
    return _Rows(tuple(ys), (north,), ((ys[0][0] - m, ys[0][0]), (y, y + m)), (0,), (ys[0][1], y),
                 y + m + cfg.outer_lane_width)


def _column_x(cfg: LotConfig, x0: float) -> tuple[list[float], list[float], float]:
    """Slot centre x of every column, the x of every painted divider line (at mid-row for angled
    slots) and the rows' east end."""
    p, n = cfg.slot_pitch, cfg.n_cols
    if cfg.kind == "angled":
        along = p / math.sin(cfg.slot_angle)
        off = _row_height(cfg) / 2 / math.tan(cfg.slot_angle)
        centres = [x0 + off + (c + 0.5) * along for c in range(n)]
        return centres, [x0 + off + c * along for c in range(n + 1)], x0 + 2 * off + n * along
    if cfg.kind == "garage":
        g = cfg.pillar_gap
        centres = [x0 + (c + 0.5) * p + (c // 2) * g for c in range(n)]
        lines = sorted({round(x0 + k * (2 * p + g) + j * p, 9) for k in range(n // 2) for j in range(3)})
        return centres, lines, x0 + n * p + (n // 2 - 1) * g
    return [x0 + (c + 0.5) * p for c in range(n)], [x0 + c * p for c in range(n + 1)], x0 + cfg.row_length


def _slot_roles(cfg: LotConfig, rows: _Rows) -> dict[tuple[int, int], tuple[int | None, int | None]]:
    """(row, col) -> (target index, held-out index) of the aisle-facing slots."""
    roles: dict[tuple[int, int], tuple[int | None, int | None]] = {}
    nt = nh = 0
    for k, row in enumerate(rows.aisle_rows):
        for col in range(cfg.n_cols):
            if (col + cfg.target_offset + k) % 2 == 1:
                roles[(row, col)] = (nt, None); nt += 1
            else:
                roles[(row, col)] = (None, nh); nh += 1
    return roles


def _slots(cfg: LotConfig, rows: _Rows, centres: list[float], aisle_c: float) -> list[Slot]:
    roles = _slot_roles(cfg, rows)
    shear_k = 0.0
    slots = []
    for row, (lo, hi) in enumerate(rows.ys):
        yaw = rows.yaw[row]
        mouth = 0.0
        if cfg.kind == "angled":
            shear_k = -math.cos(yaw) / math.sin(yaw)
        elif cfg.kind == "parallel":
            mouth = math.pi / 2 if (lo + hi) / 2 < aisle_c else -math.pi / 2
        for col in range(cfg.n_cols):
            target, heldout = roles.get((row, col), (None, None))
            x, y = centres[col], (lo + hi) / 2
            bx = x
            if cfg.kind == "angled":
                bx = x + (hi - lo) / 2 * math.cos(yaw) / math.sin(cfg.slot_angle) - ANGLED_SPAWN_LEAD
            slots.append(Slot(
                index=row * cfg.n_cols + col, name=f"r{row}c{col:02d}", row=row, col=col, x=x, y=y, yaw=yaw,
                width=cfg.slot_width, depth=cfg.slot_depth, target_index=target, heldout_index=heldout,
                shear=shear_k, mouth=mouth, spawn_base=(bx, aisle_c, 0.0)))
    return slots


def _walls(cfg: LotConfig, x_max: float, y_max: float) -> tuple[Obstacle, ...]:
    t = cfg.wall_thickness
    return (
        Obstacle("wall_s", "wall", x_max / 2, -t / 2, 0.0, x_max + 2 * t, t, cfg.wall_height, color=_GREY),
        Obstacle("wall_n", "wall", x_max / 2, y_max + t / 2, 0.0, x_max + 2 * t, t, cfg.wall_height, color=_GREY),
        Obstacle("wall_w", "wall", -t / 2, y_max / 2, math.pi / 2, y_max, t, cfg.wall_height, color=_GREY),
        Obstacle("wall_e", "wall", x_max + t / 2, y_max / 2, math.pi / 2, y_max, t, cfg.wall_height, color=_GREY),
    )


def _barriers(cfg: LotConfig, rows: _Rows, x0: float, x1: float) -> tuple[list[Obstacle], list[Obstacle]]:
    """The medians behind the rows: curbs (kerbs of a parallel lot), or walls in a garage."""
    curbs, walls = [], []
    for i, (lo, hi) in enumerate(rows.barriers):
        if hi - lo <= 0:
            continue
        if cfg.kind == "garage":
            walls.append(Obstacle(f"wall_m{i}", "wall", (x0 + x1) / 2, (lo + hi) / 2, 0.0, x1 - x0, hi - lo,
                                  cfg.wall_height, color=_GREY))
        else:
            curbs.append(Obstacle(f"curb{i}", "curb", (x0 + x1) / 2, (lo + hi) / 2, 0.0, x1 - x0, hi - lo,
                                  cfg.curb_height, color=_CURB))
    return curbs, walls


def _pillars(cfg: LotConfig, rows: _Rows, x_max: float, y_max: float, lines: list[float]) -> list[Obstacle]:
    """Pillars along the long walls every ``pillar_spacing``, and a garage's pillars between slot pairs
    (in the back half of each row)."""
    pillars = []
    p = cfg.pillar_size
    if cfg.pillar_spacing > 0:
        n_p = max(1, int(x_max // cfg.pillar_spacing))
        for k in range(1, n_p):
            px = k * x_max / n_p
            pillars.append(Obstacle(f"pillar_s{k}", "pillar", px, p / 2, 0.0, p, p, cfg.wall_height, color=_GREY))
            pillars.append(Obstacle(f"pillar_n{k}", "pillar", px, y_max - p / 2, 0.0, p, p, cfg.wall_height, color=_GREY))
    if cfg.kind == "garage":
        gaps = [(lines[3 * k + 2] + lines[3 * k + 3]) / 2 for k in range(cfg.n_cols // 2 - 1)]
        for row, (lo, hi) in enumerate(rows.ys):
            back_y = lo + p / 2 + 0.25 if rows.yaw[row] > 0 else hi - p / 2 - 0.25
            for k, gx in enumerate(gaps):
                pillars.append(Obstacle(f"pillar_r{row}g{k}", "pillar", gx, back_y, 0.0, p, p, cfg.wall_height,
                                        color=_GREY))
    return pillars


def _lines(cfg: LotConfig, rows: _Rows, lines: list[float], x0: float, x1: float) -> np.ndarray:
    """(M, 2, 2) painted centrelines: the dividers between slots and each row's back line (the
    lane-side edge for parallel rows, whose back is the kerb)."""
    segs = []
    for row, (lo, hi) in enumerate(rows.ys):
        yaw = rows.yaw[row]
        if cfg.kind == "angled":
            half = (hi - lo) / 2 / math.sin(cfg.slot_angle)
            dx, dy = half * math.cos(yaw), half * math.sin(yaw)
            ym = (lo + hi) / 2
            segs += [((lx - dx, ym - dy), (lx + dx, ym + dy)) for lx in lines]
        else:
            segs += [((lx, lo), (lx, hi)) for lx in lines]
        if cfg.kind == "parallel":
            edge = hi if (lo + hi) / 2 < (rows.aisle_y[0] + rows.aisle_y[1]) / 2 else lo
        else:
            edge = lo if math.sin(yaw) > 0 else hi  # the closed side of the row
        segs.append(((x0, edge), (x1, edge)))
    return np.asarray(segs, dtype=float)


def build_lot(cfg: LotConfig | None = None) -> Lot:
    """Lay the lot out from its config (deterministic: nothing random here). A layout whose slots
    overlap each other or the lot's obstacles is a :class:`parksim.errors.LotError`."""
    cfg = cfg or LotConfig()
    x0 = cfg.end_lane_length
    rows = _layout_rows(cfg)
    centres, lines, x1 = _column_x(cfg, x0)
    x_max = x1 + cfg.end_lane_length
    aisle = (0.0, rows.aisle_y[0], x_max, rows.aisle_y[1])
    slots = _slots(cfg, rows, centres, (aisle[1] + aisle[3]) / 2)
    curbs, median_walls = _barriers(cfg, rows, x0, x1)
    walls = _walls(cfg, x_max, rows.y_max) + tuple(median_walls)
    pillars = _pillars(cfg, rows, x_max, rows.y_max, lines)
    scale = min(1.0, (cfg.aisle_width / 2 - SPAWN_MARGIN) / 1.0)
    lot = Lot(cfg, tuple(slots), tuple(curbs), walls, tuple(pillars), _lines(cfg, rows, lines, x0, x1),
              aisle, (0.0, 0.0, x_max, rows.y_max), rows.ys, cfg.kind != "angled", max(scale, 0.0))
    check_layout(lot)
    return lot


def check_layout(lot: Lot) -> None:
    """Raise :class:`parksim.errors.LotError` naming the field to blame when two slots overlap or a
    slot overlaps a curb, kerb, wall or pillar (touching is allowed)."""
    import shapely

    polys = shapely.polygons([s.corners() for s in lot.slots])
    statics = lot.static
    obs = shapely.polygons([o.corners() for o in statics])
    tree = shapely.STRtree(np.concatenate([polys, obs]))
    a, b = tree.query(polys, predicate="intersects")
    for i, j in zip(a.tolist(), b.tolist(), strict=True):
        if j <= i or shapely.area(shapely.intersection(polys[i], tree.geometries[j])) < 1e-9:
            continue
        s = lot.slots[i]
        if j < len(polys):
            raise LotError(f"lot slot_pitch = {lot.config.slot_pitch:g}: slots {s.name} and {lot.slots[j].name} overlap")
        ob = statics[j - len(polys)]
        field = {"pillar": "pillar_size", "curb": "median_width"}.get(ob.kind, "outer_lane_width")
        raise LotError(f"lot {field} = {getattr(lot.config, field):g}: slot {s.name} overlaps {ob.id}")
