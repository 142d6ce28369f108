"""Closed-loop evaluation: a trained planner (or the expert) parks the car inside parksim.

For each task (target slot, spawn cell, scene seed) :func:`drive` runs, at the policy rate (5 Hz, the
recording rate the planners were trained at):

1. render the four cameras at the current pose (:class:`parksim.render.Renderer`) and compute the
   target slot pose in ``base_link`` (:func:`model.data.samples.target_in_ego`, as for training);
2. call the planner through :meth:`model.predict.Planner.predict` -- the same input builder
   (:func:`model.data.features.inputs_from_frame`) the training samples went through;
3. turn the predicted waypoints and motion states into a path to follow
   (:mod:`model.closed_loop.control`: the first direction segment, stop-and-shift at a reversal);
4. step :class:`parksim.sim.Simulator` at its physics rate (50 Hz) with the tracking controller
   until the next policy tick.

An episode ends on **success** (stopped, position error < 0.25 m, heading error < 2.5 deg, no
contact), **collision** (contact at any physics step), **outbound** (the footprint left the lot, or
the body centre went farther than ``outbound_radius`` from the target slot's centre), or at the time
limit -- or earlier once the car has stood still for ``settle_time`` (a deterministic planner that
stands keeps standing). Such an end is classified as E2E Parking does at its timeout: **target_fail**
when the car stands with its body centre inside the target slot (outside the tolerance),
**non_target_success** when it stands parked in another slot (body centre inside it, heading within
10 deg of its axis either way), else **timeout**. The expert (``--checkpoint expert``) can also end
in **planner_failure**; a worker that crashed gives **crash**. Nothing is ever re-labelled.

:func:`evaluate_task` is the per-task function (task -> result dict) that the process pool runs; each
worker builds its own planner (cached) and renderer and uses one torch thread. The model's result also
holds the expert's run of the same task (its gear shifts are the comparison the report makes).
"""

from __future__ import annotations

import math
import os
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from datagen.driving.episode import motion_shots
from model.closed_loop.control import (LocalPlan, TrackerState, make_segment, plan_from_prediction, track_step,
                                       tracking_profile)
from model.closed_loop.expert import ExpertPlanningFailed, ExpertPolicy
from model.closed_loop.oracle import OraclePolicy, OracleSpec, is_oracle
from model.data.samples import target_in_ego
from parksim.config import SimConfig
from parksim.errors import UserError
from parksim.geometry import pose_from_frame, wrap_angle
from parksim.sim import Simulator
from parksim.tasks import Scene, Task, make_scene

EXPERT = "expert"
OUTCOMES = ("success", "target_fail", "non_target_success", "collision", "outbound", "timeout",
            "planner_failure", "crash")
SLOT_SETS = {"train": tuple(str(i) for i in range(16)), "heldout": tuple(f"H{i}" for i in range(16))}
PARKED_YAW_TOL = math.radians(10.0)


@dataclass(frozen=True)
class ClosedLoopConfig:
    """Settings of the loop. Times in seconds (simulated), lengths in metres.

    ``policy_hz``: planner calls per second; ``max_time``: the time limit; ``settle_time``: standing
    still this long ends the episode early; ``outbound_radius``: distance of the body centre from the
    target slot centre that counts as leaving; ``shift_pause``: standing time before a gear change;
    ``min_segment``: the expert's rest of a segment that counts as driven (:class:`ExpertPolicy`);
    ``reach_tol``: the tracker's cusp rule -- a leading run whose end lies no more than this ahead of
    the car is reached and the next run is driven (:func:`model.closed_loop.control.segment_path`);
    ``path_fit``: how the tracker draws the run through the waypoints (``polyline`` or ``spline``,
    :func:`model.closed_loop.control.fit_path`); ``driver``: the datagen driver
    profile whose tracking settings (and, for the expert, route preferences) are used;
    ``compare_expert``: also drive the expert on each model task; ``video_dir``: write a replay of
    each failed task there; ``device``: torch device of the planner."""

    policy_hz: float = 5.0
    max_time: float = 60.0
    settle_time: float = 6.0
    outbound_radius: float = 20.0
    shift_pause: float = 0.4
    min_segment: float = 0.15
    reach_tol: float = 0.05
    path_fit: str = "polyline"
    driver: str = "steady"
    sim_preset: str = "default"
    compare_expert: bool = True
    expert_plan_timeout: float = 8.0
    expert_max_replans: int = 6
    video_dir: str | None = None
    device: str = "cpu"

    def __post_init__(self) -> None:
        sim = SimConfig.preset(self.sim_preset)
        ratio = sim.physics_hz / self.policy_hz
        if self.policy_hz <= 0 or abs(ratio - round(ratio)) > 1e-9:
            raise UserError(f"policy rate {self.policy_hz} Hz must divide the physics rate {sim.physics_hz} Hz")
        if not (self.max_time > 0 and self.settle_time > 0 and self.outbound_radius > 0):
            raise UserError("max_time, settle_time and outbound_radius must be positive")
        if self.shift_pause < 0 or self.min_segment < 0 or self.reach_tol < 0:
            raise UserError("shift_pause, min_segment and reach_tol must be non-negative")
        tracking_profile(self.driver)  # an unknown driver is a UserError
        if self.path_fit not in ("polyline", "spline"):
            raise UserError(f"path_fit must be polyline or spline, got {self.path_fit!r}")

    @property
    def sim(self) -> SimConfig:
        return SimConfig.preset(self.sim_preset)


def slot_set_of(label: str) -> str:
    return "heldout" if str(label).upper().startswith("H") else "train"


def tasks_for(slots: str | list[str], spawns, seeds) -> list[Task]:
    """Tasks of a slot set (``train``, ``heldout``, ``all``) or explicit slot labels x spawns x seeds."""
    if isinstance(slots, str):
        if slots == "all":
            labels = SLOT_SETS["train"] + SLOT_SETS["heldout"]
        elif slots in SLOT_SETS:
            labels = SLOT_SETS[slots]
        else:
            raise UserError(f"unknown slot set {slots!r}: use train, heldout or all")
    else:
        labels = tuple(slots)
    return [Task(s, int(j), int(seed)) for s in labels for seed in seeds for j in spawns]


# ---------------------------------------------------------------------------------------------- policies
class ModelPolicy:
    """A trained planner behind the loop: renders the cameras and calls ``Planner.predict``."""

    def __init__(self, planner, scene: Scene):
        from model.data.features import CameraModel
        from parksim.render import Renderer

        self.planner = planner
        self.name = planner.name
        self.renderer = Renderer(scene)
        self.calibration = {c.name: CameraModel(c.width, c.height, c.K, c.T_base_cam) for c in self.renderer.rig}
        self.goal = scene.goal.as_array()
        self.render_s: list[float] = []
        self.infer_s: list[float] = []

    def plan(self, pose, speed: float, steer: float) -> LocalPlan:
        t0 = time.perf_counter()
        views = self.renderer.render(pose)
        images = {n: v.rgb for n, v in views.items()}
        t1 = time.perf_counter()
        pred = self.planner.predict(images, target_in_ego(self.goal, pose), self.calibration)
        self.infer_s.append(time.perf_counter() - t1)
        self.render_s.append(t1 - t0)
        return plan_from_prediction(pred.waypoints, pred.motion, pred.valid)

    def close(self) -> None:
        self.renderer.close()


def calibration_mismatch(planner, calibration: dict, tol: float = 1e-6) -> bool:
    """True when the checkpoint's stored camera rig differs from the renderer's (the loop uses the
    renderer's, which is how the images are made)."""
    ck = getattr(planner, "calibration", None)
    if not ck:
        return False
    for name, cam in calibration.items():
        c = ck.get(name)
        if c is None or (c.width, c.height) != (cam.width, cam.height) or \
                np.abs(np.asarray(c.K) - cam.K).max() > tol or np.abs(np.asarray(c.T_base_cam) - cam.T_base_cam).max() > tol:
            return True
    return False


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
    off = cfg.vehicle.center_offset
    center = (pose[0] + off * math.cos(pose[2]), pose[1] + off * math.sin(pose[2]))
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


def drive(scene: Scene, policy, cfg: ClosedLoopConfig, seed: int = 0, trace: Trace | None = None) -> dict:
    """Drive ``policy`` (an object with ``plan(pose, speed, steer) -> LocalPlan``) on ``scene`` until the
    episode ends; returns the outcome dict (keys in :func:`evaluate_task`)."""
    sim = Simulator(scene)
    scfg = scene.config
    vcfg, dt = scfg.vehicle, scfg.physics_dt
    n_sub = int(round(scfg.physics_hz / cfg.policy_hz))
    prof = tracking_profile(cfg.driver)
    rng = np.random.default_rng([seed, scene.slot.index, scene.task.spawn, 77])
    st = sim.initial_state()
    ts = TrackerState(gear=st.vehicle.gear)
    speeds, call_s = [0.0], []
    slot_c = np.array([scene.slot.x, scene.slot.y])
    off = vcfg.center_offset
    outcome, reason, still = None, "", 0.0
    info = sim.observe(st)
    while outcome is None:
        vs = st.vehicle
        if st.t >= cfg.max_time - 1e-9 or still >= cfg.settle_time:
            outcome = end_outcome(scene, vs.pose, vs.v)
            reason = (f"stood still {still:.1f} s" if still >= cfg.settle_time else f"time limit {cfg.max_time:g} s")
            break
        t0 = time.perf_counter()
        try:
            plan = policy.plan(vs.pose, vs.v, vs.steer)
        except ExpertPlanningFailed as e:
            outcome, reason = "planner_failure", str(e)
            break
        call_s.append(time.perf_counter() - t0)
        seg = make_segment(plan, vs.pose, vcfg, cfg.reach_tol, cfg.path_fit)
        if trace is not None:
            trace.t.append(st.t)
            trace.pose.append(vs.pose)
            trace.v.append(vs.v)
            trace.gear.append(int(vs.gear))
            trace.plan_xy.append(pose_from_frame(plan.poses, vs.pose)[:, :2] if len(plan.poses) else np.zeros((0, 2)))
            trace.plan_motion.append(np.asarray(plan.motion))
        ts = TrackerState(ts.hands, ts.gear, ts.stand_t, 0)
        for _ in range(n_sub):
            ts, c = track_step(ts, seg, st.vehicle, prof, vcfg, dt, rng, cfg.shift_pause)
            st, info = sim.step_physics(st, c)
            v = st.vehicle
            speeds.append(v.v)
            still = still + dt if abs(v.v) < scfg.stop_speed else 0.0
            centre = np.array([v.x + off * math.cos(v.yaw), v.y + off * math.sin(v.yaw)])
            if info.collided:
                outcome, reason = "collision", f"contact with {', '.join(info.contact_ids)} at t={st.t:.2f} s"
            elif info.out_of_bounds or np.hypot(*(centre - slot_c)) > cfg.outbound_radius:
                outcome, reason = "outbound", f"left the lot / the {cfg.outbound_radius:g} m area at t={st.t:.2f} s"
            elif info.success:
                outcome = "success"
            if outcome is not None:
                break
    v = st.vehicle
    n_shots, shifts = motion_shots(np.asarray(speeds))
    return {"outcome": outcome, "reason": reason, "time_s": round(st.t, 6),
            "parking_time_s": round(st.t, 6) if outcome == "success" else None,
            "pos_err_m": info.pos_err, "yaw_err_deg": math.degrees(info.yaw_err), "gear_shifts": shifts,
            "n_shots": n_shots, "policy_calls": len(call_s),
            "call_ms_mean": 1000 * float(np.mean(call_s)) if call_s else None,
            "call_ms_max": 1000 * float(np.max(call_s)) if call_s else None,
            "final_pose": [v.x, v.y, v.yaw], "final_speed": v.v}


# ---------------------------------------------------------------------------------------------- per task
_PLANNERS: dict = {}


def _planner(checkpoint: str, device: str):
    import torch

    from model.predict import Planner

    p = Path(checkpoint)
    key = (str(p.resolve()), p.stat().st_mtime_ns if p.exists() else 0, device)
    if key not in _PLANNERS:
        torch.set_num_threads(1)
        _PLANNERS.clear()
        _PLANNERS[key] = Planner.from_checkpoint(p, device=device)
    return _PLANNERS[key]


def _expert(scene: Scene, cfg: ClosedLoopConfig) -> ExpertPolicy:
    return ExpertPolicy(scene, tracking_profile(cfg.driver), cfg.expert_plan_timeout, cfg.expert_max_replans,
                        min_segment=cfg.min_segment)


def evaluate_task(checkpoint: str, task: tuple, cfg: ClosedLoopConfig) -> dict:
    """One task -> its result dict. ``task`` is ``(slot, spawn, seed)``; ``checkpoint`` a path or
    ``"expert"``. Keys: ``slot``, ``spawn``, ``seed``, ``slot_set``, ``policy``, ``outcome``, ``reason``,
    ``time_s``, ``parking_time_s`` (successes), final ``pos_err_m`` / ``yaw_err_deg``, ``gear_shifts``,
    ``n_shots``, ``policy_calls``, ``call_ms_mean`` / ``call_ms_max`` (the policy call: for a model the
    render plus the planner), ``infer_ms_mean`` / ``infer_ms_max`` (the planner call alone),
    ``render_ms_mean``, for the expert ``plan_solve_s`` (all its solves) and ``replans``, ``expert`` (the
    expert's outcome, gear shifts and time on the task, or None), ``gear_shift_diff`` (model - expert,
    when both parked), ``calibration_mismatch``, ``video``, ``wall_s``, ``skipped`` (the spawn's issue
    for an invalid spawn: nothing else is then filled in)."""
    t_wall = time.perf_counter()
    slot, spawn, seed = task
    scene = make_scene(Task(slot, int(spawn), int(seed)), cfg.sim)
    base = {"slot": scene.task.slot, "spawn": int(spawn), "seed": int(seed), "slot_set": slot_set_of(slot),
            "policy": EXPERT if checkpoint == EXPERT else None}
    if scene.spawn_issue:
        return {**base, "outcome": None, "skipped": scene.spawn_issue}
    trace = Trace() if cfg.video_dir else None
    renderer_for_video = None
    mismatch = False
    if checkpoint == EXPERT:
        try:
            policy = _expert(scene, cfg)
        except ExpertPlanningFailed as e:
            res = {**base, "outcome": "planner_failure", "reason": str(e), "time_s": 0.0, "parking_time_s": None,
                   "gear_shifts": 0, "n_shots": 0, "policy_calls": 0}
            return {**res, "skipped": None, "wall_s": time.perf_counter() - t_wall}
        res = drive(scene, policy, cfg, int(seed), trace)
        res.update(infer_ms_mean=res["call_ms_mean"], infer_ms_max=res["call_ms_max"], render_ms_mean=None,
                   expert=None, gear_shift_diff=None, plan_solve_s=float(sum(policy.plan_times)),
                   replans=policy.replans)
    else:
        if is_oracle(checkpoint):  # the expert's future in the model's output format; renders nothing
            try:
                policy = OraclePolicy(scene, OracleSpec.parse(checkpoint), tracking_profile(cfg.driver), int(seed))
            except ExpertPlanningFailed as e:
                res = {**base, "policy": OracleSpec.parse(checkpoint).name, "outcome": "planner_failure",
                       "reason": str(e), "time_s": 0.0, "parking_time_s": None, "gear_shifts": 0, "n_shots": 0,
                       "policy_calls": 0}
                return {**res, "skipped": None, "wall_s": time.perf_counter() - t_wall}
            base["policy"] = policy.name
            res = drive(scene, policy, cfg, int(seed), trace)
            res.update(infer_ms_mean=res["call_ms_mean"], infer_ms_max=res["call_ms_max"], render_ms_mean=None,
                       replans=policy.replans)
        else:
            planner = _planner(checkpoint, cfg.device)
            base["policy"] = planner.name
            policy = ModelPolicy(planner, scene)
            mismatch = calibration_mismatch(planner, policy.calibration)
            renderer_for_video = policy.renderer
            res = drive(scene, policy, cfg, int(seed), trace)
            infer = policy.infer_s
            res.update(infer_ms_mean=1000 * float(np.mean(infer)) if infer else None,
                       infer_ms_max=1000 * float(np.max(infer)) if infer else None,
                       render_ms_mean=1000 * float(np.mean(policy.render_s)) if policy.render_s else None)
        res["expert"], res["gear_shift_diff"] = None, None
        if cfg.compare_expert:
            try:
                e = drive(scene, _expert(scene, cfg), cfg, int(seed))
            except ExpertPlanningFailed as err:
                e = {"outcome": "planner_failure", "reason": str(err), "gear_shifts": None, "time_s": 0.0}
            res["expert"] = {k: e.get(k) for k in ("outcome", "gear_shifts", "time_s", "reason")}
            if e["outcome"] == "success" and res["outcome"] == "success":
                res["gear_shift_diff"] = res["gear_shifts"] - e["gear_shifts"]
    res = {**base, **res, "calibration_mismatch": mismatch, "skipped": None, "video": None}
    try:
        if cfg.video_dir and res["outcome"] != "success":
            from model.closed_loop.video import write_replay

            if renderer_for_video is None:
                from parksim.render import Renderer

                renderer_for_video = Renderer(scene)
            name = f"{base['policy']}_slot{base['slot']}_spawn{spawn:02d}_seed{seed}_{res['outcome']}.mp4"
            os.makedirs(cfg.video_dir, exist_ok=True)
            res["video"] = write_replay(os.path.join(cfg.video_dir, name), scene, renderer_for_video, trace, res)
    finally:
        if renderer_for_video is not None:
            renderer_for_video.close()
    res["wall_s"] = time.perf_counter() - t_wall
    return res


def crash_result(task: tuple, checkpoint: str) -> dict:
    slot, spawn, seed = task
    return {"slot": Task(slot, int(spawn), int(seed)).slot, "spawn": int(spawn), "seed": int(seed),
            "slot_set": slot_set_of(slot), "policy": EXPERT if checkpoint == EXPERT else None, "outcome": "crash",
            "reason": "the worker process died three times on this task", "skipped": None}


def run_closed_loop(checkpoint: str, tasks: list[Task], cfg: ClosedLoopConfig, workers: int = 1,
                    progress: bool = True) -> list[dict]:
    """Evaluate every task (on ``workers`` processes; 1 = in this process) -> result dicts in task order."""
    from tqdm import tqdm

    if is_oracle(checkpoint):
        OracleSpec.parse(checkpoint)  # a bad spec fails here, with a one-line message
    elif checkpoint != EXPERT and not Path(checkpoint).is_file():
        raise UserError(f"no such checkpoint: {checkpoint}")
    elif checkpoint != EXPERT:
        from model.predict import load_checkpoint

        load_checkpoint(checkpoint)  # a foreign file fails here, with a one-line message
    items = [(i, (checkpoint, (t.slot, t.spawn, t.seed), cfg)) for i, t in enumerate(tasks)]
    out: dict[int, dict] = {}
    bar = tqdm(total=len(items), desc="closed loop", unit="task", disable=not progress, dynamic_ncols=True)

    def on_result(i, res):
        out[i] = res
        ok = sum(r.get("outcome") == "success" for r in out.values())
        bar.update()
        bar.set_postfix(success=f"{ok}/{sum(r.get('outcome') is not None for r in out.values())}")

    import torch

    threads = torch.get_num_threads()
    try:
        if workers <= 1:  # in this process, on one thread like a worker (restored afterwards)
            torch.set_num_threads(1)
            for i, args in items:
                on_result(i, evaluate_task(*args))
        else:
            from datagen.generation.workers import run_local

            run_local(evaluate_task, items, workers, on_result,
                      crash_result=lambda i: crash_result(items[i][1][1], checkpoint))
    finally:
        bar.close()
        torch.set_num_threads(threads)
    return [out[i] for i in range(len(items))]


def config_dict(cfg: ClosedLoopConfig) -> dict:
    return asdict(cfg)
