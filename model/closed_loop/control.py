"""From a planner's output to throttle, brake, steering and gear: the closed loop's tracking controller.

A policy (the trained planner, or the expert) hands over a :class:`LocalPlan` every policy period
(5 Hz): poses in ``base_link`` of that moment and a motion state (+1 forward / -1 reverse) per pose.
:func:`make_segment` keeps the plan's **first direction segment** -- the part up to the first change
of motion state -- as the path to follow, in ``map``; its end is a stop point (a cusp or the end of
the manoeuvre) unless the plan was cut by its horizon while still moving. :func:`track_step` then
drives one physics step with the expert's own tracking controller (:mod:`datagen.driving.controller`: the
rear-wheel feedback steering law, the speed profile that comes to rest at the stop point, rate-
limited pedals and wheel) and adds a **stop-and-shift**: when the segment's direction differs from
the gear, the car brakes to a standstill, stands ``shift_pause`` seconds (dialling in steering) and
changes gear before it drives on.

Rules where the planner's output is ambiguous (documented choices):

* near-waypoint motion: motion states are smoothed by a majority vote over 3 neighbours, so one
  stray waypoint does not make a cusp;
* a leading run shorter than ``min_segment`` followed by a run of the other direction is the rest
  of a cusp the car has already reached: it is skipped;
* a segment whose end lies behind the car in its own direction of travel (geometry and motion state
  disagree), or that is shorter than 5 cm, means "stand": the car holds on the brake;
* the path is the waypoints themselves, not re-anchored at the car (a path drawn from the car to the
  first waypoint would hide the car's offset from the plan from the feedback law);
* headings: the planner's yaw where it predicts one, else the path's tangent (central differences,
  turned by pi when reversing). Curvature is the steering curvature ``d(yaw)/ds * direction``,
  smoothed over ~0.5 m and clipped to the car's lock;
* the speed profile aims ``STOP_LEAD`` (5 cm) before the stop point, what the brake lag adds back.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from datagen.driving.controller import Hands, SegmentRef, hands_step, speed_reference, steer_target
from datagen.driving.drivers import DriverProfile, get_profile
from parksim.config import VehicleConfig
from parksim.geometry import pose_from_frame
from parksim.vehicle import Controls, Gear, VehicleState

RESAMPLE_DS = 0.1  # m, spacing of the followed path
MIN_PATH = 0.05  # m, shorter segments mean "stand"
OPEN_END_EXTRA = 3.0  # m added to an open segment's stop point (the horizon is no stop)
STOP_LEAD = 0.05  # m, the speed profile aims this much before the stop point (brake lag)


def tracking_profile(base: str = "steady") -> DriverProfile:
    """The expert's driver profile ``base`` with every human imprecision off (no jitter, hand noise,
    stop noise, early stops): the tracking controller's settings."""
    return replace(get_profile(base), name=f"{base}_tracker", jitter=0.0, steer_noise=0.0, stop_noise=0.0,
                   stop_early=0.0)


@dataclass(frozen=True)
class LocalPlan:
    """A policy's plan at one tick: ``poses`` (N, 3) x, y [m], yaw [rad, NaN = unknown] in ``base_link``
    of the tick's pose, ``motion`` (N,) int8 +1 / -1, ``open_end``: the last pose is where the planner's
    horizon ended while still moving (not a stop)."""

    poses: np.ndarray
    motion: np.ndarray
    open_end: bool = False

    @classmethod
    def hold(cls) -> "LocalPlan":
        return cls(np.zeros((0, 3)), np.zeros(0, np.int8), False)


def plan_from_prediction(waypoints: np.ndarray, motion: np.ndarray, valid: np.ndarray,
                         moving_step: float = 0.05) -> LocalPlan:
    """A :class:`model.predict.Prediction`'s arrays -> :class:`LocalPlan`: the valid prefix; the end is
    open when every waypoint is valid and the last step is longer than ``moving_step`` [m]."""
    valid = np.asarray(valid, dtype=bool)
    n = int(np.argmin(valid)) if not valid.all() else len(valid)  # the valid prefix (False from EOS on)
    wp = np.asarray(waypoints, dtype=np.float64)[:n]
    m = np.asarray(motion, dtype=np.int8)[:n]
    open_end = bool(n == len(valid) and n >= 2 and np.hypot(*(wp[-1, :2] - wp[-2, :2])) > moving_step)
    return LocalPlan(wp, m, open_end)


@dataclass(frozen=True)
class Segment:
    """The path to follow until the next policy tick: ``ref`` in ``map`` (see
    :class:`datagen.driving.controller.SegmentRef`), ``stop_s`` [m] where the car must stand (arc length)."""

    ref: SegmentRef
    stop_s: float

    @property
    def direction(self) -> int:
        return self.ref.direction


def _smooth_motion(m: np.ndarray) -> np.ndarray:
    m = np.where(np.asarray(m) >= 0, 1, -1).astype(np.int8)
    if len(m) < 3:
        return m
    p = np.concatenate([m[:1], m, m[-1:]]).astype(int)
    return np.where(p[:-2] + p[1:-1] + p[2:] >= 0, 1, -1).astype(np.int8)


def _runs(m: np.ndarray) -> list[tuple[int, int]]:
    """[first, last] index ranges of equal values."""
    cut = np.flatnonzero(m[1:] != m[:-1]) + 1
    b = [0, *cut.tolist(), len(m)]
    return [(b[i], b[i + 1] - 1) for i in range(len(b) - 1)]


def _headings(xy: np.ndarray, yaw: np.ndarray, direction: int) -> np.ndarray:
    """Unwrapped yaw per point: the given one where finite, else the path's tangent (central differences
    over the waypoints; row 0, the car, joins in only when there are fewer than 2 waypoints), turned by pi
    when reversing."""
    out = np.array(yaw, dtype=np.float64)
    if not np.isfinite(out).all():
        pts = xy[1:] if len(xy) > 2 else xy
        dx, dy = (np.gradient(pts[:, k]) for k in (0, 1))
        tangent = np.arctan2(dy, dx) + (math.pi if direction < 0 else 0.0)
        if len(xy) > 2:
            tangent = np.concatenate([[out[0] if math.isfinite(out[0]) else 0.0], tangent])
        out = np.where(np.isfinite(out), out, tangent)
    return np.unwrap(out)


def segment_path(plan: LocalPlan, min_segment: float = 0.15) -> tuple[int, np.ndarray, bool] | None:
    """The first direction segment of ``plan`` in ``base_link``: ``(direction, poses (K, 3), ends_in_stop)``,
    or None when the plan says stand (see the module rules)."""
    if len(plan.poses) == 0:
        return None
    m = _smooth_motion(plan.motion)
    runs = _runs(m)
    pts = np.vstack([np.zeros((1, 3)), plan.poses])  # row 0: the car now
    pts[0, 2] = 0.0
    i = 0
    while i + 1 < len(runs):
        a, b = runs[i]
        seg = pts[a:b + 2, :2]  # the run's points and the one before it
        if np.hypot(*np.diff(seg, axis=0).T).sum() >= min_segment:
            break
        i += 1
    a, b = runs[i]
    d = int(m[a])
    body = plan.poses[a:b + 1]
    xy = np.vstack([[0.0, 0.0], body[:, :2]])
    yaw = _headings(xy, np.concatenate([[0.0], body[:, 2]]), d)
    keep = np.concatenate([[True], np.hypot(*np.diff(xy, axis=0).T) > 1e-3])
    xy, yaw = xy[keep], yaw[keep]
    stops = i + 1 < len(runs) or not plan.open_end
    length = float(np.hypot(*np.diff(xy, axis=0).T).sum()) if len(xy) > 1 else 0.0
    if length < MIN_PATH or d * xy[-1, 0] <= 0.0:
        return None
    # the path is the planner's waypoints (not re-anchored at the car, so the controller sees the
    # car's offset from them); the car's own pose starts it only when fewer than two remain
    first = 1 if len(xy) > 2 else 0
    return d, np.column_stack([xy, yaw])[first:], stops


def _resample(poses: np.ndarray, ds: float) -> tuple[np.ndarray, np.ndarray]:
    s = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(poses[:, :2], axis=0).T))])
    n = max(2, int(math.ceil(s[-1] / ds)) + 1)
    t = np.linspace(0.0, s[-1], n)
    out = np.column_stack([np.interp(t, s, poses[:, k]) for k in range(3)])
    return out, t


def make_segment(plan: LocalPlan, pose_map, vcfg: VehicleConfig, min_segment: float = 0.15) -> Segment | None:
    """:func:`segment_path` turned into a followable :class:`Segment` in ``map`` (``pose_map``: the
    rear-axle pose at which the plan was made), or None to stand."""
    sp = segment_path(plan, min_segment)
    if sp is None:
        return None
    d, local, stops = sp
    dense, s = _resample(local, RESAMPLE_DS)
    k = d * np.gradient(dense[:, 2], s) if len(s) > 1 else np.zeros(len(s))
    w = min(5, len(k))
    k = np.convolve(np.pad(k, (w // 2, w - 1 - w // 2), mode="edge"), np.ones(w) / w, mode="valid")
    kmax = math.tan(vcfg.max_steer) / vcfg.wheelbase
    k = np.clip(k, -kmax, kmax)
    poses = pose_from_frame(dense, np.asarray(pose_map, dtype=np.float64))
    poses[:, 2] = np.unwrap(poses[:, 2])
    ref = SegmentRef(poses, s, k, np.arctan(vcfg.wheelbase * k), d)
    stop_s = ref.length if stops else ref.length + OPEN_END_EXTRA
    return Segment(ref, float(stop_s))


@dataclass(frozen=True)
class TrackerState:
    """The controller's memory: the hands (wheel and pedals), the requested ``gear``, the time stood
    still while shifting [s] and the projection row hint on the current segment."""

    hands: Hands = Hands(steer=0.0, brake=1.0)
    gear: Gear = Gear.P
    stand_t: float = 0.0
    row: int = 0


def track_step(ts: TrackerState, seg: Segment | None, vs: VehicleState, prof: DriverProfile, vcfg: VehicleConfig,
               dt: float, rng: np.random.Generator, shift_pause: float = 0.4) -> tuple[TrackerState, Controls]:
    """One physics step of the tracking controller: the new state and the :class:`Controls` to apply."""
    h = ts.hands
    stand_t = ts.stand_t + dt if vs.v == 0.0 else 0.0
    gear, row = ts.gear, ts.row
    if seg is None:
        h = hands_step(h, h.steer, 0.0, vs, prof, vcfg, dt, rng, hold=True)
    else:
        want = Gear.D if seg.direction > 0 else Gear.R
        delta, s, row, _, _ = steer_target(vs, seg.ref, ts.row, prof, vcfg)
        if vs.gear != want:  # stop and shift
            target = prof.dry_steer * delta if abs(vs.v) < 0.02 else h.steer
            h = hands_step(h, target, 0.0, vs, prof, vcfg, dt, rng, hold=True)
            if ts.stand_t >= shift_pause - 1e-9 and vs.v == 0.0:  # stood still that long before this step
                gear = want
        else:
            gear = want
            v_ref = speed_reference(seg.ref, s, seg.stop_s - STOP_LEAD, h.steer, prof, abs(vs.v))
            h = hands_step(h, delta, v_ref, vs, prof, vcfg, dt, rng)
    c = Controls(h.throttle, h.brake, float(np.clip(h.steer / vcfg.max_steer, -1.0, 1.0)), gear)
    return TrackerState(h, gear, stand_t, row), c
