"""Replays of closed-loop episodes: H.264 mp4 (:class:`parksim.video.VideoWriter`), the 2 x 2
camera mosaic beside a top-down view.

One frame per policy tick (5 frames per second of simulated time, so the video plays in real
time). The cameras are re-rendered from the recorded poses (the renderer is deterministic, so they
are the images the planner saw). The top-down view shows the lot around the target slot (32 m x
24 m, north up): parked cars in their colours, curbs and walls, the target slot (red) and goal
footprint (green outline), the driven trace, the ego (blue) and the plan made at that tick (green
dots forward, orange reverse).
"""

from __future__ import annotations

import cv2
import numpy as np

from parksim.render.mosaic import MOSAIC_LAYOUT
from parksim.topdown import TopDownView
from parksim.vehicle import Gear
from parksim.video import VideoWriter

VIEW_W, VIEW_H = 32.0, 24.0  # metres shown in the top-down view
PX_PER_M = 25.0


def _label(img: np.ndarray, text: str) -> np.ndarray:
    out = img.copy()
    cv2.rectangle(out, (0, 0), (8 + 11 * len(text), 24), (0, 0, 0), -1)
    cv2.putText(out, text, (5, 17), cv2.FONT_HERSHEY_SIMPLEX, 0.55, (255, 255, 255), 1, cv2.LINE_AA)
    return out


class TopDown:
    """A fixed map-frame window around the target slot; ``draw`` returns an RGB frame."""

    def __init__(self, scene):
        lot = scene.lot
        self.scene = scene
        self.cx = scene.slot.x
        self.cy = (lot.aisle[1] + lot.aisle[3]) / 2
        self.w, self.h = int(VIEW_W * PX_PER_M), int(VIEW_H * PX_PER_M)
        self.view = view = TopDownView((self.cx, self.cy), PX_PER_M, self.w / 2, self.h / 2)
        base = np.full((self.h, self.w, 3), (175, 175, 170), np.uint8)
        for seg in lot.line_segments:
            cv2.line(base, view.point(seg[0]), view.point(seg[1]), (255, 255, 255), 2, cv2.LINE_AA)
        view.outline(base, scene.slot.corners(), (220, 30, 30), 3)
        for ob in scene.obstacles:
            col = tuple(int(255 * c) for c in ob.color) if ob.kind == "car" else (110, 110, 105)
            view.fill(base, ob.corners(), col, edge=(30, 30, 30))
        view.outline(base, self.footprint(scene.goal.as_array()), (30, 160, 40), 2)
        self.base = base

    def px(self, p) -> tuple[int, int]:
        return self.view.point(p)

    def poly(self, pts) -> np.ndarray:
        return self.view.px(pts)

    def footprint(self, pose) -> np.ndarray:
        """(4, 2) ego footprint [m, map] at the rear-axle ``pose`` (x, y, yaw)."""
        v = self.scene.config.vehicle
        return TopDownView.ego_corners(pose, v.length, v.width, v.center_offset)

    def draw(self, poses: np.ndarray, plan_xy: np.ndarray, plan_motion: np.ndarray, text: list[str]) -> np.ndarray:
        img = self.base.copy()
        if len(poses) > 1:
            self.view.outline(img, poses[:, :2], (40, 70, 200), 2, closed=False)
        self.view.fill(img, self.footprint(poses[-1]), (40, 110, 230), edge=(0, 0, 0))
        for p, m in zip(plan_xy, plan_motion):
            cv2.circle(img, self.view.point(p), 3, (30, 200, 60) if m > 0 else (250, 140, 20), -1, cv2.LINE_AA)
        if text:
            cv2.rectangle(img, (0, 0), (max(12 * len(t) for t in text) + 16, 10 + 22 * len(text)), (0, 0, 0), -1)
        for i, line in enumerate(text):
            cv2.putText(img, line, (8, 22 + 22 * i), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (255, 255, 255), 1, cv2.LINE_AA)
        return img


def camera_grid(views: dict, gap: int = 4) -> np.ndarray:
    """2 x 2 labelled RGB mosaic (front | rear over left | right)."""
    rows = []
    for names in MOSAIC_LAYOUT:
        a, b = (_label(views[n].rgb, n) for n in names)
        rows.append(np.hstack([a, np.full((a.shape[0], gap, 3), 255, np.uint8), b]))
    return np.vstack([rows[0], np.full((gap, rows[0].shape[1], 3), 255, np.uint8), rows[1]])


def write_replay(path: str, scene, renderer, trace, result: dict, fps: float = 5.0) -> str:
    """Write the episode in ``trace`` (:class:`model.closed_loop.runner.Trace`) to ``path`` (H.264 mp4);
    returns ``path``."""
    top = TopDown(scene)
    gears = {int(g): g.name for g in Gear}
    poses = np.asarray(trace.pose, dtype=np.float64).reshape(-1, 3)
    with VideoWriter(path, fps, channels="rgb") as writer:
        for i in range(len(poses)):
            cams = camera_grid(renderer.render(poses[i]))
            text = [f"{result.get('policy')}  slot {scene.task.slot}  spawn {scene.task.spawn}  seed {scene.task.seed}",
                    f"t {trace.t[i]:5.1f} s   v {trace.v[i]:+.2f} m/s   gear {gears.get(trace.gear[i], '?')}",
                    f"outcome: {result['outcome']}"]
            td = top.draw(poses[:i + 1], trace.plan_xy[i], trace.plan_motion[i], text)
            td = cv2.resize(td, (int(round(td.shape[1] * cams.shape[0] / td.shape[0])), cams.shape[0]))
            writer.write(np.hstack([cams, np.full((cams.shape[0], 8, 3), 255, np.uint8), td]))
    return str(path)
