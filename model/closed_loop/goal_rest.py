"""The follower's goal rules: a planned rest near the goal is moved onto it, and a car that rocks in front of
the slot is held to its way in.

* :func:`rest_at_goal` (plan rule, :class:`GoalRestParams`): a learned planner's final rest lies a few
  centimetres and a few degrees off the goal (a tail past the 2.5 deg tolerance): a car that stands in the
  slot 2.6 deg askew fails the task though its planner brought it there. The goal is the planner's own
  input (the target slot, as the task gives it), so a follower may use it as a real parking system's
  slot detection does: when a plan ends in a rest (:func:`plan_rest`) that lies within ``radius`` metres
  and ``yaw_deg`` of the goal, the plan's last direction run is bent to end on the goal
  (:func:`bend_last_run`: its start, and with it the car's next metre, stays where the planner put it). A
  rest farther off is the planner's own decision -- a cusp, a correction -- and passes unchanged, as do
  plans without a rest.
* :class:`GoalHold` (segment rule, :class:`GoalHoldParams`; needs the goal rest): a learned planner a few
  metres from the slot, the car a little askew, can change its mind from tick to tick -- the reverse into
  the slot, then a pull forward to straighten up, then the reverse again -- and the car rocks until the
  time runs out. Once the car has changed its direction of travel ``after`` times, a plan that runs from
  the car to its rest on the goal in one run is held: followed on, whatever the planner plans next, until
  the car is within ``release`` metres of the run's end (the planner plans the last stretch again, a
  correction included) or a newer such plan replaces it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from model.closed_loop.control import DEFAULT_PATH, LocalPlan, PathParams, _runs, _smooth_motion, moving_at_end
from parksim.geometry import pose_from_frame, pose_to_frame, wrap_angle


@dataclass(frozen=True)
class GoalRestParams:
    """The goal rest's settings: ``enabled``; ``radius`` [m] and ``yaw_deg`` [deg]: a planned rest within
    both of the goal is moved onto it."""

    enabled: bool = True
    radius: float = 0.5
    yaw_deg: float = 10.0


@dataclass(frozen=True)
class GoalHoldParams:
    """The goal hold's settings: ``enabled``; ``after``: D/R direction changes before a run to the goal is
    held (at least 1); ``release`` [m]: a held run is let go this far from its end."""

    enabled: bool = True
    after: int = 6
    release: float = 1.5


DEFAULT_GOAL_REST = GoalRestParams()
DEFAULT_GOAL_HOLD = GoalHoldParams()


def plan_rest(plan: LocalPlan, p: PathParams = DEFAULT_PATH) -> bool:
    """Whether ``plan`` ends in a rest (its end is a stop, as :func:`model.closed_loop.control.make_segment`
    reads it: not cut by the horizon, or a timed plan whose tail stands)."""
    if len(plan.poses) == 0:
        return False
    return not plan.open_end or (plan.dt > 0 and not moving_at_end(plan.poses, p))


def rest_at_goal(plan: LocalPlan, pose_map, goal, p: GoalRestParams = DEFAULT_GOAL_REST,
                 path: PathParams = DEFAULT_PATH) -> LocalPlan:
    """The goal rest for one tick: ``plan`` (in ``base_link`` of ``pose_map``, the rear-axle pose in
    ``map``) with its final rest moved onto ``goal`` (3,) [map: x, y, yaw] when that rest lies within
    ``p.radius`` [m] and ``p.yaw_deg`` of it; otherwise ``plan`` itself (also when ``p`` is not enabled).
    ``path``: the path layer's settings (when a timed plan's tail stands: :func:`plan_rest`)."""
    if not p.enabled or p.radius <= 0 or not plan_rest(plan, path):
        return plan
    pose_map = np.asarray(pose_map, dtype=np.float64)
    goal = np.asarray(goal, dtype=np.float64)
    raw = pose_from_frame(np.asarray(plan.poses, dtype=np.float64)[-1], pose_map)
    if not np.isfinite(raw).all():
        return plan  # a planner without headings
    dyaw = float(wrap_angle(goal[2] - raw[2]))
    if math.hypot(goal[0] - raw[0], goal[1] - raw[1]) > p.radius or abs(dyaw) > math.radians(p.yaw_deg):
        return plan
    return bend_last_run(plan, pose_to_frame(goal, pose_map)[:2], dyaw)


class GoalHold:
    """The goal hold's memory (see the module docstring): the direction changes counted so far and the
    run held. ``p``: its settings."""

    def __init__(self, p: GoalHoldParams = DEFAULT_GOAL_HOLD):
        self.p = p
        self.after, self.changes, self._dir, self.run = int(p.after), 0, 0, None

    def step(self, seg, to_goal: bool, vs, row: int):
        """The segment to follow this tick: ``seg`` (a :class:`~model.closed_loop.control.Segment` or None),
        made from the tick's plan, which ``to_goal`` says is one run from the car to a rest on the goal; ``vs``
        the car's :class:`~parksim.vehicle.VehicleState`; ``row`` the tracker's projection hint on the held
        run (it is that run's, when it was followed last tick)."""
        d = vs.gear.direction
        if d and d != self._dir:
            self.changes += self._dir != 0
            self._dir = d
        if not self.after or self.changes < self.after:
            return seg
        if to_goal and seg is not None:
            self.run = seg
            return seg
        if self.run is None:
            return seg
        s = self.run.ref.project(vs.x, vs.y, row)[0]
        if self.run.stop_s - s < self.p.release:
            self.run = None  # near its end: the planner's own plan again
            return seg
        return self.run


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
