"""Follower options that hold on to what an earlier tick planned (each off by default, its own row).

A learned planner is asked afresh at every policy tick, from the pose its last plan led to; where its
output has two modes it can switch between them from one tick to the next. These rules let the follower
keep an earlier tick's decision for a while; both use nothing but the planner's own plans:

* :func:`commit_stop` (``ClosedLoopConfig.stop_commit``): a stop point, once planned, holds until the car
  has stood still -- a stop point that recedes as the car approaches it cannot keep the car rolling;
* :func:`hold_direction` (``ClosedLoopConfig.direction_hold``): the car turns to the other direction of
  travel only once the plan has asked for it at ``N`` consecutive ticks; until then it follows the newest
  segment that went the held way. A planner that rocks near the goal -- *reverse into the slot* at one
  tick, *pull forward for a correction* at the next, seen in closed loop (docs/results.md, session 12) --
  otherwise shifts gear every few ticks until the time runs out;
* :func:`average_rest` (``ClosedLoopConfig.rest_average``): the plan's final rest -- where the manoeuvre
  ends -- is the mean of the rests the last ``N`` ticks planned in the same place (temporal ensembling, as
  ACT averages the action chunks of its last steps, but of the end pose alone, which needs no time
  alignment), and the plan's last direction run is bent to end there. A planner whose rest jitters from
  tick to tick by ±0.2-0.5 m along the slot and ±4° (seen in closed loop: docs/results.md, session 16)
  otherwise parks where its last tick's guess lay: past the goal into the curb, or 3-4° askew.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from model.closed_loop.control import LocalPlan, Segment, _runs, _smooth_motion, moving_at_end
from parksim.errors import UserError
from parksim.geometry import pose_from_frame, pose_to_frame, wrap_angle

COMMIT_LATERAL = 0.5  # m, a committed stop point farther than this from the new path no longer binds
COMMIT_TOL = 0.05  # m, a new stop point this much beyond the committed one is cut back to it


@dataclass(frozen=True)
class StopCommit:
    """A stop point the follower has committed to: travel ``direction`` (+1 / -1) and ``xy`` (2,) in map."""

    direction: int
    xy: tuple


def commit_stop(seg: Segment | None, committed: StopCommit | None, standing: bool
                ) -> tuple[Segment | None, StopCommit | None]:
    """The ``stop_commit`` rule for one tick: ``(segment to follow, commitment after the tick)``.

    Standing still releases the commitment. Otherwise a new segment in the committed direction whose stop
    point lies more than ``COMMIT_TOL`` beyond the committed one (measured along the new path, at its
    vertex nearest the committed point, when that is within ``COMMIT_LATERAL``) is cut back to stop there;
    a nearer stop point becomes the commitment. A segment in the other direction, or the first one after
    standing, commits to its own stop point (an open end commits to nothing). ``None`` (stand) keeps the
    commitment."""
    if standing:
        committed = None
    if seg is None:
        return None, committed
    stops = seg.stop_s <= seg.ref.length + 1e-9
    if committed is not None and committed.direction == seg.direction:
        d = np.hypot(*(seg.ref.poses[:, :2] - np.asarray(committed.xy)).T)
        j = int(np.argmin(d))
        if d[j] <= COMMIT_LATERAL:
            s_c = float(seg.ref.s[j])
            if seg.stop_s > s_c + COMMIT_TOL:
                return replace(seg, stop_s=s_c), committed
            if stops:
                return seg, StopCommit(seg.direction, tuple(map(float, seg.ref.poses[-1, :2])))
            return seg, committed
    if stops:
        return seg, StopCommit(seg.direction, tuple(map(float, seg.ref.poses[-1, :2])))
    return seg, None


@dataclass(frozen=True)
class DirectionHold:
    """The direction of travel the follower holds (+1 / -1), the newest :class:`Segment` (in ``map``) that
    went that way, and for how many consecutive ticks the plan has asked for the other direction."""

    direction: int
    seg: Segment
    against: int = 0


def check_hold_ticks(value, name: str = "direction_hold") -> None:
    """Refuse a count of ticks (``direction_hold``, ``rest_average``) that is not a whole number >= 0 (a
    UserError naming ``name``, the option as the caller's user spells it); the one check behind
    ``ClosedLoopConfig`` and ``DaggerConfig``."""
    if isinstance(value, bool) or not isinstance(value, int) or value < 0:
        raise UserError(f"{name} must be a whole number of ticks >= 0 (0 = off), got {value!r}")


def hold_direction(seg: Segment | None, held: DirectionHold | None, ticks: int
                   ) -> tuple[Segment | None, DirectionHold | None]:
    """The ``direction_hold`` rule for one tick: ``(segment to follow, hold after the tick)``.

    A segment in the held direction (or the first one) is followed and becomes the held one. A segment
    in the other direction is followed only at the ``ticks``-th consecutive tick that asks for it (then
    that direction is held); before that the held segment is followed again -- the car drives on to its
    stop point, or stands there. ``None`` (stand: the plan's end) is followed and changes nothing held.
    ``ticks`` <= 1: every tick's segment is followed (the rule is off)."""
    if seg is None:
        return None, held
    if held is None or seg.direction == held.direction or held.against + 1 >= ticks:
        return seg, DirectionHold(seg.direction, seg, 0)
    return held.seg, replace(held, against=held.against + 1)


REST_RADIUS = 0.5  # m, an earlier rest farther than this from the newest one is another plan's end, not averaged
REST_YAW = math.radians(15.0)  # rad, likewise for the heading


@dataclass(frozen=True)
class PlannedRest:
    """A final rest a tick planned: ``tick`` (the policy tick's index), ``pose`` (3,) in map, and the
    ``direction`` (+1 / -1) of the run that ends in it."""

    tick: int
    pose: tuple
    direction: int


def plan_rest(plan: LocalPlan, plan_speed: bool) -> bool:
    """Whether ``plan`` ends in a rest (its end is a stop, as :func:`model.closed_loop.control.make_segment`
    reads it: not cut by the horizon, or, with ``plan_speed``, a timed plan whose tail stands)."""
    if len(plan.poses) == 0:
        return False
    return not plan.open_end or (plan_speed and plan.dt > 0 and not moving_at_end(plan.poses))


def average_rest(plan: LocalPlan, pose_map, rests: tuple, ticks: int, tick: int, plan_speed: bool = True
                 ) -> tuple[LocalPlan, tuple]:
    """The ``rest_average`` rule for one tick: ``(plan to follow, rests kept after the tick)``.

    ``plan`` in ``base_link`` of ``pose_map`` (the rear-axle pose in map); ``rests``: the
    :class:`PlannedRest` of earlier ticks. When the plan ends in a rest (:func:`plan_rest`), that rest and
    the earlier ones of the last ``ticks`` ticks that end a run of the same direction within ``REST_RADIUS``
    and ``REST_YAW`` of it are averaged (position mean, circular mean of the heading; equal weights), and
    the plan's last direction run is bent towards the mean: waypoint k of the run moves by ``a_k`` times the
    correction, ``a_k`` its arc-length fraction along the run (from the car when the run is the one the car is
    on), so the run's start -- and with it the car's first metre -- stays where the planner put it and its
    end lands on the mean. The raw rest, not the mean, is kept for later ticks. Plans without a rest (cut by
    the horizon while moving, or empty) pass unchanged. ``ticks`` <= 1: the rule is off."""
    if ticks <= 1 or not plan_rest(plan, plan_speed):
        return plan, rests
    poses = np.asarray(plan.poses, dtype=np.float64)
    m = _smooth_motion(plan.motion)
    a, _ = _runs(m)[-1]
    direction = int(m[-1])
    raw = pose_from_frame(poses[-1], np.asarray(pose_map, dtype=np.float64))
    if not np.isfinite(raw).all():
        return plan, rests  # a planner without headings: nothing to average the heading of
    kept = tuple(r for r in rests if tick - r.tick < ticks)  # the current tick and the N - 1 before it
    near = [np.asarray(r.pose) for r in kept if r.direction == direction
            and math.hypot(r.pose[0] - raw[0], r.pose[1] - raw[1]) <= REST_RADIUS
            and abs(wrap_angle(r.pose[2] - raw[2])) <= REST_YAW]
    kept = kept + (PlannedRest(tick, tuple(map(float, raw)), direction),)
    if not near:
        return plan, kept
    group = np.vstack([raw, *near])
    dyaw = float(np.mean(wrap_angle(group[:, 2] - raw[2])))
    mean = np.array([group[:, 0].mean(), group[:, 1].mean(), raw[2] + dyaw])
    target = pose_to_frame(mean, np.asarray(pose_map, dtype=np.float64))  # the mean rest in base_link
    return bend_last_run(plan, target[:2], dyaw), kept


def bend_last_run(plan: LocalPlan, end_xy, dyaw: float) -> LocalPlan:
    """``plan`` (in ``base_link``) with its last direction run bent to end at ``end_xy`` (2,) [m, ``base_link``]
    with its final heading turned by ``dyaw`` [rad]: waypoint k of the run moves by ``a_k`` times the end's
    correction, ``a_k`` its arc-length fraction along the run (from the car when the run is the one the car
    is on; the cusp that starts a later run stays), so the run's start stays where the planner put it."""
    poses = np.asarray(plan.poses, dtype=np.float64)
    a, _ = _runs(_smooth_motion(plan.motion))[-1]
    delta = np.array([end_xy[0] - poses[-1, 0], end_xy[1] - poses[-1, 1], dyaw])
    run = poses[a:, :2]
    start = np.zeros(2) if a == 0 else poses[a, :2]  # the car's own run is bent from the car
    steps = np.hypot(*np.diff(np.vstack([start, run]), axis=0).T)
    s = np.cumsum(steps)
    frac = s / s[-1] if s[-1] > 1e-9 else np.ones(len(run))
    if a > 0:
        frac[0] = 0.0  # the cusp that starts the run stays
    out = poses.copy()
    out[a:] += frac[:, None] * delta[None, :]
    return replace(plan, poses=out)
