"""The parking lot: slots, painted lines, curbs, walls and pillars (all static, all plain data).

Layout in the ``map`` frame (x east along the rows, y north; origin at the inner south-west
corner of the walls), from south to north::

    south wall | outer lane | row 0 (mouths south) | median curb | row 1 (mouths north)
               | ACCESS AISLE | row 2 (mouths south) | median curb | row 3 (mouths north)
               | outer lane | north wall

End lanes of ``end_lane_length`` join the lanes at the west and east ends. Rows 1 and 2 face the
access aisle. Target slots (the 16 tasks): odd columns of row 1 (targets 0-7, west to east) and
even columns of row 2 (targets 8-15). The other 16 alternating aisle-facing slots are the held-out
set ``H0``-``H15`` in the same order (even columns of row 1, odd columns of row 2).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from parksim.config import LotConfig
from parksim.errors import UserError
from parksim.geometry import box_corners

N_ROWS = 4
N_TARGETS = LotConfig().n_targets  # target slots of the default lot (16)


@dataclass(frozen=True)
class Slot:
    """A perpendicular parking slot.

    ``(x, y)`` is the slot's centre in ``map``; ``yaw`` points out of the slot through its mouth
    (a car parked reverse-in has this heading). ``width`` x ``depth`` is the painted rectangle.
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

    @property
    def label(self) -> str:
        """The command-line name: ``"K"`` for target K, ``"HK"`` for held-out K, else the slot name."""
        if self.target_index is not None:
            return str(self.target_index)
        if self.heldout_index is not None:
            return f"H{self.heldout_index}"
        return self.name

    def corners(self) -> np.ndarray:
        """(4, 2) corners of the painted rectangle in ``map``."""
        return box_corners(self.x, self.y, self.yaw, self.depth, self.width)

    def mouth_center(self) -> np.ndarray:
        """(2,) the middle of the slot's open side."""
        return np.array([self.x + math.cos(self.yaw) * self.depth / 2, self.y + math.sin(self.yaw) * self.depth / 2])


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
    rows 1 and 2, extended through the end lanes; ``bounds`` the inner faces of the walls.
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

    def slot_by_label(self, label: str | int) -> Slot:
        """Look a slot up by command-line name: ``K`` (target 0-15), ``HK`` (held-out) or ``rRcCC``."""
        s = str(label).strip()
        for slot in self.slots:
            if slot.label.lower() == s.lower() or slot.name == s:
                return slot
        raise UserError(f"unknown slot {label!r}: use 0-15 for target slots or H0-H15 for held-out slots")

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


def build_lot(cfg: LotConfig | None = None) -> Lot:
    """Lay the lot out from its config (deterministic: nothing random here)."""
    cfg = cfg or LotConfig()
    x0 = cfg.end_lane_length
    x1 = x0 + cfg.row_length
    x_max = x1 + cfg.end_lane_length
    d = cfg.slot_depth
    # y extents of the rows, south to north
    ys: list[tuple[float, float]] = []
    y = cfg.outer_lane_width
    ys.append((y, y + d)); y += d + cfg.median_width
    ys.append((y, y + d)); y += d + cfg.aisle_width
    ys.append((y, y + d)); y += d + cfg.median_width
    ys.append((y, y + d)); y += d
    y_max = y + cfg.outer_lane_width
    mouth_yaw = (-math.pi / 2, math.pi / 2, -math.pi / 2, math.pi / 2)

    slots: list[Slot] = []
    n_half = cfg.n_cols // 2
    for row in range(N_ROWS):
        for col in range(cfg.n_cols):
            target = heldout = None
            if row == 1:
                target = col // 2 if col % 2 == 1 else None
                heldout = col // 2 if col % 2 == 0 else None
            elif row == 2:
                target = n_half + col // 2 if col % 2 == 0 else None
                heldout = n_half + col // 2 if col % 2 == 1 else None
            slots.append(Slot(
                index=row * cfg.n_cols + col, name=f"r{row}c{col:02d}", row=row, col=col,
                x=x0 + (col + 0.5) * cfg.slot_pitch, y=(ys[row][0] + ys[row][1]) / 2, yaw=mouth_yaw[row],
                width=cfg.slot_width, depth=d, target_index=target, heldout_index=heldout,
            ))

    curbs = []
    for i, (lo, hi) in enumerate(((ys[0][1], ys[1][0]), (ys[2][1], ys[3][0]))):
        curbs.append(Obstacle(f"curb{i}", "curb", (x0 + x1) / 2, (lo + hi) / 2, 0.0, x1 - x0, hi - lo,
                              cfg.curb_height, color=(0.62, 0.62, 0.6)))

    t = cfg.wall_thickness
    grey = (0.72, 0.71, 0.68)
    walls = (
        Obstacle("wall_s", "wall", x_max / 2, -t / 2, 0.0, x_max + 2 * t, t, cfg.wall_height, color=grey),
        Obstacle("wall_n", "wall", x_max / 2, y_max + t / 2, 0.0, x_max + 2 * t, t, cfg.wall_height, color=grey),
        Obstacle("wall_w", "wall", -t / 2, y_max / 2, math.pi / 2, y_max, t, cfg.wall_height, color=grey),
        Obstacle("wall_e", "wall", x_max + t / 2, y_max / 2, math.pi / 2, y_max, t, cfg.wall_height, color=grey),
    )

    pillars = []
    p = cfg.pillar_size
    n_p = max(1, int(x_max // cfg.pillar_spacing))
    for k in range(1, n_p):
        px = k * x_max / n_p
        pillars.append(Obstacle(f"pillar_s{k}", "pillar", px, p / 2, 0.0, p, p, cfg.wall_height, color=grey))
        pillars.append(Obstacle(f"pillar_n{k}", "pillar", px, y_max - p / 2, 0.0, p, p, cfg.wall_height, color=grey))

    segs = []
    for row in range(N_ROWS):
        lo, hi = ys[row]
        for col in range(cfg.n_cols + 1):
            lx = x0 + col * cfg.slot_pitch
            segs.append(((lx, lo), (lx, hi)))
        back = lo if mouth_yaw[row] > 0 else hi  # the closed side of the row
        segs.append(((x0, back), (x1, back)))
    aisle = (0.0, ys[1][1], x_max, ys[2][0])
    return Lot(cfg, tuple(slots), tuple(curbs), walls, tuple(pillars), np.asarray(segs, dtype=float),
               aisle, (0.0, 0.0, x_max, y_max), tuple(ys))
