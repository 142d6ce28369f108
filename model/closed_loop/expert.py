"""The datagen expert as a closed-loop policy: the reference row of ``parksim closed-loop``.

:class:`ExpertPolicy` plans the task once with the expert's planner as a driver plans it
(:func:`datagen.driving.route.plan_for_driver`: Hybrid A* with Reeds-Shepp expansion and that
driver's route preferences) and, at every policy tick, hands the loop the next ``window`` metres of
its path from where the car is -- in ``base_link``, with the path's direction as motion states --
exactly the :class:`model.closed_loop.control.LocalPlan` a trained planner gives. The same tracking
controller then drives both, so the two rows differ only in the planner.

Progress along the path goes by direction segment: when the car stands at the end of a segment it
moves on to the next one, or -- if it stopped more than ``replan_pos_dev`` / ``replan_yaw_dev`` away
from the gear-change point, or stood at the path's end outside the success tolerance -- it re-plans
from where the car stands (a correction shot), by the datagen drivers' own rule
(:class:`datagen.driving.replan.ReplanRule`, at most ``max_replans`` times). A failed plan raises :class:`ExpertPlanningFailed` (the task's outcome is then
``planner_failure``; it is never replaced by anything).
"""

from __future__ import annotations

import time

import numpy as np

from datagen.driving.controller import SegmentRef
from datagen.driving.drivers import DriverProfile
from datagen.driving.replan import DEFAULT_REPLAN, ReplanRule
from datagen.driving.route import plan_for_driver
from datagen.planning.scenario import Scenario
from model.closed_loop.control import LocalPlan
from parksim.geometry import pose_to_frame
from parksim.rollout import Observation
from parksim.tasks import Scene, scenario_dict


class ExpertPlanningFailed(RuntimeError):
    """The expert's planner found no path (from the start or for a correction)."""


class ExpertPolicy:
    """See the module docstring. ``profile`` sets the route preferences (the tracking profile of the
    loop); ``plan_timeout`` [s] is each solve's wall-clock safety net (the solves are bounded by
    expansions; one past it fails, reported as such); ``replan`` is the re-plan rule; ``window`` [m] is the
    look-ahead handed to the loop;
    ``min_segment`` [m] the loop's :func:`model.closed_loop.control.segment_path` setting (a segment with
    that little left counts as driven, as the tracker skips such a rest)."""

    name = "expert"
    cameras = False  # it plans from the state alone

    def __init__(self, scene: Scene, profile: DriverProfile, plan_timeout: float = 120.0,
                 replan: ReplanRule = DEFAULT_REPLAN, window: float = 8.0, min_segment: float = 0.15):
        self.scene, self.profile, self.min_segment = scene, profile, min_segment
        self.plan_timeout, self.rule, self.window = plan_timeout, replan, window
        self.wheelbase = scene.config.vehicle.wheelbase
        self.scn = Scenario.from_dict(scenario_dict(scene))
        self.replans = 0
        self.plan_times: list[float] = []
        self._new_path(scene.start.as_array(), 0, 0.0)

    # ------------------------------------------------------------------ planning
    def _new_path(self, pose, start_dir: int, start_steer: float) -> None:
        t0 = time.perf_counter()
        res = plan_for_driver(self.scn.with_start([float(v) for v in pose]), self.profile, start_dir=start_dir,
                              start_steer=start_steer, timeout_s=self.plan_timeout)
        self.plan_times.append(time.perf_counter() - t0)
        if not res.success:
            what = "initial plan" if not self.plan_times[:-1] else f"correction plan {self.replans}"
            raise ExpertPlanningFailed(f"{what}: {res.reason}")
        self.path = res.path
        self.segs = self.path.segments()
        self.k, self.row = 0, 0
        self._ref = None

    def _segment_ref(self) -> SegmentRef:
        if self._ref is None:
            a, b, _ = self.segs[self.k]
            self._ref = SegmentRef.from_path(self.path, a, b, self.wheelbase)
        return self._ref

    # ------------------------------------------------------------------ the policy call
    def plan(self, obs: Observation) -> LocalPlan:
        """The next ``window`` metres of the expert's path from the car's rear-axle pose (map), as a LocalPlan."""
        vs = obs.state.vehicle
        pose, speed, steer = np.asarray(vs.pose, dtype=np.float64), vs.v, vs.steer
        for _ in range(len(self.segs) + 2):  # advance over segments the car has finished
            ref = self._segment_ref()
            s, row, _, _ = ref.project(pose[0], pose[1], self.row)
            self.row = row
            stopped = abs(speed) < 0.02
            # standing at its end: within what the tracker would skip (min_segment), or near a longer one's end
            if not (stopped and ref.length - s <= max(self.min_segment, min(0.3, 0.5 * ref.length))):
                break
            dev, dyaw = self.rule.deviation(pose, ref.poses[-1])
            last = self.k == len(self.segs) - 1
            if not last and not self.rule.off_point(dev, dyaw):
                self.k, self.row, self._ref = self.k + 1, 0, None
                continue
            # stopped off the gear-change point, or at the end outside the tolerance: correct
            if self.rule.exhausted(self.replans):
                return LocalPlan.hold()
            self.replans += 1
            self._new_path(pose, ref.direction, steer)
        a, b, _ = self.segs[self.k]
        first = min(a + self.row + 1, b)
        s = self.path.s
        last = int(np.searchsorted(s, s[first] + self.window, side="right")) - 1
        last = max(first, min(last, len(s) - 1))
        rows = np.arange(first, last + 1)
        local = pose_to_frame(self.path.poses[rows], pose)
        open_end = bool(last < len(s) - 1 and last not in set(self.path.cusps.tolist()))
        return LocalPlan(local, self.path.direction[rows].astype(np.int8), open_end)
