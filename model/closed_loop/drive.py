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
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from datagen.driving.episode import motion_shots
from model.closed_loop.control import LocalPlan, TrackerState, tracking_profile
from model.closed_loop.expert import ExpertPlanningFailed, ExpertPolicy
from model.closed_loop.follower import Follow, Follower, Tracker
from model.closed_loop.results import DriveResult
from parksim.footprint import body_centre
from parksim.geometry import pose_from_frame, wrap_angle
from parksim.rollout import Ending, EndRules, Observation, PolicyEnd, Rollout, RolloutState, run
from parksim.sim import Simulator
from parksim.tasks import Scene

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


class PlannerDriver:
    """A planner (an object with ``plan(obs) -> LocalPlan`` and ``cameras``) as a rollout policy: at each
    tick its plan through the :class:`~model.closed_loop.follower.Follower`, whose tracker drives until the
    next tick. An :class:`ExpertPlanningFailed` ends the episode (``planner_failure``). ``call_s``: wall
    time of each call [s] (a planner that renders adds its last ``render_s``)."""

    def __init__(self, planner, follower: Follower, period: int):
        self.planner, self.follower, self.period = planner, follower, period
        self.cameras = bool(getattr(planner, "cameras", False))
        self.call_s: list[float] = []

    @property
    def guard_stops(self) -> int:
        return self.follower.guard_stops

    def act(self, obs: Observation) -> Follow | PolicyEnd:
        t0 = time.perf_counter()
        try:
            plan = self.planner.plan(obs)
        except ExpertPlanningFailed as e:
            return PolicyEnd("planner_failure", str(e))
        return self.follow(obs, plan, time.perf_counter() - t0)

    def follow(self, obs: Observation, plan: LocalPlan, call_s: float) -> Follow:
        """The tick's action for ``plan`` (made elsewhere, e.g. in a batch, in ``call_s`` seconds)."""
        self.call_s.append(call_s + (self.planner.render_s[-1] if self.cameras else 0.0))
        return self.follower.follow(obs, plan)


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


def drive_setup(scene: Scene, policy, cfg: ClosedLoopConfig, seed: int, on_physics=(), on_tick=()):
    """The rollout of one task and its :class:`PlannerDriver`: the simulator at the scene's start, the
    tracker seeded ``[seed, slot index, spawn, 77]``, the follower of ``cfg`` (the expert drives with
    :meth:`ClosedLoopConfig.expert_follower`), the loop's ending rules, the hooks ``on_physics`` /
    ``on_tick``. The one set-up of the closed loop and of a DAgger collection."""
    fcfg = cfg.expert_follower() if isinstance(policy, ExpertPolicy) else cfg.follower
    sim = Simulator(scene)
    scfg = scene.config
    vcfg, dt = scfg.vehicle, scfg.physics_dt
    n_sub = int(round(scfg.physics_hz / fcfg.policy_hz))
    rng = np.random.default_rng([seed, scene.slot.index, scene.task.spawn, 77])
    st = sim.initial_state()
    tracker = Tracker(TrackerState(gear=st.vehicle.gear), tracking_profile(fcfg.tracker.profile), vcfg, dt, rng,
                      fcfg.tracker)
    cameras = bool(getattr(policy, "cameras", False))
    if fcfg.guard.enabled and not cameras:
        raise ValueError("the guard senses with the cameras: the planner must render them (cameras = True)")
    follower = Follower(fcfg, tracker, vcfg, scene.goal.as_array(), policy.calibration if fcfg.guard.enabled else None)
    driver = PlannerDriver(policy, follower, n_sub)
    rules = EndRules(max_time=cfg.max_time, success=True, settle_time=cfg.settle_time,
                     outbound_radius=cfg.outbound_radius)
    rollout = Rollout(sim, rules, n_sub, state=st, on_physics=list(on_physics), on_tick=list(on_tick),
                      renderer=policy if cameras else None)
    return rollout, driver


def _setup(scene: Scene, policy, cfg: ClosedLoopConfig, seed: int, trace: Trace | None):
    speeds = [0.0]
    rollout, driver = drive_setup(scene, policy, cfg, seed, on_physics=[lambda b, c, a: speeds.append(a.sim.vehicle.v)],
                                  on_tick=[trace.on_tick] if trace is not None else [])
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
                       tuple(driver.call_s), (v.x, v.y, v.yaw), v.v, driver.guard_stops)
