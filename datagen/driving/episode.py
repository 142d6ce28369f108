"""Episode runner: task + driver + seed -> plan -> drive parksim at the physics rate -> record.

``run_episode(task, driver, seed)`` builds the task's scene, lets the driver plan the route
(:mod:`datagen.driving.route`), and drives :class:`parksim.sim.Simulator` one physics step at a
time (the driver acts every physics step, 50 Hz by default) through throttle, brake, steering and
gear: per direction segment a gear change with a pause (and, if the driver does that, steering
while stopped), a wait of the reaction time, tracking to a stop at the segment's end
(:mod:`datagen.driving.controller`). A stop far from the planned gear-change point, or a final stop
outside the success tolerance, makes the driver re-plan from where the car stands and drive
again -- correction shots -- until success, a contact, or the time limit.

Outcomes (never hidden or replaced): ``success`` (stopped with position error < 0.25 m and
heading error < 2.5 deg, no contact at any physics step), ``collision`` (the footprint touched an
obstacle or left the lot at some physics step; the episode ends there), ``timeout`` (sim time
limit or correction limit reached) and ``planner_failure`` (no route from the start or from a
correction stop). Invalid spawns raise :class:`parksim.errors.InvalidSpawn` (callers skip them).

Determinism: every random choice comes from ``numpy.random.default_rng([seed, slot, spawn,
driver])``; planning is bounded by expansion counts (its wall-clock limit is a generous safety
net), so the same arguments drive the same episode.
"""

from __future__ import annotations

import math
import time
import zlib
from dataclasses import dataclass, field

import numpy as np

from datagen.driving.controller import Hands, SegmentRef, hands_step, speed_reference, steer_target
from datagen.driving.route import plan_for_driver
from datagen.driving.drivers import DriverProfile, get_profile
from datagen.planning.hybrid_astar import PlanResult
from datagen.planning.path import Path
from datagen.planning.scenario import Scenario
from parksim.config import SimConfig
from parksim.geometry import clamp
from parksim.sim import Simulator, SimState
from parksim.tasks import Scene, Task, make_scene, require_valid, scenario_dict
from parksim.vehicle import Controls, Gear

OUTCOMES = ("success", "collision", "timeout", "planner_failure")
STATE_COLUMNS = ("x", "y", "yaw", "v", "steer", "accel", "yaw_rate")
CONTROL_COLUMNS = ("throttle", "brake", "steer")
PHASES = ("shift", "wait", "drive", "stop", "park")


@dataclass(frozen=True)
class EpisodeConfig:
    """Limits of one episode: sim time [s], correction re-plans, planner time per plan [s], the
    deviation at a gear-change stop that makes the driver re-plan [m, rad] (on top of the distance
    the driver meant to stop early), and how long the car stands in P at the end [s]."""

    max_time: float = 150.0
    max_replans: int = 8
    plan_timeout: float = 8.0
    replan_pos_dev: float = 0.25
    replan_yaw_dev: float = math.radians(5.0)
    park_hold: float = 0.6

    def __post_init__(self) -> None:
        if not (self.max_time > 0 and self.max_replans >= 0 and self.plan_timeout > 0 and self.park_hold >= 0):
            raise ValueError("episode limits must be positive")


@dataclass(frozen=True)
class EpisodeResult:
    """One driven episode, sampled at the physics rate ``1 / dt`` (50 Hz by default).

    Arrays (N samples; sample ``i`` is at time ``t[i]``; sample 0 is the start at rest):

    * ``t`` (N,) seconds from the start;
    * ``state`` (N, 7) float64, columns :data:`STATE_COLUMNS`: rear-axle ``x, y`` [m] and ``yaw``
      [rad] in ``map``, signed speed ``v`` [m/s] (negative reversing), road-wheel ``steer`` [rad,
      + left], ``accel`` [m/s^2], ``yaw_rate`` [rad/s];
    * ``gear`` (N,) int8: the car's gear (:class:`parksim.vehicle.Gear` values P=0 R=1 N=2 D=3);
    * ``controls`` (N, 3) float64, columns :data:`CONTROL_COLUMNS`: the driver's throttle and brake
      in [0, 1] and steering in [-1, 1] (fraction of the 30 deg lock) applied from ``t[i]`` to
      ``t[i + 1]`` (the last row is the final hold); ``control_gear`` (N,) int8 the requested gear;
    * ``clearance`` (N,) [m] footprint-to-nearest-obstacle distance; ``contact`` (N,) bool;
    * ``phase`` (N,) int8 index into :data:`PHASES`; ``plan_index`` (N,) int16: which of ``plans``
      the driver was following.

    ``plans`` are the routes driven (the first plan, then each re-plan), with ``plan_info`` (one
    dict per planning attempt: ``why`` it was planned, success, solve time, shots, staging).
    ``n_shots``/``gear_switches`` count direction changes of the *driven* motion (forward
    ``v > 0.05``, reverse ``v < -0.05`` m/s, stationary samples do not count), as the paper
    labels its data.
    """

    task: Task
    driver: str
    seed: int
    outcome: str
    reason: str
    dt: float
    t: np.ndarray
    state: np.ndarray
    gear: np.ndarray
    controls: np.ndarray
    control_gear: np.ndarray
    clearance: np.ndarray
    contact: np.ndarray
    phase: np.ndarray
    plan_index: np.ndarray
    plans: tuple[Path, ...]
    plan_info: tuple[dict, ...]
    final_pos_err: float
    final_yaw_err: float
    n_shots: int
    gear_switches: int
    profile: dict = field(repr=False, default_factory=dict)
    sim_config: dict = field(repr=False, default_factory=dict)
    wall_time_s: float = 0.0

    @property
    def success(self) -> bool:
        return self.outcome == "success"

    @property
    def duration(self) -> float:
        return float(self.t[-1])


def motion_shots(v: np.ndarray, threshold: float = 0.05) -> tuple[int, int]:
    """``(n_shots, gear_switches)`` of a speed trace by the paper's motion-state labels."""
    s = np.where(v > threshold, 1, np.where(v < -threshold, -1, 0))
    m = s[s != 0]
    if len(m) == 0:
        return 0, 0
    sw = int(np.sum(m[1:] != m[:-1]))
    return sw + 1, sw


class _Recorder:
    def __init__(self):
        self.rows: list[tuple] = []

    def add(self, st: SimState, c: Controls, clearance: float, contact: bool, phase: int, plan_i: int):
        v = st.vehicle
        self.rows.append((st.t, v.x, v.y, v.yaw, v.v, v.steer, v.accel, v.yaw_rate, int(v.gear),
                          c.throttle, c.brake, c.steer, int(c.gear), clearance, contact, phase, plan_i))

    def arrays(self):
        a = np.array(self.rows, dtype=np.float64).reshape(-1, 17)
        return (a[:, 0].copy(), a[:, 1:8].copy(), a[:, 8].astype(np.int8), a[:, 9:12].copy(), a[:, 12].astype(np.int8),
                a[:, 13].copy(), a[:, 14].astype(bool), a[:, 15].astype(np.int8), a[:, 16].astype(np.int16))


def _driver_index(name: str) -> int:
    return zlib.crc32(name.encode()) & 0x7FFFFFFF


def run_episode(task: Task | Scene, driver: DriverProfile | str, seed: int, cfg: SimConfig | None = None,
                ep: EpisodeConfig | None = None) -> EpisodeResult:
    """Drive one episode (see the module docstring). ``task`` may be a prepared :class:`Scene`."""
    t_wall = time.perf_counter()
    scene = task if isinstance(task, Scene) else make_scene(task, cfg or SimConfig())
    require_valid(scene)
    cfg = scene.config
    ep = ep or EpisodeConfig()
    base = get_profile(driver) if isinstance(driver, str) else driver
    rng = np.random.default_rng([int(seed), scene.slot.index, scene.task.spawn, _driver_index(base.name)])
    prof = base.sample(rng)
    vcfg = cfg.vehicle
    dt = cfg.physics_dt
    sim = Simulator(scene)
    scn = Scenario.from_dict(scenario_dict(scene))
    st = sim.initial_state(Gear.P)
    rec = _Recorder()
    cur = sim.observe(st)  # contact info of the current state ``st``
    plans: list[Path] = []
    infos: list[dict] = []

    def finish(outcome: str, reason: str, last: Controls) -> EpisodeResult:
        info = sim.observe(st)
        rec.add(st, last, info.clearance, info.collided, PHASES.index("park"), max(0, len(plans) - 1))
        t, state, gear, controls, cgear, clr, contact, phase, pidx = rec.arrays()
        n_shots, sw = motion_shots(state[:, 3])
        return EpisodeResult(scene.task, base.name, int(seed), outcome, reason, dt, t, state, gear, controls, cgear,
                             clr, contact, phase, pidx, tuple(plans), tuple(infos), info.pos_err, info.yaw_err,
                             n_shots, sw, prof.to_dict(), cfg.to_dict(), time.perf_counter() - t_wall)

    def new_plan(start_dir: int, why: str) -> PlanResult:
        v = st.vehicle
        res = plan_for_driver(scn.with_start([v.x, v.y, v.yaw]), prof, start_dir=start_dir, start_steer=v.steer,
                              timeout_s=ep.plan_timeout)
        infos.append({"success": res.success, "reason": res.reason, "solve_time_s": res.solve_time_s,
                      "expansions": res.expansions, "t": st.t, "why": why, **res.stats})
        if res.success:
            plans.append(res.path)
        return res

    hold = Controls(0.0, 1.0, 0.0, Gear.P)
    res = new_plan(0, "start")
    if not res.success:
        return finish("planner_failure", f"initial plan: {res.reason}", hold)

    hands = Hands(steer=st.vehicle.steer, brake=1.0)
    last_dir = 0
    replans = 0
    while True:
        path = plans[-1]
        segs = path.segments()
        k = 0
        replan_reason = ""
        while k < len(segs):
            a, b, d = segs[k]
            ref = SegmentRef.from_path(path, a, b, vcfg.wheelbase)
            final = k == len(segs) - 1
            early = 0.0 if final else min(prof.stop_early, 0.3 * ref.length)
            stop_s = ref.length - early
            stop_s += clamp(rng.normal(0.0, prof.stop_noise), -3 * prof.stop_noise, 3 * prof.stop_noise)
            stop_s = clamp(stop_s, 0.05, ref.length + 0.3)
            gear = Gear.D if d > 0 else Gear.R
            pause = prof.shift_pause * (1.0 if gear != st.vehicle.gear else 0.3)
            phase, t_phase, row = 0, 0.0, 0
            while True:
                if st.t >= ep.max_time:
                    return finish("timeout", f"no success within {ep.max_time:.0f} s", hold)
                vs = st.vehicle
                delta, s, row, e, th = steer_target(vs, ref, row, prof, vcfg)
                if phase == 0:  # shift: stand on the brake, dial in steering, change gear
                    target = prof.dry_steer * delta if ref.length > 0.3 else vs.steer
                    hands = hands_step(hands, target, 0.0, vs, prof, vcfg, dt, rng, hold=True)
                    if t_phase >= pause and vs.gear == gear:
                        phase, t_phase = 1, 0.0
                elif phase == 1:  # reaction before moving off
                    hands = hands_step(hands, prof.dry_steer * delta, 0.0, vs, prof, vcfg, dt, rng, hold=True)
                    if t_phase >= prof.reaction_delay:
                        phase, t_phase = 2, 0.0
                elif phase == 2:  # drive the segment
                    v_ref = speed_reference(ref, s, stop_s, hands.steer, prof, abs(vs.v))
                    hands = hands_step(hands, delta, v_ref, vs, prof, vcfg, dt, rng)
                    if v_ref <= 0.0:
                        phase, t_phase = 3, 0.0
                else:  # brake to a standstill
                    hands = hands_step(hands, delta if abs(vs.v) > 0.02 else hands.steer, 0.0, vs, prof, vcfg, dt,
                                       rng)
                    if vs.v == 0.0 and t_phase > 0.2:
                        break
                c = Controls(hands.throttle, hands.brake, clamp(hands.steer / vcfg.max_steer, -1.0, 1.0), gear)
                rec.add(st, c, cur.clearance, cur.collided, phase, len(plans) - 1)
                st, cur = sim.step_physics(st, c)
                inf = cur
                t_phase += dt
                if inf.collided or inf.out_of_bounds:
                    what = ", ".join(inf.contact_ids) if inf.collided else "the lot bounds"
                    return finish("collision", f"contact with {what} at t={st.t:.2f} s", c)
            last_dir = d
            k += 1
            if not final:
                vs = st.vehicle
                end = ref.poses[-1]
                dev = math.hypot(vs.x - end[0], vs.y - end[1])
                dyaw = abs((vs.yaw - end[2] + math.pi) % (2 * math.pi) - math.pi)
                if dev > ep.replan_pos_dev + early or dyaw > ep.replan_yaw_dev:
                    replan_reason = f"stopped {dev:.2f} m / {math.degrees(dyaw):.1f} deg off the turning point"
                    break
        info = sim.observe(st)
        if not replan_reason and info.success:
            break
        if not replan_reason:
            replan_reason = f"final stop off by {info.pos_err:.2f} m / {math.degrees(info.yaw_err):.1f} deg"
        if replans >= ep.max_replans:
            return finish("timeout", f"not parked after {replans} corrections (pos {info.pos_err:.2f} m, "
                                     f"yaw {math.degrees(info.yaw_err):.1f} deg)", hold)
        replans += 1
        res = new_plan(last_dir, replan_reason)
        if not res.success:
            return finish("planner_failure", f"correction plan {replans}: {res.reason}", hold)
    # park: shift to P and hold
    t_end = st.t + ep.park_hold
    while st.t < t_end - 1e-9:
        hands = hands_step(hands, hands.steer, 0.0, st.vehicle, prof, vcfg, dt, rng, hold=True)
        c = Controls(hands.throttle, hands.brake, clamp(hands.steer / vcfg.max_steer, -1.0, 1.0), Gear.P)
        rec.add(st, c, cur.clearance, cur.collided, PHASES.index("park"), len(plans) - 1)
        st, cur = sim.step_physics(st, c)
        inf = cur
        if inf.collided:
            return finish("collision", f"contact with {', '.join(inf.contact_ids)} at t={st.t:.2f} s", c)
    return finish("success", "", hold)
