"""One closed-loop task: its scene, the policy that drives it, the drive, the expert's comparison run, the
result (:func:`evaluate_task`; :mod:`model.closed_loop.batch` drives a chunk of them in lockstep).

Each worker process builds its planner once (cached by file and device) and one renderer per task, and uses
one torch thread.
"""

from __future__ import annotations

import os
import time
from dataclasses import replace
from pathlib import Path

from datagen.driving.replan import DEFAULT_REPLAN, ReplanRule
from model.closed_loop.config import ClosedLoopConfig
from model.closed_loop.control import tracking_profile
from model.closed_loop.drive import Trace, drive
from model.closed_loop.expert import ExpertPlanningFailed, ExpertPolicy
from model.closed_loop.oracle import OraclePolicy, OracleSpec, is_oracle
from model.closed_loop.policies import ModelPolicy, SensingPolicy, calibration_mismatch
from model.closed_loop.results import DriveResult, ExpertRun, TaskResult
from parksim.tasks import Scene, Task
from parksim.tasks import task_scene as lot_task_scene

EXPERT = "expert"


def slot_set_of(label: str) -> str:
    return "heldout" if str(label).upper().startswith("H") else "train"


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
    rule = ReplanRule(cfg.expert_max_replans, DEFAULT_REPLAN.pos_dev, DEFAULT_REPLAN.yaw_dev)
    return ExpertPolicy(scene, tracking_profile(cfg.driver), cfg.expert_plan_timeout, rule, min_segment=cfg.min_segment)


def _expert_run(scene: Scene, cfg: ClosedLoopConfig, seed: int) -> ExpertRun:
    """The expert on the same task: the comparison row of a model's (or the oracle's) result; read back from
    the cache when ``cfg.expert_cache`` has it (:mod:`model.closed_loop.expert_cache`), else driven (as
    itself: :meth:`ClosedLoopConfig.expert_follower`) and kept."""
    cache = key = None
    if cfg.expert_cache:
        from model.closed_loop.expert_cache import ExpertRunCache, run_key

        cache, key = ExpertRunCache(), run_key((scene.task.slot, scene.task.spawn, seed), cfg)
        kept = cache.get(key)
        if kept is not None:
            return kept
    try:
        e = drive(scene, _expert(scene, cfg), cfg, seed)
        run = ExpertRun(e.outcome, e.gear_shifts, e.time_s, e.reason)
    except ExpertPlanningFailed as err:
        run = ExpertRun("planner_failure", None, 0.0, str(err))
    if cache is not None:
        cache.put(key, run)
    return run


def evaluate_task(checkpoint: str, task: tuple, cfg: ClosedLoopConfig) -> TaskResult:
    """One task -> its :class:`TaskResult`. ``task`` is ``(slot, spawn, seed)``; ``checkpoint`` a path or
    ``"expert"``. Its ``to_dict()`` keys: ``slot``, ``spawn``, ``seed``, ``slot_set``, ``policy``, ``outcome``,
    ``reason``, ``time_s``, ``parking_time_s`` (successes), final ``pos_err_m`` / ``yaw_err_deg``,
    ``gear_shifts``, ``n_shots``, ``policy_calls``, ``call_ms_mean`` / ``call_ms_max`` (the policy call: for
    a model the render plus the planner), ``final_pose``, ``final_speed``, ``infer_ms_mean`` /
    ``infer_ms_max`` (the planner call alone), ``render_ms_mean``, ``expert`` (the expert's outcome, gear
    shifts and time on the task, or None), ``gear_shift_diff`` (model - expert, when both parked), for the
    expert ``plan_solve_s`` (all its solves) and ``replans``, ``calibration_mismatch``, ``skipped`` (the
    spawn's issue for an invalid spawn: nothing else is then filled in), ``video``, ``wall_s``."""
    t_wall = time.perf_counter()
    slot, spawn, seed = task
    scene, who = task_scene(task, cfg)
    if scene.spawn_issue:
        return TaskResult(**who, policy=EXPERT if checkpoint == EXPERT else None, skipped=scene.spawn_issue)
    trace = Trace() if cfg.video_dir else None
    renderer_for_video = None
    if checkpoint == EXPERT:
        try:
            policy = _expert(scene, cfg)
        except ExpertPlanningFailed as e:
            return TaskResult(**who, policy=EXPERT, outcome="planner_failure", reason=str(e),
                              wall_s=time.perf_counter() - t_wall)
        d = drive(scene, policy, cfg, int(seed), trace)
        res = TaskResult(**who, policy=EXPERT, outcome=d.outcome, reason=d.reason, drive=d,
                         plan_solve_s=float(sum(policy.plan_times)), replans=policy.replans)
    elif is_oracle(checkpoint):  # the expert's future in the model's output format; renders nothing
        spec = OracleSpec.parse(checkpoint)
        try:
            policy = OraclePolicy(scene, spec, tracking_profile(cfg.driver), int(seed))
        except ExpertPlanningFailed as e:
            return TaskResult(**who, policy=spec.name, outcome="planner_failure", reason=str(e),
                              wall_s=time.perf_counter() - t_wall)
        sensing = SensingPolicy(policy, scene) if cfg.follower.guard.enabled else None
        try:
            d = drive(scene, sensing or policy, cfg, int(seed), trace)
        finally:
            if sensing is not None:
                sensing.close()
        res = TaskResult(**who, policy=spec.name, outcome=d.outcome, reason=d.reason, drive=d, replans=policy.replans,
                         expert=_expert_run(scene, cfg, int(seed)) if cfg.compare_expert else None)
    else:
        planner = _planner(checkpoint, cfg.device)
        policy = ModelPolicy(planner, scene, depth=cfg.follower.guard.enabled)
        renderer_for_video = policy.renderer
        d = drive(scene, policy, cfg, int(seed), trace)
        res = model_result(who, scene, planner, policy, d, cfg)
    return finish_task(res, scene, cfg, trace, renderer_for_video, time.perf_counter() - t_wall)


def task_scene(task: tuple, cfg: ClosedLoopConfig) -> tuple[Scene, dict]:
    """The scene of ``task`` ``(slot, spawn, seed)`` in ``cfg``'s lot (parked its own way: head-in in angled
    lots, else reverse-in) and the who-fields of its :class:`TaskResult`."""
    slot, spawn, seed = task
    scene = lot_task_scene(slot, int(spawn), int(seed), cfg=cfg.sim)
    return scene, dict(slot=scene.task.slot, spawn=int(spawn), seed=int(seed), slot_set=slot_set_of(slot))


def model_result(who: dict, scene: Scene, planner, policy: ModelPolicy, d: DriveResult,
                 cfg: ClosedLoopConfig) -> TaskResult:
    """A model's :class:`TaskResult` from its drive (the expert's comparison run is driven here)."""
    return TaskResult(**who, policy=planner.name, outcome=d.outcome, reason=d.reason, drive=d,
                      infer_s=tuple(policy.infer_s), render_s=tuple(policy.render_s),
                      expert=_expert_run(scene, cfg, who["seed"]) if cfg.compare_expert else None,
                      calibration_mismatch=calibration_mismatch(planner, policy.calibration))


def finish_task(res: TaskResult, scene: Scene, cfg: ClosedLoopConfig, trace: Trace | None, renderer_for_video,
                wall_s: float) -> TaskResult:
    """Write the replay of a failed task (``cfg.video_dir``), close the renderer; ``wall_s`` so far [s]
    plus the video's time."""
    t0 = time.perf_counter()
    spawn, seed = res.spawn, res.seed
    video = None
    try:
        if cfg.video_dir and res.outcome != "success":
            from model.closed_loop.video import write_replay

            if renderer_for_video is None:
                from parksim.render import Renderer

                renderer_for_video = Renderer(scene)
            name = f"{res.policy}_slot{res.slot}_spawn{spawn:02d}_seed{seed}_{res.outcome}.mp4"
            os.makedirs(cfg.video_dir, exist_ok=True)
            video = write_replay(os.path.join(cfg.video_dir, name), scene, renderer_for_video, trace, res.to_dict())
    finally:
        if renderer_for_video is not None:
            renderer_for_video.close()
    return replace(res, video=video, wall_s=wall_s + time.perf_counter() - t0)


def crash_result(task: tuple, checkpoint: str) -> TaskResult:
    slot, spawn, seed = task
    return TaskResult(Task(slot, int(spawn), int(seed)).slot, int(spawn), int(seed), slot_set_of(slot),
                      EXPERT if checkpoint == EXPERT else None, outcome="crash", crashed=True,
                      reason="the worker process died three times on this task")
