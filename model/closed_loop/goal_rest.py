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
