"""The expert driver as a phase machine: a :mod:`parksim.rollout` policy acting every physics step.

Per direction segment of its route the driver goes through the phases :class:`Phase`:

* ``SHIFT``: stand on the brake, dial in steering (``dry_steer`` of the target), change gear; after
  ``shift_pause`` (30 % of it when the gear is already right) and once the car is in gear -> ``WAIT``;
* ``WAIT``: the reaction time before moving off -> ``DRIVE``;
* ``DRIVE``: track the segment (:mod:`datagen.driving.controller`) until the speed profile asks to
  stop at the segment's end (its stop point: ``stop_early`` short at a gear change, with
  ``stop_noise``) -> ``STOP``;
* ``STOP``: brake to a standstill; 0.2 s after entering, once at rest, the segment is done.

A done segment leads to the next one, or -- stopped off the turning point, or at the path's end
outside the success tolerance -- to a re-plan from where the car stands (:class:`ReplanRule`); a
final stop inside the tolerance leads to ``PARK``: shift to P and hold ``park_hold`` seconds, then
the driver reports ``success``. An episode that starts in motion (a DAgger label from a moving state)
begins in ``DRIVE`` where the first segment goes the way the car moves in its gear, else in ``SHIFT``
(braking to a stop first). It ends the episode itself (:class:`parksim.rollout.PolicyEnd`) with
``planner_failure`` when a plan fails and ``timeout`` when no correction is left.
"""

from __future__ import annotations

import enum
import math

import numpy as np

from datagen.driving.controller import Hands, SegmentRef, hands_step, speed_reference, steer_target
from datagen.driving.drivers import DriverProfile
from datagen.driving.replan import ReplanRule
from datagen.driving.route import plan_for_driver
from datagen.planning.path import Path
from datagen.planning.scenario import Scenario
from parksim.geometry import clamp
from parksim.rollout import Observation, PolicyEnd
from parksim.sim import SimState
from parksim.vehicle import MOTION_THRESHOLD, Controls, Gear


class Phase(enum.IntEnum):
    """The driver's phase (recorded as its int value; :data:`datagen.driving.episode.PHASES` names them)."""

    SHIFT = 0
    WAIT = 1
    DRIVE = 2
    STOP = 3
    PARK = 4


STOP_SETTLE = 0.2  # s in STOP before a standstill counts as the segment's end


class PhaseDriver:
    """The driver of one episode (see the module docstring); acts every physics step (``period`` 1).

    ``prof``: the sampled driver profile; ``rng``: the episode's generator (stop noise, hand noise);
    ``replan``: the re-plan rule; ``plan_timeout`` [s] the wall-clock safety net of each plan and
    ``plan_expansions`` its expansion budget (what really bounds it); ``park_hold`` [s].
    After each action, :attr:`phase` and :attr:`plan_index` say what the driver was doing (the
    recorder's columns); :attr:`plans` and :attr:`plan_info` hold every plan made."""

    period = 1
    cameras = False

    def __init__(self, scn: Scenario, prof: DriverProfile, rng: np.random.Generator, replan: ReplanRule,
                 plan_timeout: float, plan_expansions: int, park_hold: float, vcfg, dt: float):
        self.scn, self.prof, self.rng, self.rule = scn, prof, rng, replan
        self.plan_expansions = plan_expansions
        self.plan_timeout, self.park_hold, self.vcfg, self.dt = plan_timeout, park_hold, vcfg, dt
        self.plans: list[Path] = []
        self.plan_info: list[dict] = []
        self.phase = Phase.SHIFT
        self.replans = 0
        self.hands: Hands | None = None
        self._last_dir = 0
        self._t_end = 0.0

    @property
    def plan_index(self) -> int:
        return max(0, len(self.plans) - 1)

    # ------------------------------------------------------------------ planning
    def _plan(self, st: SimState, start_dir: int, why: str):
        v = st.vehicle
        res = plan_for_driver(self.scn.with_start([v.x, v.y, v.yaw]), self.prof, start_dir=start_dir,
                              start_steer=v.steer, timeout_s=self.plan_timeout,
                              max_expansions=self.plan_expansions, approach=why == "start")
        self.plan_info.append({"success": res.success, "reason": res.reason, "solve_time_s": res.solve_time_s,
                               "expansions": res.expansions, "t": st.t, "why": why, **res.stats})
        if res.success:
            self.plans.append(res.path)
            self._segs, self._k = res.path.segments(), 0
        return res

    def _begin_segment(self, st: SimState) -> None:
        prof, path = self.prof, self.plans[-1]
        a, b, d = self._segs[self._k]
        self._ref = ref = SegmentRef.from_path(path, a, b, self.vcfg.wheelbase)
        self._dir = d
        self._final = self._k == len(self._segs) - 1
        self._early = 0.0 if self._final else min(prof.stop_early, 0.3 * ref.length)
        stop_s = ref.length - self._early
        stop_s += clamp(self.rng.normal(0.0, prof.stop_noise), -3 * prof.stop_noise, 3 * prof.stop_noise)
        self._stop_s = clamp(stop_s, 0.05, ref.length + 0.3)
        self._gear = Gear.D if d > 0 else Gear.R
        self._pause = prof.shift_pause * (1.0 if self._gear != st.vehicle.gear else 0.3)
        self.phase, self._t_phase, self._row = Phase.SHIFT, 0.0, 0

    def _segment_done(self, obs: Observation) -> PolicyEnd | None:
        """The car stands at the current segment's end: the next segment, a re-plan, PARK or the end."""
        st = obs.state
        self._last_dir = self._dir
        self._k += 1
        why = ""
        if not self._final:
            dev, dyaw = self.rule.deviation(st.vehicle.pose, self._ref.poses[-1])
            if not self.rule.off_point(dev, dyaw, self._early):
                self._begin_segment(st)
                return None
            why = f"stopped {dev:.2f} m / {math.degrees(dyaw):.1f} deg off the turning point"
        info = obs.info
        if not why and info.success:
            self.phase, self._t_end = Phase.PARK, st.t + self.park_hold
            return None
        if not why:
            why = f"final stop off by {info.pos_err:.2f} m / {math.degrees(info.yaw_err):.1f} deg"
        if self.rule.exhausted(self.replans):
            return PolicyEnd("timeout", f"not parked after {self.replans} corrections (pos {info.pos_err:.2f} m, "
                                        f"yaw {math.degrees(info.yaw_err):.1f} deg)")
        self.replans += 1
        res = self._plan(st, self._last_dir, why)
        if not res.success:
            return PolicyEnd("planner_failure", f"correction plan {self.replans}: {res.reason}")
        self._begin_segment(st)
        return None

    # ------------------------------------------------------------------ the policy call
    def _controls(self, gear: Gear) -> Controls:
        h = self.hands
        return Controls(h.throttle, h.brake, clamp(h.steer / self.vcfg.max_steer, -1.0, 1.0), gear)

    def act(self, obs: Observation) -> Controls | PolicyEnd:
        """The controls for the next physics step, or the driver's end of the episode."""
        st = obs.state
        prof, vcfg, dt, rng = self.prof, self.vcfg, self.dt, self.rng
        if self.hands is None:  # the first call: plan the route
            v0 = st.vehicle.v
            moving = abs(v0) > MOTION_THRESHOLD  # a start in motion (a DAgger label): drive on where it can
            d0 = (1 if v0 > 0 else -1) if moving else 0
            res = self._plan(st, d0, "start")
            if not res.success:
                return PolicyEnd("planner_failure", f"initial plan: {res.reason}")
            self.hands = Hands(steer=st.vehicle.steer, brake=0.0 if moving else 1.0)
            self._begin_segment(st)
            if moving and self._dir == d0 and st.vehicle.gear == self._gear:
                self.phase, self._t_phase = Phase.DRIVE, 0.0
        vs = st.vehicle
        while self.phase != Phase.PARK:
            delta, s, self._row, _, _ = steer_target(vs, self._ref, self._row, prof, vcfg)
            h = self.hands
            if self.phase == Phase.SHIFT:
                target = prof.dry_steer * delta if self._ref.length > 0.3 else vs.steer
                self.hands = hands_step(h, target, 0.0, vs, prof, vcfg, dt, rng, hold=True)
                if self._t_phase >= self._pause and vs.gear == self._gear:
                    self.phase, self._t_phase = Phase.WAIT, 0.0
            elif self.phase == Phase.WAIT:
                self.hands = hands_step(h, prof.dry_steer * delta, 0.0, vs, prof, vcfg, dt, rng, hold=True)
                if self._t_phase >= prof.reaction_delay:
                    self.phase, self._t_phase = Phase.DRIVE, 0.0
            elif self.phase == Phase.DRIVE:
                v_ref = speed_reference(self._ref, s, self._stop_s, h.steer, prof, abs(vs.v))
                self.hands = hands_step(h, delta, v_ref, vs, prof, vcfg, dt, rng)
                if v_ref <= 0.0:
                    self.phase, self._t_phase = Phase.STOP, 0.0
            else:  # STOP
                self.hands = hands_step(h, delta if abs(vs.v) > 0.02 else h.steer, 0.0, vs, prof, vcfg, dt, rng)
                if vs.v == 0.0 and self._t_phase > STOP_SETTLE:
                    end = self._segment_done(obs)
                    if end is not None:
                        return end
                    continue
            self._t_phase += dt
            return self._controls(self._gear)
        # PARK: shift to P and hold, then report the success
        if st.t >= self._t_end - 1e-9:
            return PolicyEnd("success")
        self.hands = hands_step(self.hands, self.hands.steer, 0.0, vs, prof, vcfg, dt, rng, hold=True)
        return self._controls(Gear.P)
