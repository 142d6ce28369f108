"""The follower option ``finish``: the expert finishes the last metre (outside help, off by default).

``parksim closed-loop --finish R`` (:attr:`model.closed_loop.runner.ClosedLoopConfig.finish`): once the car
stands still within ``R`` metres of the goal (the success test's rear-axle position error) and is not
parked within the success tolerance, the planner is relieved for the rest of the task: the oracle
(:class:`model.closed_loop.oracle.OraclePolicy`, the Hybrid A* expert's own future from that pose, in the
model's output format) plans every later tick, through the same follower. It is the closed-loop form of
"finish the manoeuvre with a Reeds-Shepp shot" that some parking stacks put behind a learned planner.

A row with the option measures how far the planner alone brings the car: a task it parks means the
planner reached a standstill within ``R`` of the goal without a collision, and the expert could park
from there. It is help from outside the model -- report it in its own row, never as the planner's.

The takeover is tried once: when the expert cannot plan from that pose, the planner keeps driving
(``failed`` is set). Everything is a function of the task and its seed.
"""

from __future__ import annotations

from model.closed_loop.control import LocalPlan
from model.closed_loop.expert import ExpertPlanningFailed
from model.closed_loop.oracle import OraclePolicy, OracleSpec
from parksim.rollout import Observation
from parksim.tasks import Scene, success_errors, success_from_errors


class Finisher:
    """See the module docstring. ``radius`` [m] > 0; ``profile``: the loop's tracking profile (the oracle's
    driver); ``seed``: the task's seed. ``at_s``: sim time [s] of the takeover (None before it)."""

    def __init__(self, scene: Scene, radius: float, profile, seed: int):
        if not radius > 0:
            raise ValueError(f"finish radius must be positive, got {radius!r}")
        self.scene, self.radius, self.profile, self.seed = scene, float(radius), profile, int(seed)
        self.oracle: OraclePolicy | None = None
        self.at_s: float | None = None
        self.failed = False

    def due(self, obs: Observation) -> bool:
        """Whether the expert drives from this tick on (taking over now if the car stands within the
        radius, outside the success tolerance, and no takeover has been tried yet)."""
        if self.oracle is not None:
            return True
        if self.failed:
            return False
        vs = obs.state.vehicle
        if vs.v != 0.0:
            return False
        pe, ye = success_errors(vs.pose, self.scene.goal)
        if pe > self.radius or success_from_errors(pe, ye, 0.0, self.scene.config):
            return False
        try:
            self.oracle = OraclePolicy(self.scene, OracleSpec(), self.profile, self.seed, start=vs.pose)
        except ExpertPlanningFailed:
            self.failed = True
            return False
        self.at_s = float(obs.state.t)
        return True

    def plan(self, obs: Observation) -> LocalPlan:
        """The expert's plan of this tick (call only when :meth:`due`)."""
        return self.oracle.plan(obs)
