"""The follower: from a planner's plan at one policy tick to the segment the tracker drives until the next.

:class:`Follower` runs an ordered pipeline of layers (their settings: :mod:`model.closed_loop.follower_config`),
all reading one per-tick context, :class:`Tick` (the observation, the car's state, the goal, the plan as
the plan rules left it, the tracker's state, the path layer):

1. **plan rules** (:class:`PlanRule`: ``plan(tick) -> LocalPlan``): :class:`GoalRest`;
2. **path** (:class:`PathLayer`): the plan's current direction run as a followable
   :class:`~model.closed_loop.control.Segment` (the cusp rule, the plan's timing; :mod:`model.closed_loop.control`);
3. **segment rules** (:class:`SegmentRule`: ``segment(tick, seg) -> seg``): :class:`Unstick`, :class:`GoalHoldRule`;
4. **safety layer** (:class:`SafetyLayer`, a segment rule too): the guard
   (:mod:`model.closed_loop.guard`) checks the segment against what the depth cameras see, with the
   retrace (:mod:`model.closed_loop.retrace`) as its recovery;
5. **tracker** (:class:`Tracker`): the segment followed at every physics step until the next tick
   (:func:`model.closed_loop.control.track_step`).

A layer that is off is not in the pipeline: the ``basic`` preset is the path and the tracker alone.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np

from model.closed_loop.control import (
    LocalPlan,
    PathParams,
    Segment,
    TrackerParams,
    TrackerState,
    _runs,
    _smooth_motion,
    make_segment,
    track_step,
)
from model.closed_loop.follower_config import FollowerConfig
from model.closed_loop.goal_rest import GoalHold, GoalHoldParams, GoalRestParams, rest_at_goal
from model.closed_loop.guard import GuardParams, SensedMap, guard_segment, obstacle_points, to_map
from model.closed_loop.retrace import Retrace
from parksim.config import VehicleConfig
from parksim.rollout import Observation
from parksim.sim import SimState
from parksim.vehicle import Controls, VehicleState


class PathLayer:
    """The path layer: a plan (in ``base_link`` of the car's pose) as the segment to follow (in ``map``)."""

    def __init__(self, p: PathParams, vcfg: VehicleConfig):
        self.p, self.vcfg = p, vcfg

    def segment(self, plan: LocalPlan, vs: VehicleState, skip: int = 0, relabel: bool = False) -> Segment | None:
        """The run of ``plan`` to drive now from the car in state ``vs`` (``skip``, ``relabel``: see
        :func:`model.closed_loop.control.segment_path`), or None to stand."""
        return make_segment(plan, vs.pose, self.vcfg, self.p, skip=skip, gear=vs.gear.direction, relabel=relabel)

    def trail(self, plan: LocalPlan, vs: VehicleState) -> Segment | None:
        """A way back along the car's own trail (:mod:`model.closed_loop.retrace`) as a segment: its poses
        as they are, without the cusp rule."""
        return make_segment(plan, vs.pose, self.vcfg, self.p, gear=vs.gear.direction, geometry=False)


@dataclass
class Tick:
    """What every layer of one policy tick reads: the ``obs``, the car's state ``vs``, the ``goal`` (3,)
    [map] the planner was given, the ``plan`` (as the plan rules left it), ``on_goal`` (a plan rule moved its
    rest onto the goal), the tracker's state ``tracker`` at the tick, and the ``path`` layer."""

    obs: Observation
    vs: VehicleState
    goal: np.ndarray
    plan: LocalPlan
    tracker: TrackerState
    path: PathLayer
    on_goal: bool = False


class PlanRule(Protocol):
    """A rule on the plan: ``plan(tick)`` -> the plan the path layer takes."""

    def plan(self, tick: Tick) -> LocalPlan: ...


class SegmentRule(Protocol):
    """A rule on the segment: ``segment(tick, seg)`` -> the segment to follow (None: stand)."""

    def segment(self, tick: Tick, seg: Segment | None) -> Segment | None: ...


class GoalRest:
    """Plan rule: a planned rest near the goal moved onto it (:func:`model.closed_loop.goal_rest.rest_at_goal`);
    ``tick.on_goal`` says it did."""

    def __init__(self, p: GoalRestParams, path: PathParams):
        self.p, self.path = p, path

    def plan(self, tick: Tick) -> LocalPlan:
        bent = rest_at_goal(tick.plan, tick.vs.pose, tick.goal, self.p, self.path)
        tick.on_goal = bent is not tick.plan
        return bent


class Unstick:
    """Segment rule: a standing car whose plan leaves it nothing to drive (a motion label lagging the
    waypoints, which step the other way) drives the part of the run that steps against its label the way
    it steps -- the planner would see the same scene next tick, and the car would stand for good."""

    def segment(self, tick: Tick, seg: Segment | None) -> Segment | None:
        if seg is None and tick.vs.v == 0.0:
            return tick.path.segment(tick.plan, tick.vs, relabel=True)
        return seg


class GoalHoldRule:
    """Segment rule: after enough changes of direction a run from the car to its rest on the goal (bent there
    by :class:`GoalRest`) is held (:class:`model.closed_loop.goal_rest.GoalHold`)."""

    def __init__(self, p: GoalHoldParams):
        self.hold = GoalHold(p)

    def segment(self, tick: Tick, seg: Segment | None) -> Segment | None:
        one_run = len(_runs(_smooth_motion(tick.plan.motion))) == 1
        return self.hold.step(seg, tick.on_goal and one_run, tick.vs, tick.tracker.row)


class SafetyLayer:
    """The guard (:mod:`model.closed_loop.guard`): the segment stopped short of what the cameras sense; a run
    the standing car cannot drive at all counts as driven and the plan's next run is followed instead (the
    cusp comes early, where the way ends), itself guarded. With ``retrace`` (its recovery), a car held both
    ways backs out along its trail. ``calibration``: the cameras' (name -> ``K``, ``T_base_cam``).
    ``stops``: ticks at which the guard moved the stop point back."""

    def __init__(self, g: GuardParams, path: PathParams, vcfg: VehicleConfig, calibration: dict,
                 retrace: Retrace | None):
        self.g, self.path, self.vcfg, self.calibration, self.retrace = g, path, vcfg, calibration, retrace
        self.sensed = SensedMap(g.memory, g.cell)  # what the cameras saw of late (the guard's memory)
        self.stops = 0

    def segment(self, tick: Tick, seg: Segment | None) -> Segment | None:
        vs = tick.vs
        if self.retrace is not None:
            self.retrace.record(vs)
            seg = self.retrace.follow(seg, vs, tick.tracker)
        if seg is None:
            return None
        pts = self.sensed.add(to_map(obstacle_points(tick.obs.cameras, self.calibration, self.g), vs.pose))
        guarded = self._guard(seg, pts)
        self.stops += guarded is not seg
        if guarded.stop_s < self.path.min_path and vs.v == 0.0:
            nxt = self._guard(tick.path.segment(tick.plan, vs, skip=1), pts)
            if nxt is not None and nxt.stop_s >= self.path.min_path:
                if self.retrace is not None:
                    self.retrace.moving()
                return nxt
            if self.retrace is not None:
                back = self.retrace.blocked(vs, lambda sg: self._guard(sg, pts), tick.path.trail)
                if back is not None:
                    return back
        elif self.retrace is not None and vs.v != 0.0:
            self.retrace.moving()
        return guarded

    def _guard(self, seg: Segment | None, pts: np.ndarray) -> Segment | None:
        return guard_segment(seg, pts, self.vcfg, self.g, self.path)


class Follow:
    """The action of one policy tick: the tracking controller following ``seg`` (None: stand) at every
    physics step until the next tick (a :class:`parksim.rollout.Actuator`); ``plan`` is the tick's plan."""

    def __init__(self, tracker: Tracker, seg, plan: LocalPlan):
        self.tracker, self.seg, self.plan = tracker, seg, plan

    def controls(self, state: SimState) -> Controls:
        return self.tracker.step(self.seg, state.vehicle)


class Tracker:
    """The tracking controller's memory across ticks (:class:`model.closed_loop.control.TrackerState`):
    ``prof`` its driver profile, ``tp`` its settings, ``dt`` the physics step [s], ``rng`` its generator."""

    def __init__(self, ts: TrackerState, prof, vcfg, dt: float, rng: np.random.Generator, tp: TrackerParams):
        self.ts, self.prof, self.vcfg, self.dt, self.rng, self.tp = ts, prof, vcfg, dt, rng, tp
        self._last = None

    def follow(self, seg, plan: LocalPlan) -> Follow:
        ts = self.ts
        if seg is None or self._last is None or seg.ref is not self._last.ref:
            self.ts = TrackerState(ts.hands, ts.gear, ts.stand_t, 0)  # a new path: projection from its start
        self._last = seg  # the same path again (a held goal run): the projection goes on from where it was
        return Follow(self, seg, plan)

    def step(self, seg, vs) -> Controls:
        self.ts, c = track_step(self.ts, seg, vs, self.prof, self.vcfg, self.dt, self.rng, self.tp)
        return c


class Follower:
    """The follower of ``cfg`` (a :class:`FollowerConfig`) for one drive: ``tracker`` (its state carries
    across ticks), ``vcfg`` the car, ``goal`` (3,) [map] the pose the planner is given, ``calibration`` the
    cameras' (needed when the guard is on). :meth:`follow` is one policy tick."""

    def __init__(self, cfg: FollowerConfig, tracker: Tracker, vcfg: VehicleConfig, goal, calibration: dict | None):
        self.cfg, self.tracker = cfg, tracker
        self.goal = np.asarray(goal, dtype=np.float64)
        self.path = PathLayer(cfg.path, vcfg)
        self.plan_rules: list[PlanRule] = [GoalRest(cfg.goal_rest, cfg.path)] if cfg.goal_rest.enabled else []
        self.segment_rules: list[SegmentRule] = []
        if cfg.unstick.enabled:
            self.segment_rules.append(Unstick())
        if cfg.goal_hold.enabled:
            self.segment_rules.append(GoalHoldRule(cfg.goal_hold))
        self.safety: SafetyLayer | None = None
        if cfg.guard.enabled:
            if calibration is None:
                raise ValueError("the guard senses with the cameras: the planner must render them (cameras = True)")
            retrace = Retrace(cfg.retrace, cfg.path.min_path) if cfg.retrace.enabled else None
            self.safety = SafetyLayer(cfg.guard, cfg.path, vcfg, calibration, retrace)
            self.segment_rules.append(self.safety)

    @property
    def guard_stops(self) -> int:
        """Ticks at which the guard moved the stop point back (0 without a guard)."""
        return self.safety.stops if self.safety is not None else 0

    def follow(self, obs: Observation, plan: LocalPlan) -> Follow:
        """One policy tick: ``plan`` through the layers, then the tracker's action until the next tick."""
        tick = Tick(obs, obs.state.vehicle, self.goal, plan, self.tracker.ts, self.path)
        for rule in self.plan_rules:
            tick.plan = rule.plan(tick)
        seg = self.path.segment(tick.plan, tick.vs)
        for rule in self.segment_rules:
            seg = rule.segment(tick, seg)
        return self.tracker.follow(seg, tick.plan)
