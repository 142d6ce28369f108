"""The follower's safety layer: stop short of what the depth cameras see in the car's way.

A learned planner's error in the first metre of its path is what ends most closed-loop tasks in a
collision: a first forward shot that runs on into the row across the aisle, a reverse that clips the
neighbour of the slot. A real car has parking sensors and automatic emergency braking beneath its
planner; the guard is that layer, built only from what the car itself senses -- the depth images of its
four cameras, never the map:

* :func:`obstacle_points`: every ``stride``-th pixel of each depth image back-projected through the
  camera's calibration into ``base_link``, kept where it stands ``z_min``..``z_max`` above the ground (the
  lot is flat: a curb, 0.15 m, is an obstacle, a painted line is not) and within ``max_range``; the
  car's own body, which the cameras see, is removed by its static self-mask (the renderer's ego class,
  what a real rig knows from calibration), then thinned to one point per ``cell`` metres.
* :class:`SensedMap`: those points kept in ``map`` for the last ``memory`` ticks -- the cameras cannot
  see beside the car's corners, where a reverse turn swings the front into the next car.
* :func:`guard_segment`: the followed segment's swept footprint, inflated by ``margin``, checked against
  those points along the path up to its stop point (an open end: the path plus the stretch the follower
  drives beyond it, straight on); the stop point moves back to ``backoff`` before the first pose that
  would touch one. A point already inside the inflated footprint where the car stands is judged against
  the bare body instead (the car may still move away from it). The tracker's own braking curve then
  comes to rest there, as at any planned stop; the planner plans afresh from where the car stands.

Every setting is a field of :class:`GuardParams` (``FollowerConfig.guard``); the ``default`` follower
has the guard on, ``basic`` has it off. It changes what the planner's errors cost, not the planner.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
from scipy.spatial import cKDTree

from model.closed_loop.control import DEFAULT_PATH, PathParams, Segment
from parksim.config import VehicleConfig

EGO_CLASS = 6  # parksim.render.scene_mesh.EGO: the car's own body in its cameras (the static self-mask)


@dataclass(frozen=True)
class GuardParams:
    """The guard's settings. ``enabled``; ``margin`` [m]: the footprint's inflation (below the expert's
    clearance, so its paths pass); ``backoff`` [m]: the stop point lies this far before the first pose that
    touches a point; ``stride`` [px]: every stride-th row and column of each depth image; ``cell`` [m]:
    the sensed points are thinned to one per cell of this size; ``z_min``, ``z_max`` [m]: the heights above
    the ground of obstacle points; ``max_range`` [m]: depth beyond this is ignored; ``memory``: policy
    ticks of sensed points remembered (:class:`SensedMap`)."""

    enabled: bool = True
    margin: float = 0.10
    backoff: float = 0.05
    stride: int = 4
    cell: float = 0.05
    z_min: float = 0.05
    z_max: float = 2.5
    max_range: float = 10.0
    memory: int = 25


DEFAULT_GUARD = GuardParams()


def obstacle_points(cameras: dict, calibration: dict, g: GuardParams = DEFAULT_GUARD) -> np.ndarray:
    """Obstacle points (N, 2) x, y [m] in ``base_link`` from the cameras' depth images (``g``: the
    sampling stride, heights, range and thinning cell).

    ``cameras``: name -> a view with ``depth`` (H, W) float32 optical-frame z [m] (``inf``: sky) and
    ``semantic`` (H, W) uint8 (used only for the ego self-mask); ``calibration``: name -> an object with
    ``K`` (3, 3) and ``T_base_cam`` (4, 4, optical -> ``base_link``) for images of that size."""
    stride = g.stride
    out = []
    for name, view in cameras.items():
        cal = calibration[name]
        z = np.asarray(view.depth)[::stride, ::stride].astype(np.float64)
        h, w = np.asarray(view.depth).shape
        v, u = np.mgrid[0:h:stride, 0:w:stride].astype(np.float64)
        keep = np.isfinite(z) & (z > 0) & (z < g.max_range)
        sem = getattr(view, "semantic", None)
        if sem is not None:
            keep &= np.asarray(sem)[::stride, ::stride] != EGO_CLASS
        K = np.asarray(cal.K, dtype=np.float64)
        zk, uk, vk = z[keep], u[keep], v[keep]
        pc = np.stack([(uk - K[0, 2]) / K[0, 0] * zk, (vk - K[1, 2]) / K[1, 1] * zk, zk])  # (3, n) optical
        T = np.asarray(cal.T_base_cam, dtype=np.float64)
        pb = T[:3, :3] @ pc + T[:3, 3:4]
        out.append(pb[:2, (pb[2] >= g.z_min) & (pb[2] <= g.z_max)].T)
    return thin(np.concatenate(out) if out else np.zeros((0, 2)), g.cell)


def _inside(points_local: np.ndarray, front: float, rear: float, half_w: float) -> np.ndarray:
    """(P, N) points ``points_local`` (P, N, 2) inside the rectangle x in [rear, front], |y| <= half_w."""
    x, y = points_local[..., 0], points_local[..., 1]
    return (x >= rear) & (x <= front) & (np.abs(y) <= half_w)


def _local(points_map: np.ndarray, poses: np.ndarray) -> np.ndarray:
    """points (N, 2) in map -> (P, N, 2) in the frames of the rear-axle ``poses`` (P, 3)."""
    d = points_map[None, :, :] - poses[:, None, :2]
    c, s = np.cos(poses[:, 2])[:, None], np.sin(poses[:, 2])[:, None]
    return np.stack([c * d[..., 0] + s * d[..., 1], -s * d[..., 0] + c * d[..., 1]], axis=-1)


def _first_move(poses: np.ndarray, direction: int) -> int:
    """Index of the first pose of ``poses`` (P, 3, the segment from the car on) the car reaches by moving
    in ``direction``: a run that begins behind the car (a planned cusp the car has stopped short of) makes
    the path hook out the wrong way first, which the tracker, projecting the car onto the path, never
    drives -- the hook's poses are passed over until the path is back level with the car."""
    h = poses[0, 2] + (math.pi if direction < 0 else 0.0)
    ax = (poses[:, 0] - poses[0, 0]) * math.cos(h) + (poses[:, 1] - poses[0, 1]) * math.sin(h)
    k = int(np.argmin(ax))
    if ax[k] > -0.01:
        return 1
    back = np.flatnonzero(ax[k:] >= 0.0)
    return k + int(back[0]) if len(back) else len(poses)


def to_map(points_base: np.ndarray, pose_map) -> np.ndarray:
    """Points (N, 2) in ``base_link`` of the rear-axle ``pose_map`` (x, y, yaw) -> (N, 2) in ``map``."""
    x, y, yaw = (float(v) for v in pose_map)
    c, s = math.cos(yaw), math.sin(yaw)
    return np.column_stack([x + c * points_base[:, 0] - s * points_base[:, 1],
                            y + s * points_base[:, 0] + c * points_base[:, 1]])


class SensedMap:
    """The guard's short memory of what the cameras saw: the obstacle points of the last ``ticks`` policy
    ticks in ``map`` (the lot is static, and the car knows its own motion), thinned to one per ``cell``
    [m]. The cameras cannot see beside the front and rear corners; a car the cameras saw a moment ago, now
    in that blind spot, is still there."""

    def __init__(self, ticks: int = DEFAULT_GUARD.memory, cell: float = DEFAULT_GUARD.cell):
        self.ticks, self.cell = int(ticks), float(cell)
        self._frames: list[np.ndarray] = []

    def add(self, points_map: np.ndarray) -> np.ndarray:
        """Remember this tick's points (N, 2, map); returns every remembered point (M, 2, map)."""
        self._frames = (self._frames + [np.asarray(points_map, dtype=np.float64)])[-self.ticks:]
        return thin(np.concatenate(self._frames), self.cell)


def thin(points: np.ndarray, cell: float) -> np.ndarray:
    """The first point (in order) of each ``cell`` x ``cell`` square that ``points`` (N, 2) [m] fall in."""
    if not len(points) or cell <= 0:
        return points
    ij = np.floor(points / cell).astype(np.int64)
    _, first = np.unique(ij[:, 0] * (1 << 32) + ij[:, 1], return_index=True)  # one int64 key per cell
    return points[np.sort(first)]


def guard_segment(seg: Segment | None, points_map: np.ndarray, vcfg: VehicleConfig, g: GuardParams = DEFAULT_GUARD,
                  p: PathParams = DEFAULT_PATH) -> Segment | None:
    """``seg`` with its stop point moved back before the first pose of its swept footprint (inflated by
    ``g.margin`` [m]) that holds one of ``points_map`` (N, 2, ``map``); ``seg`` unchanged when the way is
    clear (or None: stand). ``p``: the path layer's settings (the stretch driven past an open end, the
    path's spacing)."""
    if seg is None or not len(points_map):
        return seg
    ref = seg.ref
    pts = np.asarray(points_map, dtype=np.float64)
    poses, ss = np.asarray(ref.poses, dtype=np.float64), np.asarray(ref.s, dtype=np.float64)
    margin, ds = g.margin, p.resample_ds
    end = min(seg.stop_s, float(ss[-1]) + p.open_end_extra)
    if end > ss[-1] + 1e-9:  # an open end: the follower drives on straight beyond the path
        extra = np.arange(ds, end - ss[-1] + 1e-9, ds)
        h = poses[-1, 2] + (math.pi if ref.direction < 0 else 0.0)  # the travel heading
        tail = np.column_stack([poses[-1, 0] + extra * math.cos(h), poses[-1, 1] + extra * math.sin(h),
                                np.full(len(extra), poses[-1, 2])])
        poses, ss = np.vstack([poses, tail]), np.concatenate([ss, ss[-1] + extra])
    sel = ss <= end + 1e-9
    poses, ss = poses[sel], ss[sel]
    front, rear, hw = vcfg.length - vcfg.rear_overhang, -vcfg.rear_overhang, vcfg.width / 2
    here = _local(pts, poses[:1])
    body = _inside(here, front, rear, hw)[0]  # under the car: no obstacle (self-mask edges), dropped
    pts, here = pts[~body], here[:, ~body]
    near = _inside(here, front + margin, rear - margin, hw + margin)[0]  # within the margin already
    # only points a reach of the path can touch: a cheap bound before the (P, N) test
    reach = math.hypot(front + margin, hw + margin) + float(ss[-1] - ss[0]) + 0.5
    close = np.hypot(*(pts - poses[0, :2]).T) <= reach
    if close.any():
        # and of those only the ones within a footprint's reach of some pose of the path (a point farther
        # from every rear axle than the inflated footprint's farthest corner lies in no footprint): the same
        # hits, from a (P, N) test over a fraction of the points
        corner = math.hypot(max(front, -rear) + margin, hw + margin)
        d, _ = cKDTree(poses[:, :2]).query(pts[close], distance_upper_bound=corner + 1e-9)
        close[np.flatnonzero(close)[~np.isfinite(d)]] = False
    if not close.any():
        return seg
    loc = _local(pts[close], poses)
    hit = np.where(near[close][None, :], _inside(loc, front, rear, hw),
                   _inside(loc, front + margin, rear - margin, hw + margin)).any(axis=1)
    hit[:_first_move(poses, ref.direction)] = False  # where the car stands now, and a hook behind it, are no move
    if not hit.any():
        return seg
    s_hit = float(ss[int(np.argmax(hit))])
    stop = max(0.0, s_hit - g.backoff - ds)
    return replace(seg, stop_s=min(seg.stop_s, stop)) if stop < seg.stop_s else seg
