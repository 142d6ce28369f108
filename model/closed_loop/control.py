"""From a planner's output to throttle, brake, steering and gear: the closed loop's tracking controller.

A policy (the trained planner, or the expert) hands over a :class:`LocalPlan` every policy period
(5 Hz): poses in ``base_link`` of that moment and a motion state (+1 forward / -1 reverse) per pose.
:func:`make_segment` keeps the plan's **current direction run** -- from where the car is up to the next
change of motion state -- fits it (:func:`fit_path`) and turns it into the path to follow, in ``map``;
its end is a stop point (a cusp or the end of the manoeuvre) unless the plan was cut by its horizon
while still moving. :func:`track_step` then drives one physics step with the expert's own tracking
controller (:mod:`datagen.driving.controller`: the rear-wheel feedback steering law, the speed profile
that comes to rest at the stop point, rate-limited pedals and wheel) and adds a **stop-and-shift**: when
the segment's direction differs from the gear, the car brakes to a standstill, stands ``shift_pause``
seconds (dialling in steering) and changes gear before it drives on -- the gear never changes while the
car moves.

Rules where the planner's output is ambiguous (documented choices):

* near-waypoint motion: motion states are smoothed by a majority vote over 3 neighbours, so one
  stray waypoint does not make a cusp;
* the cusp rule: a leading run is driven as long as its waypoints reach more than ``reach_tol``
  (5 cm) ahead of the car (arc length left after the car's projection on them, and the farthest
  waypoint along the car's axis in the run's direction), however short it is; only a run the car has
  reached or passed is skipped for the next one -- so is a predicted pause, waypoints that jitter a few
  centimetres about the car (without the second test their jitter made a "run" that the car, already
  past its waypoints, could only stand at: a deadlock seen in closed loop); and so is a run that leaves
  nothing to drive once the car is projected onto it (under 5 cm, or every waypoint past the projection
  behind the car): a run whose motion label lags its geometry folds back on itself, the car projects onto
  the fold, and standing there for good was another deadlock seen in closed loop -- the next run is driven;
* the run is fitted over the waypoint index (the prediction's time axis) so jitter between waypoints
  does not steer: a Savitzky-Golay fit (cubic over ``PathParams.savgol_window`` waypoints);
* the path is re-anchored at the car without a kink (:func:`fit_path`): the fitted run is extended
  back to the point nearest the car and the car's offset from it is faded out along the path over at
  least ``PathParams.fade_min`` (1.5 m), also past the end of a shorter run -- squeezing the fade into the last
  centimetres of a run turns a centimetre of offset into degrees of heading error at the final stop;
* headings are the planner's own yaw where it predicts one (the extension behind the first waypoint
  continues its curvature), else the fitted path's tangent, turned by pi when reversing, plus the
  fade's slope. Curvature is the steering curvature ``d(yaw)/ds * direction``, smoothed over ~0.5 m
  and clipped to the car's lock;
* a path shorter than 5 cm means "stand": the car holds on the brake; so does a plan whose every run
  has been reached (the predicted end);
* the speed profile aims ``TrackerParams.stop_lead`` (5 cm) before the stop point, what the brake lag adds back -- at
  most half the way to it, so a stub of a few centimetres is still driven;
* the shift's hysteresis: a leading run against the car's gear that reaches no more than
  ``PathParams.shift_reach`` (10 cm) ahead is passed over for the next run (a few centimetres of predicted creep are not worth two
  gear changes; otherwise the car shifted to and fro at a standstill);
* the cusp geometry: where the planner gives headings, a run also ends where its waypoints step back
  against its direction along them -- a motion label that lags the geometry at a cusp (one waypoint of
  the next run still labelled with this one) otherwise folds the run back on itself, and the car,
  projected onto the fold, stands at what it takes for the end;
* the plan's timing (a timed plan, a learned planner's): its end is a stop unless its tail moves, and on
  the manoeuvre's last run the car drives no faster than the plan moves (:func:`plan_speed_cap`).

Every tuning value is a field of :class:`PathParams` (the path) or :class:`TrackerParams` (the tracker),
parts of :class:`model.closed_loop.follower_config.FollowerConfig`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
from scipy.signal import savgol_filter

from datagen.driving.controller import (
    Hands,
    SegmentRef,
    _nearest_on_polyline,
    hands_step,
    speed_reference,
    steer_target,
)
from datagen.driving.drivers import PROFILES, DriverProfile, get_profile
from parksim.config import VehicleConfig
from parksim.errors import UserError
from parksim.geometry import pose_from_frame
from parksim.vehicle import Controls, Gear, VehicleState


@dataclass(frozen=True)
class PathParams:
    """The path layer's settings: how a plan becomes the path the tracker follows (lengths in metres).

    ``reach_tol``: a leading run reaching no farther ahead of the car than this counts as driven;
    ``shift_reach``: a leading run against the gear reaching no farther than this counts as driven when a
    later run follows (the shift's hysteresis); ``min_path``: shorter segments mean "stand";
    ``cusp_step``: a waypoint this far against its run's direction (along the planner's heading) ends the
    run; ``resample_ds``: the followed path's vertex spacing; ``open_end_extra``: added to an open
    segment's stop point (the horizon is no stop); ``fade_min``: the shortest distance over which the car's
    offset from the plan is faded out; ``fade_curv`` [1/m]: the largest curvature the fade may add;
    ``savgol_window``: waypoints of the Savitzky-Golay fit; ``rest_steps``, ``moving_step``: a timed
    plan's tail still moves when its last ``rest_steps`` steps carry the car more than ``moving_step`` a
    step on average (:func:`moving_at_end`)."""

    reach_tol: float = 0.05
    shift_reach: float = 0.10
    min_path: float = 0.05
    cusp_step: float = 0.02
    resample_ds: float = 0.1
    open_end_extra: float = 3.0
    fade_min: float = 1.5
    fade_curv: float = 0.05
    savgol_window: int = 9
    rest_steps: int = 3
    moving_step: float = 0.05


@dataclass(frozen=True)
class TrackerParams:
    """The tracking controller's settings. ``profile``: the datagen driver profile whose tracking it uses,
    every human imprecision off (:func:`tracking_profile`); ``shift_pause`` [s]: standing time before a gear
    change; ``stop_lead`` [m]: the speed profile aims this much before the stop point (the brake lag adds
    it back); ``plan_speed_lookahead`` [s]: a timed plan's speed cap is read this far ahead of the car (at
    its speed); ``plan_speed_floor`` [m/s]: the cap never falls below this while the stop point lies
    ahead."""

    profile: str = "steady"
    shift_pause: float = 0.4
    stop_lead: float = 0.05
    plan_speed_lookahead: float = 0.4
    plan_speed_floor: float = 0.25


DEFAULT_PATH = PathParams()
DEFAULT_TRACKER = TrackerParams()


def tracking_profile(base: str = "steady") -> DriverProfile:
    """The tracking controller's settings: the datagen driver profile ``base`` with every human
    imprecision off (no jitter, hand noise, stop noise, early stops). An unknown name is a
    :class:`UserError` naming the choices."""
    try:
        prof = get_profile(base)
    except UserError:
        raise UserError(f"unknown driver profile {base!r}; choose one of {', '.join(PROFILES)}") from None
    return replace(prof, name=f"{base}_tracker", jitter=0.0, steer_noise=0.0, stop_noise=0.0, stop_early=0.0)


@dataclass(frozen=True)
class LocalPlan:
    """A policy's plan at one tick: ``poses`` (N, 3) x, y [m], yaw [rad, NaN = unknown] in ``base_link``
    of the tick's pose, ``motion`` (N,) int8 +1 / -1, ``open_end``: the last pose is where the planner's
    horizon ended while still moving (not a stop), ``dt``: seconds between the poses when they are timed
    (a learned planner's or the oracle's future: pose ``i`` is where the car should be ``(i + 1) dt`` after
    the tick), 0 for an untimed path (the expert's)."""

    poses: np.ndarray
    motion: np.ndarray
    open_end: bool = False
    dt: float = 0.0

    @classmethod
    def hold(cls) -> LocalPlan:
        return cls(np.zeros((0, 3)), np.zeros(0, np.int8), False)


WAYPOINT_DT = 0.2  # s, the spacing of a prediction's waypoints (the dataset's 5 Hz future)


def plan_from_prediction(waypoints: np.ndarray, motion: np.ndarray, valid: np.ndarray,
                         moving_step: float = 0.05, dt: float = WAYPOINT_DT) -> LocalPlan:
    """A :class:`model.predict.Prediction`'s arrays -> :class:`LocalPlan` (timed, ``dt`` seconds apart):
    the valid prefix; the end is open when every waypoint is valid and the last step is longer than
    ``moving_step`` [m]."""
    valid = np.asarray(valid, dtype=bool)
    n = int(np.argmin(valid)) if not valid.all() else len(valid)  # the valid prefix (False from EOS on)
    wp = np.asarray(waypoints, dtype=np.float64)[:n]
    m = np.asarray(motion, dtype=np.int8)[:n]
    open_end = bool(n == len(valid) and n >= 2 and np.hypot(*(wp[-1, :2] - wp[-2, :2])) > moving_step)
    return LocalPlan(wp, m, open_end, float(dt))


@dataclass(frozen=True)
class Segment:
    """The path to follow until the next policy tick: ``ref`` in ``map`` (see
    :class:`datagen.driving.controller.SegmentRef`), ``stop_s`` [m] where the car must stand (arc length),
    ``v_cap`` (n,) [m/s] or None: a timed plan's own speed at each of ``ref``'s vertices on its last run
    (:func:`plan_speed_cap`), which the speed profile does not exceed."""

    ref: SegmentRef
    stop_s: float
    v_cap: np.ndarray | None = None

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


def _ahead(xy: np.ndarray, d: int) -> tuple[float, int]:
    """How far a run's waypoints ``xy`` (K, 2, ``base_link``) still reach ahead of the car (the origin) in
    direction ``d`` [m, <= 0 when the car has reached or passed their end], and the index of the first
    waypoint beyond the car's projection on them."""
    if len(xy) == 1:
        return float(d * xy[0, 0]), 0
    p = np.ascontiguousarray(np.column_stack([xy, np.zeros(len(xy))]))
    j, t, _, _ = _nearest_on_polyline(p, 0.0, 0.0)
    seg = np.hypot(*np.diff(xy, axis=0).T)
    if j == len(seg) - 1 and t >= 1.0:  # at or past the end: along the car's axis
        return float(min(d * xy[-1, 0], 0.0)), len(xy)
    rem = float(seg.sum() - seg[:j].sum() - t * seg[j])
    if j == 0 and t <= 0.0:  # before the run's first waypoint: the way there counts too, and it is kept
        return rem + max(0.0, float(d * xy[0, 0])), 0
    return rem, j + 1


def _split_by_geometry(runs: list[tuple[int, int]], m: np.ndarray, poses: np.ndarray, cusp_step: float,
                       relabel: bool = False) -> tuple[list[tuple[int, int]], np.ndarray]:
    """Each run cut before its first waypoint that steps against the run's direction by more than
    ``cusp_step`` [m] along the planner's heading there (the waypoint then begins a run of its own): a motion
    label that lags the geometry at a cusp otherwise makes the run fold back on itself. Returns the runs
    and their motion states (N,): with ``relabel`` the piece cut off goes the way its waypoints step (the
    other direction), as a cusp's far side does; else it keeps the label it had."""
    out, m = [], np.array(m, copy=True)
    for a, b in runs:
        d = int(m[a])
        while b > a:
            st = np.diff(poses[a:b + 1, :2], axis=0)
            yaw = poses[a + 1:b + 1, 2]
            back = np.flatnonzero(d * (st[:, 0] * np.cos(yaw) + st[:, 1] * np.sin(yaw)) < -cusp_step)
            if not len(back):
                break
            out.append((a, a + int(back[0])))
            a = a + int(back[0]) + 1
            if relabel:
                d = -d
                m[a:b + 1] = d
        out.append((a, b))
    return out, m


def segment_path(plan: LocalPlan, p: PathParams = DEFAULT_PATH, skip: int = 0, gear: int = 0,
                 relabel: bool = False, geometry: bool = True) -> tuple[int, np.ndarray, np.ndarray, bool] | None:
    """The direction run of ``plan`` to drive now, in ``base_link``: ``(direction, xy (K, 2), t (K,),
    ends_in_stop)`` -- the car's position (row 0, ``t = 0``) and the run's waypoints still ahead of it,
    with ``t`` their waypoint index (the prediction's time axis) -- or None when the plan says stand.
    A leading run is skipped only when it reaches no more than ``p.reach_tol`` ahead of the car: by its arc
    length left, and by its farthest waypoint along the car's axis in the run's direction (a predicted
    pause -- waypoints jittering a few centimetres about the car, whose polyline is long only by the
    jitter -- or a run wholly behind the car has nothing to drive, and the next run is taken; so is a run
    that leaves under ``p.min_path`` to drive, or none of it ahead, once the car is projected onto it). With
    the planner's headings (and ``geometry``) runs also end where the waypoints turn back
    (:func:`_split_by_geometry`; ``relabel``: its cut-off pieces go the way they step). ``skip``: that many runs still ahead are passed
    over as if driven (the guard's rule for a run the car cannot drive: :mod:`model.closed_loop.guard`).
    ``gear``: the direction the car's gear drives (+1 D, -1 R, 0 P / N); a leading run against it that
    reaches no more than ``p.shift_reach`` ahead is passed over too when a later run follows (the shift's
    hysteresis: a planner that predicts a few centimetres of creep before its cusp, now and then,
    otherwise has the car shift to and fro at a standstill, never moving -- a deadlock seen in closed
    loop)."""
    if len(plan.poses) == 0:
        return None
    m = _smooth_motion(plan.motion)
    runs = _runs(m)
    poses = np.asarray(plan.poses, dtype=np.float64)
    if geometry and np.isfinite(poses[:, 2]).all():
        runs, m = _split_by_geometry(runs, m, poses, p.cusp_step, relabel)
    xy_all = poses[:, :2]
    for i, (a, b) in enumerate(runs):
        d = int(m[a])
        rem, first = _ahead(xy_all[a:b + 1], d)
        if rem <= p.reach_tol or float((d * xy_all[a:b + 1, 0]).max()) <= p.reach_tol:
            continue  # reached or passed
        if gear and d != gear and rem <= p.shift_reach and i + 1 < len(runs):
            continue  # a creep against the gear before the next run: not worth two shifts
        body = xy_all[a + first:b + 1]
        idx = np.arange(a + first, b + 1, dtype=np.float64) + 1.0
        xy = np.vstack([[0.0, 0.0], body])
        t = np.concatenate([[0.0], idx])
        keep = np.concatenate([[True], np.hypot(*np.diff(xy, axis=0).T) > 1e-3])
        xy, t = xy[keep], t[keep]
        length = float(np.hypot(*np.diff(xy, axis=0).T).sum()) if len(xy) > 1 else 0.0
        if length < p.min_path or not (d * body[:, 0] > 0.0).any():
            continue  # nothing of it left to drive (too short, or all of it behind the car): as if reached
        if skip > 0:
            skip -= 1
            continue
        return d, xy, t, i + 1 < len(runs) or not plan.open_end
    return None  # every run reached: the end of the plan


def _smooth_run(body: np.ndarray, window: int) -> np.ndarray:
    """The run's waypoints ``body`` (K, 2) smoothed over the waypoint index (the prediction's time axis):
    a Savitzky-Golay fit (:func:`scipy.signal.savgol_filter`: cubic, ``window`` waypoints, polynomial ends,
    so an arc keeps its curvature up to the ends). Runs of fewer than 5 waypoints stay as they are."""
    k = len(body)
    if k < 5:
        return body
    w = min(window, k if k % 2 else k - 1)
    return savgol_filter(body, w, min(3, w - 1), axis=0, mode="interp")


def _tangent_yaw(pts: np.ndarray, s: np.ndarray) -> np.ndarray:
    """Unwrapped tangent heading [rad] at the vertices ``pts`` (n, 2) with arc length ``s`` (n,):
    second-order differences, one-sided second order at the ends (exact on a parabola)."""
    if len(pts) < 3:
        return np.full(len(pts), math.atan2(*(pts[-1] - pts[0])[::-1]))
    g = np.column_stack([np.gradient(pts[:, c], s, edge_order=2) for c in (0, 1)])
    return np.unwrap(np.arctan2(g[:, 1], g[:, 0]))


def fit_path(xy: np.ndarray, t: np.ndarray, direction: int, p: PathParams = DEFAULT_PATH,
             yaw: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The path from the car through the run ``xy`` (K, 2) in ``base_link``, row 0 the car, with
    parameter ``t`` (K,) increasing (the waypoint index). The waypoints (rows 1..) are smoothed
    (:func:`_smooth_run`) and the path is **re-anchored** at the car without a kink: the smoothed run is
    extended back (a parabola through its first three points) to ``q0``, the point nearest the car, and
    the car's offset ``car - q0`` is faded out along the path by a smoothstep (zero slope at both ends)
    over ``max(p.fade_min, sqrt(6 |offset| / p.fade_curv))`` metres -- also past the end of a shorter run,
    whose end then keeps the rest of the offset: squeezing the fade into the last few centimetres of
    a run would turn a centimetre of offset into degrees of heading error at the final stop. The path's
    heading is the smoothed run's tangent plus the fade's, so the plan's curvature reaches the car
    unchanged, not distorted by a chord from the car to the first waypoint. Resampled every
    ``p.resample_ds`` metres of arc. Returns ``(poses (n, 3) x, y, yaw [unwrapped, rad, the tangent, turned
    by pi when reversing], s (n,) arc length [m])``. With the planner's headings ``yaw`` (K - 1,) [rad] of
    rows 1.. (all finite), the run's heading is the planner's, not the tangent of its waypoints (the
    extension behind the first waypoint continues its curvature)."""
    ds = p.resample_ds
    car = np.asarray(xy[0], dtype=np.float64)
    body = _smooth_run(np.asarray(xy[1:], dtype=np.float64), p.savgol_window)
    keep = np.concatenate([[True], np.hypot(*np.diff(body, axis=0).T) > 1e-6]) if len(body) else np.zeros(0, bool)
    body = body[keep]
    yb = None
    if yaw is not None and len(body) and np.isfinite(np.asarray(yaw, dtype=np.float64)).all():
        yb = np.asarray(yaw, dtype=np.float64)[keep] + (math.pi if direction < 0 else 0.0)  # travel heading
    if len(body) < 2:  # one waypoint: the straight way there
        base = np.vstack([car, body])
    else:
        sb = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(body, axis=0).T))])
        m = min(3, len(body))
        cx, cy = (np.polyfit(sb[:m], body[:m, c], m - 1) for c in (0, 1))
        tan0 = np.array([np.polyval(np.polyder(cx), 0.0), np.polyval(np.polyder(cy), 0.0)])
        back = min(0.0, float((car - body[0]) @ tan0 / np.hypot(*tan0)))  # the car's projection, behind body[0]
        if back < -1e-6:
            ub = np.linspace(back, 0.0, max(2, int(math.ceil(-back / (0.25 * ds))) + 1))[:-1]
            base = np.vstack([np.column_stack([np.polyval(cx, ub), np.polyval(cy, ub)]), body])
        else:
            base = body
    sb = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(base, axis=0).T))])
    yaw_b = _tangent_yaw(base, sb)
    if yb is not None:
        nb, ne = len(yb), len(base) - len(yb)
        yb = np.unwrap(yb)
        slope = (yb[1] - yb[0]) / (sb[ne + 1] - sb[ne]) if nb >= 2 and sb[ne + 1] > sb[ne] else 0.0
        plan_yaw = np.concatenate([yb[0] + slope * (sb[:ne] - sb[ne]), yb])  # the extension keeps the curvature
        yaw_b = plan_yaw + 2 * math.pi * np.round((yaw_b - plan_yaw) / (2 * math.pi))
    # dense along the smoothed run, then the offset faded in
    nd = max(2, int(math.ceil(sb[-1] / (0.25 * ds))) + 1)
    u = np.linspace(0.0, sb[-1], nd)
    pts = np.column_stack([np.interp(u, sb, base[:, c]) for c in (0, 1)])
    yaw_u = np.interp(u, sb, yaw_b)
    tan = np.column_stack([np.cos(yaw_u), np.sin(yaw_u)])
    e0 = car - base[0]
    if np.hypot(*e0) > 1e-9 and sb[-1] > 0:
        fade = max(p.fade_min, math.sqrt(6.0 * float(np.hypot(*e0)) / p.fade_curv))
        r = np.clip(u / fade, 0.0, 1.0)
        pts = pts + np.outer(1.0 - 3.0 * r ** 2 + 2.0 * r ** 3, e0)
        tan = tan + np.outer(-6.0 * r * (1.0 - r) / fade, e0)
    pts[0] = car
    yaw_d = np.unwrap(np.arctan2(tan[:, 1], tan[:, 0]))
    sd = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(pts, axis=0).T))])
    n = max(2, int(math.ceil(sd[-1] / ds)) + 1)
    s = np.linspace(0.0, sd[-1], n)
    out = np.column_stack([np.interp(s, sd, pts[:, 0]), np.interp(s, sd, pts[:, 1]), np.interp(s, sd, yaw_d)])
    if direction < 0:
        out[:, 2] += math.pi
    out[:, 2] = np.unwrap(out[:, 2])
    return out, s


def plan_speed_cap(xy: np.ndarray, t: np.ndarray, dt: float, s_dense: np.ndarray) -> np.ndarray:
    """The speed [m/s] a timed plan itself moves at, at the followed path's arc lengths ``s_dense`` (n,).
    ``xy`` (K, 2), ``t`` (K,): the run from the car (row 0, ``t = 0``) as :func:`segment_path` gives it,
    ``t`` in waypoint steps of ``dt`` seconds. The speed of each step (its length over its time) stands at
    the step's middle, linear between, the first and last held to the ends; the followed path's arc
    (re-anchored, smoothed) is matched to the waypoints' by proportion."""
    step = np.hypot(*np.diff(xy, axis=0).T)
    if len(step) == 0:
        return np.zeros(len(s_dense))
    v = step / (np.maximum(np.diff(t), 1e-9) * dt)
    s_raw = np.concatenate([[0.0], np.cumsum(step)])
    mid = 0.5 * (s_raw[:-1] + s_raw[1:])
    scale = s_raw[-1] / s_dense[-1] if len(s_dense) and s_dense[-1] > 0 else 1.0
    return np.interp(np.asarray(s_dense) * scale, mid, v)


def moving_at_end(poses: np.ndarray, p: PathParams = DEFAULT_PATH) -> bool:
    """Whether a timed plan's tail still moves: its last ``p.rest_steps`` steps carry the car more than
    ``p.moving_step`` [m] a step on average, by net displacement (so a standstill's jitter, waypoints
    hopping a few centimetres to and fro, is rest)."""
    xy = np.asarray(poses, dtype=np.float64)[:, :2]
    k = min(p.rest_steps, len(xy) - 1)
    return k > 0 and float(np.hypot(*(xy[-1] - xy[-1 - k]))) > k * p.moving_step


def make_segment(plan: LocalPlan, pose_map, vcfg: VehicleConfig, p: PathParams = DEFAULT_PATH, skip: int = 0,
                 gear: int = 0, relabel: bool = False, geometry: bool = True) -> Segment | None:
    """:func:`segment_path` fitted (:func:`fit_path`) and turned into a followable :class:`Segment` in
    ``map`` (``pose_map``: the rear-axle pose at which the plan was made), or None to stand (``skip``,
    ``gear``, ``relabel``, ``geometry``: see :func:`segment_path`). The plan's timing (a timed plan only,
    ``plan.dt > 0``): the plan's end counts as open only when its tail moves (:func:`moving_at_end`), and on
    the manoeuvre's last run, the one that ends in the final rest, the segment carries the plan's own
    speed as a cap (:func:`plan_speed_cap`): the car brakes where the planner predicts it slowing into the
    goal."""
    timed = plan.dt > 0
    if timed and plan.open_end and not moving_at_end(plan.poses, p):
        plan = replace(plan, open_end=False)  # its tail stands, jittering: the end is a stop
    sp = segment_path(plan, p, skip, gear, relabel, geometry)
    if sp is None:
        return None
    d, xy, t, stops = sp
    yaw = np.asarray(plan.poses, dtype=np.float64)[t[1:].astype(int) - 1, 2]
    dense, s = fit_path(xy, t, d, p, yaw=yaw)
    k = d * np.gradient(dense[:, 2], s) if len(s) > 1 else np.zeros(len(s))
    w = min(5, len(k))
    k = np.convolve(np.pad(k, (w // 2, w - 1 - w // 2), mode="edge"), np.ones(w) / w, mode="valid")
    kmax = math.tan(vcfg.max_steer) / vcfg.wheelbase
    k = np.clip(k, -kmax, kmax)
    poses = pose_from_frame(dense, np.asarray(pose_map, dtype=np.float64))
    poses[:, 2] = np.unwrap(poses[:, 2])
    ref = SegmentRef(poses, s, k, np.arctan(vcfg.wheelbase * k), d)
    stop_s = ref.length if stops else ref.length + p.open_end_extra
    # the manoeuvre's last run, to rest -- as its kept waypoints reach the plan's last one: a plan ending in
    # exact repeats of its final pose (the oracle's: the expert's own timing, its stop point steady) has those
    # repeats dropped as duplicates and is not capped; a learned planner's jittering standstill is
    final = stops and int(t[-1]) == len(plan.poses) and not plan.open_end
    cap = plan_speed_cap(xy, t, plan.dt, s) if timed and final else None
    return Segment(ref, float(stop_s), cap)


@dataclass(frozen=True)
class TrackerState:
    """The controller's memory: the hands (wheel and pedals), the requested ``gear``, the time stood
    still while shifting [s] and the projection row hint on the current segment."""

    hands: Hands = Hands(steer=0.0, brake=1.0)
    gear: Gear = Gear.P
    stand_t: float = 0.0
    row: int = 0


def track_step(ts: TrackerState, seg: Segment | None, vs: VehicleState, prof: DriverProfile, vcfg: VehicleConfig,
               dt: float, rng: np.random.Generator, tp: TrackerParams = DEFAULT_TRACKER
               ) -> tuple[TrackerState, Controls]:
    """One physics step of the tracking controller (``prof``: its profile, ``tp``: its settings): the new
    state and the :class:`Controls` to apply."""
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
            if ts.stand_t >= tp.shift_pause - 1e-9 and vs.v == 0.0:  # stood still that long before this step
                gear = want
        else:
            gear = want
            # aim stop_lead short of the stop point, but never short of half of it: a stub of a few
            # centimetres is driven, not stood at (a 5-10 cm run otherwise aimed at its start: a deadlock)
            v_ref = speed_reference(seg.ref, s, seg.stop_s - min(tp.stop_lead, 0.5 * seg.stop_s), h.steer, prof,
                                    abs(vs.v))
            if seg.v_cap is not None and v_ref > 0.0:  # a timed plan's last run: no faster than the plan moves
                ahead = s + abs(vs.v) * tp.plan_speed_lookahead
                v_ref = min(v_ref, max(tp.plan_speed_floor, float(np.interp(ahead, seg.ref.s, seg.v_cap))))
            h = hands_step(h, delta, v_ref, vs, prof, vcfg, dt, rng)
    c = Controls(h.throttle, h.brake, float(np.clip(h.steer / vcfg.max_steer, -1.0, 1.0)), gear)
    return TrackerState(h, gear, stand_t, row), c
