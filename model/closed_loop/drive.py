"""The drive of one closed-loop task on the one rollout loop (:mod:`parksim.rollout`).

:class:`PlannerDriver` is the rollout policy: the planner's :class:`~model.closed_loop.control.LocalPlan`
at each 5 Hz tick, and :class:`Follow` -- the tracking controller (:class:`Tracker`) -- at every physics
step until the next tick. :func:`drive` (or :class:`Drive`, the same in two halves for lockstep chunks)
runs one task to its end under the loop's ending rules and turns the end into a
:class:`~model.closed_loop.results.DriveResult`; an end by time or standing still is classified as E2E
Parking does (:func:`end_outcome`). :class:`Trace` is the tick hook behind the failure videos. The
per-task orchestration (planner loading, the expert comparison, videos, worker pools) is
:mod:`model.closed_loop.runner`.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING

import numpy as np

from datagen.driving.episode import motion_shots
from model.closed_loop.commitment import average_rest, commit_stop, hold_direction
from model.closed_loop.control import (
    MIN_PATH,
    LocalPlan,
    TrackerState,
    _runs,
    _smooth_motion,
    make_segment,
    track_step,
    tracking_profile,
)
from model.closed_loop.expert import ExpertPlanningFailed, ExpertPolicy
from model.closed_loop.finish import Finisher
from model.closed_loop.goal_rest import GoalHold, rest_at_goal
from model.closed_loop.guard import SensedMap, guard_segment, obstacle_points, to_map
from model.closed_loop.results import DriveResult
from model.closed_loop.retrace import Retrace
from parksim.footprint import body_centre
from parksim.geometry import pose_from_frame, wrap_angle
from parksim.rollout import Ending, EndRules, Observation, PolicyEnd, Rollout, RolloutState, run
from parksim.sim import SimState, Simulator
from parksim.tasks import Scene
from parksim.vehicle import Controls

if TYPE_CHECKING:
    from model.closed_loop.runner import ClosedLoopConfig

PARKED_YAW_TOL = math.radians(10.0)  # heading tolerance of a car parked in another slot (either way)


# ---------------------------------------------------------------------------------------------- the loop
def in_slot(center, slot) -> bool:
    """Body centre (2,) inside the painted rectangle of ``slot``."""
    dx, dy = center[0] - slot.x, center[1] - slot.y
    c, s = math.cos(slot.yaw), math.sin(slot.yaw)
    return abs(c * dx + s * dy) <= slot.depth / 2 and abs(-s * dx + c * dy) <= slot.width / 2


def end_outcome(scene: Scene, pose, speed: float) -> str:
    """The E2E Parking classification of an episode that ran out of time (see the module docstring)."""
    cfg = scene.config
    if abs(speed) >= cfg.stop_speed:
        return "timeout"
    center = body_centre(pose[0], pose[1], pose[2], cfg.vehicle.center_offset)
    if in_slot(center, scene.slot):
        return "target_fail"
    for slot in scene.lot.slots:
        if slot.index != scene.slot.index and in_slot(center, slot):
            d = abs(float(wrap_angle(pose[2] - slot.yaw)))
            if min(d, math.pi - d) <= PARKED_YAW_TOL:
                return "non_target_success"
    return "timeout"


@dataclass
class Trace:
    """What one drive did, at the policy rate: ``t`` [s], rear-axle ``pose`` (3,) in map, speed ``v``
    [m/s], ``gear`` and the plan (map x, y of its poses and their motion states) made at that tick."""

    t: list = field(default_factory=list)
    pose: list = field(default_factory=list)
    v: list = field(default_factory=list)
    gear: list = field(default_factory=list)
    plan_xy: list = field(default_factory=list)
    plan_motion: list = field(default_factory=list)

    def on_tick(self, state: RolloutState, action: Follow) -> None:
        """The rollout loop's tick hook: the pose and the plan of this tick."""
        vs, plan = state.sim.vehicle, action.plan
        self.t.append(state.sim.t)
        self.pose.append(vs.pose)
        self.v.append(vs.v)
        self.gear.append(int(vs.gear))
        self.plan_xy.append(pose_from_frame(plan.poses, vs.pose)[:, :2] if len(plan.poses) else np.zeros((0, 2)))
        self.plan_motion.append(np.asarray(plan.motion))


class Follow:
    """The action of one policy tick: the tracking controller following ``seg`` (None: stand) at every
    physics step until the next tick (a :class:`parksim.rollout.Actuator`); ``plan`` is the tick's plan."""

    def __init__(self, tracker: Tracker, seg, plan: LocalPlan):
        self.tracker, self.seg, self.plan = tracker, seg, plan

    def controls(self, state: SimState) -> Controls:
        return self.tracker.step(self.seg, state.vehicle)


class Tracker:
    """The tracking controller's memory across ticks (:class:`model.closed_loop.control.TrackerState`)."""

    def __init__(self, ts: TrackerState, prof, vcfg, dt: float, rng: np.random.Generator, shift_pause: float):
        self.ts, self.prof, self.vcfg, self.dt, self.rng, self.shift_pause = ts, prof, vcfg, dt, rng, shift_pause
        self._last = None

    def follow(self, seg, plan: LocalPlan) -> Follow:
        ts = self.ts
        if seg is None or self._last is None or seg.ref is not self._last.ref:
            self.ts = TrackerState(ts.hands, ts.gear, ts.stand_t, 0)  # a new path: projection from its start
        self._last = seg  # the same path again (a held goal run): the projection goes on from where it was
        return Follow(self, seg, plan)

    def step(self, seg, vs) -> Controls:
        self.ts, c = track_step(self.ts, seg, vs, self.prof, self.vcfg, self.dt, self.rng, self.shift_pause)
        return c


class PlannerDriver:
    """A planner (an object with ``plan(obs) -> LocalPlan`` and ``cameras``) as a rollout policy: at
    each tick its plan's first direction segment, followed by the tracker until the next tick. An
    :class:`ExpertPlanningFailed` ends the episode (``planner_failure``). ``call_s``: wall time of each
    call [s] (a planner that renders adds its last ``render_s``)."""

    def __init__(self, planner, tracker: Tracker, period: int, vcfg, reach_tol: float, path_fit: str,
                 stop_commit: bool = False, cusp_geometry: bool = True, guard: bool = False,
                 finisher: Finisher | None = None, plan_speed: bool = False, direction_hold: int = 0,
                 rest_average: int = 0, goal_rest: float = 0.0, goal=None, goal_hold: int = 0,
                 unstick: bool = False, retrace: bool = False):
        self.planner, self.tracker, self.period = planner, tracker, period
        self.goal_hold = GoalHold(goal_hold) if goal_hold and goal_rest > 0 else None  # it holds goal_rest's runs
        self.unstick = bool(unstick)
        self.retrace = Retrace() if retrace else None
        if goal_rest > 0 and goal is None:
            raise ValueError("the goal_rest option moves a rest onto the goal: the driver needs the goal pose")
        self.goal_rest = float(goal_rest)
        self.goal = None if goal is None else np.asarray(goal, dtype=np.float64)
        self.direction_hold, self.held = int(direction_hold), None
        self.rest_average, self.rests, self.ticks = int(rest_average), (), 0
        self.finisher = finisher
        self.vcfg, self.reach_tol, self.path_fit = vcfg, reach_tol, path_fit
        self.stop_commit, self.committed = bool(stop_commit), None
        self.cusp_geometry = bool(cusp_geometry)
        self.plan_speed = bool(plan_speed)
        self.cameras = bool(getattr(planner, "cameras", False))
        if guard and not self.cameras:
            raise ValueError("the guard senses with the cameras: the planner must render them (cameras = True)")
        self.guard = bool(guard)
        self.sensed = SensedMap()  # what the cameras saw of late (the guard's memory)
        self.guard_stops = 0  # ticks at which the guard moved the stop point back
        self.call_s: list[float] = []

    @classmethod
    def for_config(cls, planner, tracker: Tracker, period: int, vcfg, cfg: ClosedLoopConfig,
                   finisher: Finisher | None = None, goal=None) -> PlannerDriver:
        """The driver with the follower settings of ``cfg`` (cusp rule, path fit, follower options; the
        ``finish`` option's :class:`~model.closed_loop.finish.Finisher`, made by the caller, who knows the task,
        as it knows the ``goal`` (3,) [map], the pose the planner is given, which ``goal_rest`` needs)."""
        return cls(planner, tracker, period, vcfg, cfg.reach_tol, cfg.path_fit, cfg.stop_commit, cfg.cusp_geometry,
                   cfg.guard, finisher, cfg.plan_speed, cfg.direction_hold, cfg.rest_average, cfg.goal_rest, goal,
                   cfg.goal_hold, cfg.unstick, cfg.retrace)

    def act(self, obs: Observation) -> Follow | PolicyEnd:
        t0 = time.perf_counter()
        plan = LocalPlan.hold()  # replaced by the expert's in follow() once the finish option has taken over
        if self.finisher is None or not self.finisher.due(obs):
            try:
                plan = self.planner.plan(obs)
            except ExpertPlanningFailed as e:
                return PolicyEnd("planner_failure", str(e))
        return self.follow(obs, plan, time.perf_counter() - t0)

    def follow(self, obs: Observation, plan: LocalPlan, call_s: float) -> Follow | PolicyEnd:
        """The tick's action for ``plan`` (made elsewhere, e.g. in a batch, in ``call_s`` seconds). Once the
        ``finish`` option has taken over, the expert's plan replaces it."""
        if self.finisher is not None and self.finisher.due(obs):
            t0 = time.perf_counter()
            try:
                plan = self.finisher.plan(obs)
            except ExpertPlanningFailed as e:
                return PolicyEnd("planner_failure", str(e))
            call_s += time.perf_counter() - t0
        self.call_s.append(call_s + (self.planner.render_s[-1] if self.cameras else 0.0))
        vs = obs.state.vehicle
        self.ticks += 1
        if self.retrace is not None:
            self.retrace.record(vs)
        if self.rest_average > 1:
            plan, self.rests = average_rest(plan, vs.pose, self.rests, self.rest_average, self.ticks,
                                            self.plan_speed)
        on_goal = False
        if self.goal_rest > 0:
            bent = rest_at_goal(plan, vs.pose, self.goal, self.goal_rest, self.plan_speed)
            on_goal, plan = bent is not plan, bent
        seg = make_segment(plan, vs.pose, self.vcfg, self.reach_tol, self.path_fit,
                           cusp_geometry=self.cusp_geometry, plan_speed=self.plan_speed, gear=vs.gear.direction)
        if seg is None and vs.v == 0.0 and self.cusp_geometry and self.unstick:
            # a standing car whose plan has nothing to drive stands for good (the planner sees the same scene
            # next tick): the part of a run its geometry cuts off goes the way its waypoints step
            seg = make_segment(plan, vs.pose, self.vcfg, self.reach_tol, self.path_fit, cusp_geometry=True,
                               plan_speed=self.plan_speed, gear=vs.gear.direction, relabel=True)
        if self.goal_hold is not None:
            one_run = len(_runs(_smooth_motion(plan.motion))) == 1
            seg = self.goal_hold.step(seg, on_goal and one_run, vs, self.tracker.ts.row)
        if self.direction_hold > 1:
            seg, self.held = hold_direction(seg, self.held, self.direction_hold)
        if self.stop_commit:
            seg, self.committed = commit_stop(seg, self.committed, obs.state.vehicle.v == 0.0)
        if self.retrace is not None:
            seg = self.retrace.follow(seg, vs, self.tracker.ts)
        if self.guard and seg is not None:
            seg = self._guarded(obs, plan, seg)
        return self.tracker.follow(seg, plan)

    def _guarded(self, obs: Observation, plan: LocalPlan, seg):
        """The guard's segment (:mod:`model.closed_loop.guard`): ``seg`` stopped short of what the cameras
        sense; a run the standing car cannot drive at all counts as driven, and the plan's next run is
        followed instead (the cusp comes early, where the way ends), itself guarded."""
        vs = obs.state.vehicle
        pts = self.sensed.add(to_map(obstacle_points(obs.cameras, self.planner.calibration), vs.pose))
        guarded = guard_segment(seg, pts, self.vcfg)
        self.guard_stops += guarded is not seg
        if guarded.stop_s < MIN_PATH and vs.v == 0.0:
            nxt = make_segment(plan, vs.pose, self.vcfg, self.reach_tol, self.path_fit,
                               cusp_geometry=self.cusp_geometry, skip=1, plan_speed=self.plan_speed,
                               gear=vs.gear.direction)
            nxt = guard_segment(nxt, pts, self.vcfg)
            if nxt is not None and nxt.stop_s >= MIN_PATH:
                if self.retrace is not None:
                    self.retrace.moving()
                return nxt
            if self.retrace is not None:
                back = self.retrace.blocked(vs, lambda sg: guard_segment(sg, pts, self.vcfg), self._trail_segment)
                if back is not None:
                    return back
        elif self.retrace is not None and vs.v != 0.0:
            self.retrace.moving()
        return guarded

    def _trail_segment(self, plan: LocalPlan, vs):
        """The retrace option's plan (in ``base_link``) as a followable segment."""
        return make_segment(plan, vs.pose, self.vcfg, self.reach_tol, self.path_fit, cusp_geometry=False,
                            plan_speed=False, gear=vs.gear.direction)


def drive(scene: Scene, policy, cfg: ClosedLoopConfig, seed: int = 0, trace: Trace | None = None) -> DriveResult:
    """Drive ``policy`` (an object with ``plan(obs: parksim.rollout.Observation) -> LocalPlan``; with
    ``cameras = True`` the observation holds the camera views, rendered by its ``render(pose)``) on
    ``scene`` on the rollout loop until the episode ends; returns the :class:`DriveResult`."""
    d = Drive(scene, policy, cfg, seed, trace)
    return d.result(run(d.rollout, d.driver))


class Drive:
    """One task's drive set up on the rollout loop (what :func:`drive` runs): ``rollout``, its
    :class:`PlannerDriver` ``driver``; :meth:`result` turns the rollout's end into the :class:`DriveResult`.
    The tracker's seed is ``[seed, slot index, spawn, 77]``."""

    def __init__(self, scene: Scene, policy, cfg: ClosedLoopConfig, seed: int = 0, trace: Trace | None = None):
        self.scene, self.cfg = scene, cfg
        self.rollout, self.driver, self._speeds = _setup(scene, policy, cfg, seed, trace)

    def result(self, end) -> DriveResult:
        return _drive_result(self.scene, self.cfg, end, self.driver, self._speeds)


def expert_follower(cfg: ClosedLoopConfig) -> ClosedLoopConfig:
    """``cfg`` as the expert drives it: its own paths, without the follower's guard, goal rest, goal hold,
    unstick and retrace (which are for a planner's plans; the expert plans around the lot's cars and to the
    goal itself)."""
    return replace(cfg, guard=False, goal_rest=0.0, goal_hold=0, unstick=False, retrace=False)


def _setup(scene: Scene, policy, cfg: ClosedLoopConfig, seed: int, trace: Trace | None):
    if isinstance(policy, ExpertPolicy):
        cfg = expert_follower(cfg)
    sim = Simulator(scene)
    scfg = scene.config
    vcfg, dt = scfg.vehicle, scfg.physics_dt
    n_sub = int(round(scfg.physics_hz / cfg.policy_hz))
    rng = np.random.default_rng([seed, scene.slot.index, scene.task.spawn, 77])
    st = sim.initial_state()
    expert = tracking_profile(cfg.driver)
    # the expert drives as itself; a planner's plans (the oracle's too) are followed by the follower's tracker
    profile = expert if isinstance(policy, ExpertPolicy) else tracking_profile(cfg.tracker)
    tracker = Tracker(TrackerState(gear=st.vehicle.gear), profile, vcfg, dt, rng, cfg.shift_pause)
    finisher = Finisher(scene, cfg.finish, expert, seed) if cfg.finish > 0 else None
    driver = PlannerDriver.for_config(policy, tracker, n_sub, vcfg, cfg, finisher, scene.goal.as_array())
    speeds = [0.0]
    rules = EndRules(max_time=cfg.max_time, success=True, settle_time=cfg.settle_time,
                     outbound_radius=cfg.outbound_radius)
    rollout = Rollout(sim, rules, n_sub, state=st, on_physics=[lambda b, c, a: speeds.append(a.sim.vehicle.v)],
                      on_tick=[trace.on_tick] if trace is not None else [],
                      renderer=policy if driver.cameras else None)
    return rollout, driver, speeds


def _drive_result(scene: Scene, cfg: ClosedLoopConfig, end, driver: PlannerDriver, speeds: list) -> DriveResult:
    st, info = end.sim, end.info
    v = st.vehicle
    if end.ending in (Ending.SETTLED, Ending.TIME_LIMIT):
        outcome = end_outcome(scene, v.pose, v.v)
    elif end.ending is Ending.OUTBOUND:
        outcome = "outbound"
    elif end.ending is Ending.POLICY:
        outcome = end.label
    else:
        outcome = end.ending.value  # success, collision
    reason = end.reason
    if end.ending is Ending.OUTBOUND:
        reason = f"left the lot / the {cfg.outbound_radius:g} m area at t={st.t:.2f} s"
    n_shots, shifts = motion_shots(np.asarray(speeds))
    return DriveResult(outcome, reason, round(st.t, 6), info.pos_err, math.degrees(info.yaw_err), shifts, n_shots,
                       tuple(driver.call_s), (v.x, v.y, v.yaw), v.v, driver.guard_stops,
                       driver.finisher.at_s if driver.finisher is not None else None)
