"""The follower option ``goal_rest``: a planned rest near the goal is moved onto the goal the planner was given.

A learned planner's final rest lies a few centimetres and a few degrees off the goal (the shipped
planner's AOE is ~1°, with a tail past the 2.5° tolerance; docs/results.md, session 23): a car that stands
in the slot 2.6° askew fails the task though its planner brought it there. The goal is the planner's own
input (the target slot, as the task gives it), so a follower may use it as a real parking system's slot
detection does: when a plan ends in a rest (:func:`model.closed_loop.commitment.plan_rest`) that lies
within ``radius`` metres and :data:`GOAL_REST_YAW` of the goal, the plan's last direction run is bent to end
on the goal (:func:`model.closed_loop.commitment.bend_last_run`: its start, and with it the car's next
metre, stays where the planner put it). A rest farther off is the planner's own decision -- a cusp, a
correction -- and passes unchanged, as do plans without a rest. Off by default (``radius`` 0), its own row.
"""

from __future__ import annotations

import math

import numpy as np

from model.closed_loop.commitment import bend_last_run, plan_rest
from model.closed_loop.control import LocalPlan
from parksim.errors import UserError
from parksim.geometry import pose_from_frame, pose_to_frame, wrap_angle

GOAL_REST_YAW = math.radians(10.0)  # rad, a rest turned farther than this from the goal is not moved onto it


def check_goal_rest(value, name: str = "goal_rest") -> None:
    """Refuse a ``goal_rest`` radius that is not a finite distance >= 0 m (a UserError naming ``name``, the
    option as the caller's user spells it); the one check behind ``ClosedLoopConfig`` and ``DaggerConfig``."""
    if isinstance(value, bool) or not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0):
        raise UserError(f"{name} must be a distance >= 0 m (0 = off), got {value!r}")


def rest_at_goal(plan: LocalPlan, pose_map, goal, radius: float, plan_speed: bool = True) -> LocalPlan:
    """The ``goal_rest`` rule for one tick: ``plan`` (in ``base_link`` of ``pose_map``, the rear-axle pose
    in ``map``) with its final rest moved onto ``goal`` (3,) [map: x, y, yaw] when that rest lies within
    ``radius`` [m] and :data:`GOAL_REST_YAW` of it; otherwise ``plan`` itself. ``radius`` <= 0: off."""
    if radius <= 0 or not plan_rest(plan, plan_speed):
        return plan
    pose_map = np.asarray(pose_map, dtype=np.float64)
    goal = np.asarray(goal, dtype=np.float64)
    raw = pose_from_frame(np.asarray(plan.poses, dtype=np.float64)[-1], pose_map)
    if not np.isfinite(raw).all():
        return plan  # a planner without headings
    dyaw = float(wrap_angle(goal[2] - raw[2]))
    if math.hypot(goal[0] - raw[0], goal[1] - raw[1]) > radius or abs(dyaw) > GOAL_REST_YAW:
        return plan
    return bend_last_run(plan, pose_to_frame(goal, pose_map)[:2], dyaw)


GOAL_HOLD_RELEASE = 1.5  # m, a held goal run is let go this far from its end: the planner plans the last stretch


def check_goal_hold(value, name: str = "goal_hold") -> None:
    """Refuse a ``goal_hold`` count that is not a whole number >= 0 (0 = off): a UserError naming ``name``."""
    if isinstance(value, bool) or not isinstance(value, int) or value < 0:
        raise UserError(f"{name} must be a whole number of direction changes >= 0 (0 = off), got {value!r}")


class GoalHold:
    """The follower option ``goal_hold`` N (needs ``goal_rest``): a car that rocks in front of the slot is
    held to its way in.

    A learned planner a few metres from the slot, the car a little askew, changes its mind from tick to
    tick -- the reverse into the slot, then a pull forward to straighten up, then the reverse again -- and
    the car rocks until the time runs out (docs/results.md, session 24: slot H0). Once the car has changed
    its direction of travel ``after`` times (the expert needs 2.7 on average), a plan that runs from the car
    to its rest on the goal in one run (bent there by ``goal_rest``) is held: followed on, whatever the
    planner plans next, until the car is within :data:`GOAL_HOLD_RELEASE` of the run's end (the planner
    plans the last stretch again, a correction included) or a newer such plan replaces it. The guard still
    guards the held run. Before that count, and with ``after`` 0, plans pass unchanged."""

    def __init__(self, after: int):
        check_goal_hold(after)
        self.after, self.changes, self._dir, self.run = int(after), 0, 0, None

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
        if self.run.stop_s - s < GOAL_HOLD_RELEASE:
            self.run = None  # near its end: the planner's own plan again
            return seg
        return self.run
