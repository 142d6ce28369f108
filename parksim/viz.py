"""Top-down drawings of a scene with matplotlib (reads state only; used by CLI commands)."""

from __future__ import annotations

import math
from collections.abc import Iterable

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.patches import Polygon  # noqa: E402

from parksim.footprint import body_centre, footprint_corners  # noqa: E402
from parksim.tasks import Scene, Task, make_scene  # noqa: E402

KIND_COLORS = {"curb": "#9e9e96", "wall": "#5a5a5a", "pillar": "#404040", "clutter": "#e0701a"}


def draw_ego(ax, pose, scene: Scene, color="#1f77b4", alpha=0.9, label=None, zorder=5) -> None:
    """Draw the ego footprint at rear-axle ``pose`` (x, y, yaw) with a heading tick."""
    v = scene.config.vehicle
    x, y, yaw = (float(p) for p in pose)
    cx, cy = body_centre(x, y, yaw, v.center_offset)
    ax.add_patch(Polygon(footprint_corners(x, y, yaw, v.length, v.width, v.center_offset), closed=True, fc=color, ec="k",
                         lw=0.6, alpha=alpha, zorder=zorder, label=label))
    ax.plot([cx, cx + 0.45 * v.length * math.cos(yaw)], [cy, cy + 0.45 * v.length * math.sin(yaw)],
            color="w", lw=1.0, zorder=zorder + 1)


def draw_scene(ax, scene: Scene, *, show_targets: bool = True, show_ego: bool = True) -> None:
    """Lot, lines, parked cars, target slots (orange), the task's slot (red) and the ego."""
    lot = scene.lot
    x0, y0, x1, y1 = lot.bounds
    ax.add_patch(Polygon([(x0, y0), (x1, y0), (x1, y1), (x0, y1)], fc="#cfcfcb", ec="none", zorder=0))
    for seg in lot.line_segments:
        ax.plot(seg[:, 0], seg[:, 1], color="w", lw=0.8, zorder=1)
    if show_targets:
        for s in lot.target_slots:
            ax.add_patch(Polygon(s.corners(), closed=True, fc="none", ec="#ff8c00", lw=1.2, zorder=2))
            ax.text(s.x, s.y, s.label, ha="center", va="center", fontsize=6, color="#ff8c00", zorder=2)
    ax.add_patch(Polygon(scene.slot.corners(), closed=True, fc="#ff000030", ec="red", lw=1.8, zorder=3))
    for ob in scene.obstacles:
        col = ob.color if ob.kind == "car" else KIND_COLORS.get(ob.kind, "#777")
        ax.add_patch(Polygon(ob.corners(), closed=True, fc=col, ec="#222", lw=0.4, zorder=4))
    if show_ego:
        draw_ego(ax, scene.start.as_array(), scene, label="ego start")
        draw_ego(ax, scene.goal.as_array(), scene, color="#2ca02c", alpha=0.35, label="goal")
    ax.set_xlim(x0 - 1, x1 + 1)
    ax.set_ylim(y0 - 1, y1 + 1)
    ax.set_aspect("equal")
    ax.set_xlabel("map x [m]")
    ax.set_ylabel("map y [m]")


def spawn_grid_points(scene: Scene, seeds: Iterable[int] = (0,)) -> np.ndarray:
    """(M, 3) rear-axle start poses of every spawn cell of the scene's slot for ``seeds``."""
    pts = []
    for seed in seeds:
        for j in range(scene.config.spawn.n_cells):
            s = make_scene(Task(scene.task.slot, j, seed, scene.task.reverse_in), scene.config, scene.lot)
            pts.append(s.start.as_array())
    return np.asarray(pts)


def plot_lot(scene: Scene, out: str, *, title: str | None = None, paths=()) -> None:
    """Write a PNG of the lot with the whole spawn grid of the scene's slot (blue dots).

    ``paths`` is an iterable of ``(poses (N, >=3), color, label)`` drawn over the lot.
    """
    x0, y0, x1, y1 = scene.lot.bounds
    default = scene.lot.name == "town04_opt"
    fig, ax = plt.subplots(figsize=(12, 7) if default else (12, min(9.0, max(3.5, 11.0 * (y1 - y0 + 2) / (x1 - x0 + 2) + 1.2))),
                           dpi=130)
    draw_scene(ax, scene)
    grid = spawn_grid_points(scene)
    ax.scatter(*body_centre(grid[:, 0], grid[:, 1], grid[:, 2], scene.config.vehicle.center_offset), s=6, c="#1f3fff",
               zorder=6, label="spawn grid (body centres)")
    for poses, color, label in paths:
        poses = np.asarray(poses)
        ax.plot(poses[:, 0], poses[:, 1], color=color, lw=1.4, zorder=7, label=label)
    ax.legend(loc="upper right", fontsize=7)
    lot = "" if default else f"lot {scene.lot.name} ({scene.lot.kind}): "
    ax.set_title(title or f"{lot}target slot {scene.task.slot} ({scene.slot.name}), spawn {scene.task.spawn}, "
                          f"seed {scene.task.seed}")
    fig.tight_layout()
    fig.savefig(out)
    plt.close(fig)
