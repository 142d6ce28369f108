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
  otherwise shifts gear every few ticks until the time runs out.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from model.closed_loop.control import Segment
from parksim.errors import UserError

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
    """Refuse a ``direction_hold`` that is not a whole number of ticks >= 0 (a UserError naming ``name``, the
    option as the caller's user spells it); the one check behind ``ClosedLoopConfig`` and ``DaggerConfig``."""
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
