"""Episode runner: task + driver + seed -> plan -> drive parksim at the physics rate -> record.

``run_episode(task, driver, seed)`` builds the task's scene, lets the driver plan the route
(:mod:`datagen.driving.route`), and drives :class:`parksim.sim.Simulator` on the rollout loop
(:mod:`parksim.rollout`) one physics step at a time: the driver is a policy acting every physics
step (50 Hz by default) through throttle, brake, steering and gear, a phase machine
(:class:`datagen.driving.phases.PhaseDriver`): per direction segment a gear change with a pause (and,
if the driver does that, steering while stopped), a wait of the reaction time, tracking to a stop at
the segment's end (:mod:`datagen.driving.controller`). A stop far from the planned gear-change point,
or a final stop outside the success tolerance, makes the driver re-plan from where the car stands
(:class:`datagen.driving.replan.ReplanRule`) and drive again -- correction shots -- until success, a
contact, or the time limit. A per-physics-step hook of the loop records the time series.

Outcomes (never hidden or replaced): ``success`` (stopped with position error < 0.25 m and
heading error < 2.5 deg, no contact at any physics step), ``collision`` (the footprint touched an
obstacle or left the lot at some physics step; the episode ends there), ``timeout`` (sim time
limit or correction limit reached) and ``planner_failure`` (no route from the start or from a
correction stop). Invalid spawns raise :class:`parksim.errors.InvalidSpawn` (callers skip them).

Determinism: every random choice comes from ``numpy.random.default_rng([seed, slot, spawn,
driver])``; planning is bounded by expansion counts (``EpisodeConfig.plan_expansions`` per plan and
the planner's per-search budgets), so the same arguments drive the same episode on any machine,
cold or warm, idle or busy. The wall-clock ``plan_timeout`` is only a generous safety net: a plan
that runs past it is a ``planner_failure`` whose reason names the time limit, never another plan.
"""

from __future__ import annotations

import time
import zlib
from dataclasses import dataclass, field

import numpy as np

from datagen.driving.drivers import DriverProfile, get_profile
from datagen.driving.phases import Phase, PhaseDriver
from datagen.driving.replan import DEFAULT_REPLAN, ReplanRule
from datagen.driving.route import MAX_EXPANSIONS, TIME_LIMIT_S
from datagen.planning.path import Path
from datagen.planning.scenario import Scenario
from parksim.config import SimConfig
from parksim.rollout import Ending, EndRules, Rollout, RolloutState, run
from parksim.sim import SimState, Simulator
from parksim.tasks import Scene, Task, make_scene, require_valid, scenario_dict
from parksim.vehicle import MOTION_THRESHOLD, Controls, Gear, VehicleState

OUTCOMES = ("success", "collision", "timeout", "planner_failure")
STATE_COLUMNS = ("x", "y", "yaw", "v", "steer", "accel", "yaw_rate")
CONTROL_COLUMNS = ("throttle", "brake", "steer")
PHASES = tuple(p.name.lower() for p in Phase)  # ("shift", "wait", "drive", "stop", "park")


@dataclass(frozen=True)
class EpisodeConfig:
    """Limits of one episode: sim time [s], correction re-plans, the wall-clock safety net of each
    plan [s] (a reported failure, see the module docstring), the deviation at a gear-change stop that
    makes the driver re-plan [m, rad] (on top of the distance the driver meant to stop early; the
    re-plan fields default to :data:`DEFAULT_REPLAN`, the one rule), how long the car stands in P at
    the end [s], and the expansion budget of each plan (all its attempts,
    :data:`datagen.driving.route.MAX_EXPANSIONS`)."""

    max_time: float = 150.0
    max_replans: int = DEFAULT_REPLAN.max_replans
    plan_timeout: float = TIME_LIMIT_S
    replan_pos_dev: float = DEFAULT_REPLAN.pos_dev
    replan_yaw_dev: float = DEFAULT_REPLAN.yaw_dev
    park_hold: float = 0.6
    plan_expansions: int = MAX_EXPANSIONS

    def __post_init__(self) -> None:
        if not (self.max_time > 0 and self.max_replans >= 0 and self.plan_timeout > 0 and self.park_hold >= 0
                and self.plan_expansions >= 1):
            raise ValueError("episode limits must be positive")
        ReplanRule(self.max_replans, self.replan_pos_dev, self.replan_yaw_dev)  # checks the re-plan fields

    @property
    def replan(self) -> ReplanRule:
        return ReplanRule(self.max_replans, self.replan_pos_dev, self.replan_yaw_dev)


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


def motion_shots(v: np.ndarray, threshold: float = MOTION_THRESHOLD) -> tuple[int, int]:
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
                ep: EpisodeConfig | None = None, start: VehicleState | None = None) -> EpisodeResult:
    """Drive one episode (see the module docstring). ``task`` may be a prepared :class:`Scene`. ``start``:
    the ego's state at t = 0 (its pose must be the scene's start pose); default at rest in P there, as
    every dataset episode begins. A start that moves (``|v|`` above the motion threshold) is driven on:
    the first plan prefers the direction of travel, and where its first segment goes that way in the
    gear the car is in, the driver tracks it from the current speed (no shift, no reaction time); else it
    brakes to a stop and shifts first (:class:`PhaseDriver`)."""
    t_wall = time.perf_counter()
    scene = task if isinstance(task, Scene) else make_scene(task, cfg or SimConfig())
    require_valid(scene)
    cfg = scene.config
    if start is not None and (start.x, start.y, start.yaw) != (scene.start.x, scene.start.y, scene.start.yaw):
        raise ValueError(f"run_episode: start state at ({start.x:.3f}, {start.y:.3f}, {start.yaw:.3f}), not at "
                         f"the scene's start pose ({scene.start.x:.3f}, {scene.start.y:.3f}, {scene.start.yaw:.3f})")
    ep = ep or EpisodeConfig()
    base = get_profile(driver) if isinstance(driver, str) else driver
    rng = np.random.default_rng([int(seed), scene.slot.index, scene.task.spawn, _driver_index(base.name)])
    prof = base.sample(rng)
    sim = Simulator(scene)
    scn = Scenario.from_dict(scenario_dict(scene))
    drv = PhaseDriver(scn, prof, rng, ep.replan, ep.plan_timeout, ep.plan_expansions, ep.park_hold, cfg.vehicle, cfg.physics_dt)
    rec = _Recorder()

    def record(before: RolloutState, c: Controls, after: RolloutState) -> None:
        rec.add(before.sim, c, before.info.clearance, before.info.collided, int(drv.phase), drv.plan_index)

    rollout = Rollout(sim, EndRules(max_time=ep.max_time, success=False), drv.period,
                      state=sim.initial_state(Gear.P) if start is None else SimState(start), on_physics=[record])
    end = run(rollout, drv)
    st, info = end.sim, end.info
    last = Controls(0.0, 1.0, 0.0, Gear.P)  # the final hold
    if end.ending in (Ending.COLLISION, Ending.OUTBOUND):
        what = ", ".join(info.contact_ids) if info.collided else "the lot bounds"
        outcome, reason, last = "collision", f"contact with {what} at t={st.t:.2f} s", end.state.last_controls
    elif end.ending is Ending.TIME_LIMIT:
        outcome, reason = "timeout", f"no success within {ep.max_time:.0f} s"
    elif end.ending is Ending.POLICY:
        outcome, reason = end.label, end.reason
    else:  # the rules above are the only ones this rollout has
        raise AssertionError(f"unexpected end of an episode: {end.ending}")
    rec.add(st, last, info.clearance, info.collided, int(Phase.PARK), drv.plan_index)
    t, state, gear, controls, cgear, clr, contact, phase, pidx = rec.arrays()
    n_shots, sw = motion_shots(state[:, 3])
    return EpisodeResult(scene.task, base.name, int(seed), outcome, reason, cfg.physics_dt, t, state, gear, controls,
                         cgear, clr, contact, phase, pidx, tuple(drv.plans), tuple(drv.plan_info), info.pos_err,
                         info.yaw_err, n_shots, sw, prof.to_dict(), cfg.to_dict(), time.perf_counter() - t_wall)
