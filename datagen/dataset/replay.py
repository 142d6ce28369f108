"""``parksim replay``: a video (or one still) of an episode file, and its summary.

Each video frame: the 2 x 2 camera mosaic (front, left / right, rear; 800 x 600) beside a
600 x 600 top-down view of the lot around the manoeuvre — parked cars and curbs, the target slot
and goal footprint, the whole trajectory coloured by motion state (forward green, reverse orange,
stationary grey), the gear-shift points (numbered magenta rings), the ego footprint at this
frame — and a HUD (time, speed, gear, steering angle, motion label, shot, valid slice).
Video: H.264 mp4 (:class:`parksim.video.VideoWriter`: plays in browsers) at the recording rate
(real time). Drawn with OpenCV.

Without ``--out`` (``--png``) the video (still) goes to the current working directory, named after
the episode (:func:`default_video`, :func:`default_still`), never beside the episode: a dataset's
``episodes/`` folder holds only episode files.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import cv2
import numpy as np

from datagen.dataset import schema as S
from datagen.dataset.frames import Frame, FrameTable
from datagen.dataset.reader import EpisodeReader
from parksim.errors import UserError, check_out_file, writing
from parksim.footprint import center_offset
from parksim.topdown import TopDownView
from parksim.vehicle import Gear
from parksim.video import VIDEO_FORMATS, VideoWriter

TILE_W, TILE_H = S.IMAGE_WIDTH, S.IMAGE_HEIGHT
VIEW = 600  # top-down view, pixels square
HUD_H = 96  # the HUD band at the top of the top-down view
MOSAIC = (("front", "left"), ("right", "rear"))
MOTION_BGR = {1: (60, 180, 60), -1: (0, 140, 255), 0: (150, 150, 150)}
GEAR_NAMES = {int(g): g.name for g in Gear}
_FONT = cv2.FONT_HERSHEY_SIMPLEX


class TopDown:
    """The static top-down background of an episode and the map -> pixel transform."""

    def __init__(self, ep: EpisodeReader, tl: FrameTable):
        task = ep.task
        self.vehicle = ep.scenario["vehicle"]
        pts = np.vstack([tl.pose[:, :2], task["slot_corners"]])
        lo, hi = pts.min(0) - 5.0, pts.max(0) + 5.0
        span = float(max(hi - lo))
        self.c = (lo + hi) / 2
        self.scale = (VIEW - HUD_H) / span  # px per metre (the map sits below the HUD)
        self.view = TopDownView(self.c, self.scale, VIEW / 2, (VIEW + HUD_H) / 2)
        img = np.full((VIEW, VIEW, 3), (205, 207, 207), np.uint8)
        for ob in ep.obstacles:
            col = {"car": (110, 110, 120), "curb": (150, 158, 158), "wall": (90, 90, 90), "pillar": (64, 64, 64), "clutter": (224, 112, 26)}.get(ob["kind"], (120, 120, 120))
            self.view.box(img, ob["x"], ob["y"], ob["yaw"], ob["length"], ob["width"], col, edge=(40, 40, 40))
        self.view.outline(img, task["slot_corners"], (40, 200, 40), 2)
        self.view.outline(img, self.footprint(task["goal"]), (40, 200, 40), 1)
        p = self.px(tl.pose[:, :2])
        for i in range(len(p) - 1):
            cv2.line(img, tuple(p[i]), tuple(p[i + 1]), MOTION_BGR[int(tl.motion[i + 1])], 2, cv2.LINE_AA)
        for k, i in enumerate(np.flatnonzero(tl.shift), start=1):
            cv2.circle(img, tuple(p[i]), 7, (200, 0, 200), 2, cv2.LINE_AA)
            cv2.putText(img, str(k), (int(p[i][0]) + 8, int(p[i][1]) - 8), _FONT, 0.45, (200, 0, 200), 1, cv2.LINE_AA)
        cv2.circle(img, tuple(p[0]), 5, (200, 80, 0), -1, cv2.LINE_AA)
        bar = 5.0 * self.scale
        cv2.line(img, (12, VIEW - 14), (12 + int(bar), VIEW - 14), (0, 0, 0), 2)
        cv2.putText(img, "5 m", (14, VIEW - 20), _FONT, 0.4, (0, 0, 0), 1, cv2.LINE_AA)
        lot = ep.lot()
        label = f"lot {lot.name} ({lot.kind}), look {ep.visual().name}"
        (w, _), _ = cv2.getTextSize(label, _FONT, 0.45, 1)
        cv2.putText(img, label, (VIEW - w - 10, VIEW - 14), _FONT, 0.45, (0, 0, 0), 1, cv2.LINE_AA)
        self.background = img

    def px(self, xy) -> np.ndarray:
        """(N, 2) map metres -> (N, 2) int32 pixels (x right, y up on screen)."""
        return self.view.px(xy)

    def footprint(self, pose) -> np.ndarray:
        """(4, 2) ego footprint [m, map] at the rear-axle ``pose`` (x, y, yaw)."""
        v = self.vehicle
        return TopDownView.ego_corners(pose, v["length"], v["width"], center_offset(v["length"], v["rear_overhang"]))


def compose(td: TopDown, tl: FrameTable, fr: Frame, n_shots: int) -> np.ndarray:
    """(600, 1400, 3) BGR video frame for frame ``fr``."""
    i = fr.index
    mosaic = np.zeros((2 * TILE_H, 2 * TILE_W, 3), np.uint8)
    for r, row in enumerate(MOSAIC):
        for c, cam in enumerate(row):
            tile = mosaic[r * TILE_H:(r + 1) * TILE_H, c * TILE_W:(c + 1) * TILE_W]
            if cam in fr.rgb:
                tile[:] = cv2.cvtColor(fr.rgb[cam], cv2.COLOR_RGB2BGR)
            else:
                cv2.putText(tile, "no image", (140, 150), _FONT, 0.8, (200, 200, 200), 2, cv2.LINE_AA)
            cv2.putText(tile, cam, (8, 22), _FONT, 0.6, (0, 0, 0), 3, cv2.LINE_AA)
            cv2.putText(tile, cam, (8, 22), _FONT, 0.6, (255, 255, 255), 1, cv2.LINE_AA)
    view = td.background.copy()
    td.view.fill(view, td.footprint(tl.pose[i]), (200, 120, 30), edge=(0, 0, 0))
    x, y, yaw = tl.pose[i]
    tip = td.px([[x + 3.6 * math.cos(yaw), y + 3.6 * math.sin(yaw)]])[0]
    cv2.line(view, tuple(td.px([[x, y]])[0]), tuple(tip), (255, 255, 255), 1, cv2.LINE_AA)
    motion = {1: "forward", -1: "reverse", 0: "stationary"}[int(tl.motion[i])]
    hud = [f"t {tl.t[i]:6.1f} s   frame {i}/{len(tl) - 1}",
           f"speed {tl.speed[i] * 3.6:+6.2f} km/h   gear {GEAR_NAMES.get(int(tl.gear[i]), '?')}",
           f"steer {math.degrees(tl.steer[i]):+6.1f} deg   {motion}",
           f"shot {int(tl.shot[i])}/{n_shots}" + ("   valid slice" if tl.valid[i] else "   outside slice")]
    cv2.rectangle(view, (0, 0), (VIEW, HUD_H), (255, 255, 255), -1)
    for k, line in enumerate(hud):
        cv2.putText(view, line, (8, 20 + 22 * k), _FONT, 0.55, (0, 0, 0), 1, cv2.LINE_AA)
    return np.hstack([mosaic, view])


def default_video(path: str | Path) -> Path:
    """The video ``parksim replay`` writes without ``--out``: ``<episode stem>.mp4`` in the current
    working directory."""
    return Path.cwd() / f"{Path(path).stem}.mp4"


def default_still(path: str | Path, frame: int) -> Path:
    """The still ``parksim replay --frame K`` writes without ``--png``: ``<episode stem>_frame<K>.png``
    in the current working directory."""
    return Path.cwd() / f"{Path(path).stem}_frame{frame}.png"


def replay(path: str, out: str | None = None, frame: int | None = None, png: str | None = None) -> str:
    """Write the replay video (``out``, default :func:`default_video`) or, with ``frame``, one PNG
    (``png``, default :func:`default_still`); returns the file written."""
    with EpisodeReader(path) as ep:
        tl = ep.timeline()
        td = TopDown(ep, tl)
        shots = int(ep.metadata.get("shots", 0))
        if frame is not None:
            if not 0 <= frame < ep.num_frames:
                raise UserError(f"--frame {frame} out of range: the episode has frames 0-{ep.num_frames - 1}")
            target = png or str(default_still(path, frame))
            check_out_file(target, "--png", (".png", ".jpg", ".jpeg"))
            for fr in ep.frames(images=True, depth=False):
                if fr.index == frame:
                    if not cv2.imwrite(target, compose(td, tl, fr, shots)):
                        raise UserError(f"cannot write {target}")
                    return target
            raise UserError(f"frame {frame} not found")  # pragma: no cover - num_frames was checked
        target = out or str(default_video(path))
        fps = float(ep.metadata.get("record_hz", 5.0))
        check_out_file(target, "--out", VIDEO_FORMATS)
        with writing(target, "--out"), VideoWriter(target, fps, channels="bgr") as vw:
            for fr in ep.frames(images=True, depth=False):
                vw.write(compose(td, tl, fr, shots))
        return target


def format_summary(ep: EpisodeReader) -> str:
    s = ep.summary()
    topics = s.pop("topics")
    lines = [f"{k:<15} {v}" for k, v in s.items()]
    lines.append("topics:")
    lines += [f"  {t:<28} {n} messages" for t, n in topics.items()]
    cfg = ep.metadata.get("config")
    if cfg:
        lines.append(f"config          {json.dumps(cfg, sort_keys=True)[:200]}...")
    return "\n".join(lines)


def cmd_replay(args) -> int:
    if args.png and args.frame is None:
        raise UserError("--png needs --frame K")
    if args.summary:
        with EpisodeReader(args.episode) as ep:
            print(format_summary(ep))
        return 0
    target = replay(args.episode, args.out, args.frame, args.png)
    print(f"wrote {target}")
    return 0
