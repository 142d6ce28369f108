"""Batched closed loop: a trained planner drives several tasks at once in one process.

:func:`evaluate_tasks` is :func:`model.closed_loop.runner.evaluate_task` for a chunk of tasks (what one
work item of :func:`model.closed_loop.runner.run_closed_loop` holds with ``ClosedLoopConfig.batch`` > 1).
The chunk's drives are set up exactly as :func:`~model.closed_loop.runner.drive` sets up one
(:class:`~model.closed_loop.runner.Drive`: same simulator, tracker and its seed, ending rules, hooks) and
advance in lockstep on :func:`parksim.rollout.run_batch`: at each round the cameras of every rollout
waiting at a tick are rendered, their frames go through :meth:`model.predict.Planner.predict_frames`
(one forward pass over the stack when that is bitwise the per-frame pass, else one per frame), and each
prediction becomes that rollout's plan for its own :class:`~model.closed_loop.runner.PlannerDriver`.

A rollout's plans therefore never depend on the rollouts beside it: each task's outcome, final pose and
gear shifts are those of ``batch = 1``. Only the wall times are shared: the batched planner call's time
is split evenly over the frames in it (``infer_s`` and the planner part of ``call_s``), and a task's
``wall_s`` is its even share of the lockstep drive plus its own expert run and video.
"""

from __future__ import annotations

import time

from model.closed_loop.control import plan_from_prediction
from model.closed_loop.results import TaskResult
from model.closed_loop.runner import (
    ClosedLoopConfig,
    Drive,
    ModelPolicy,
    Trace,
    _planner,
    evaluate_task,
    finish_task,
    model_result,
    task_scene,
)
from parksim.rollout import Observation, run_batch


def evaluate_tasks(checkpoint: str, tasks: tuple, cfg: ClosedLoopConfig) -> list[TaskResult]:
    """A chunk of ``(slot, spawn, seed)`` tasks of one trained planner -> their :class:`TaskResult` in
    task order, the same as :func:`~model.closed_loop.runner.evaluate_task` on each (see the module
    docstring for the wall times). A task with an invalid spawn is skipped as there."""
    if len(tasks) == 1:
        return [evaluate_task(checkpoint, tasks[0], cfg)]
    t_wall = time.perf_counter()
    planner = _planner(checkpoint, cfg.device)
    results: list[TaskResult | None] = [None] * len(tasks)
    live: list[tuple[int, object, dict, ModelPolicy, Drive, Trace | None]] = []
    done = 0
    try:
        for k, task in enumerate(tasks):
            scene, who = task_scene(task, cfg)
            if scene.spawn_issue:
                results[k] = TaskResult(**who, policy=None, skipped=scene.spawn_issue)
                continue
            trace = Trace() if cfg.video_dir else None
            policy = ModelPolicy(planner, scene)
            live.append((k, scene, who, policy, Drive(scene, policy, cfg, who["seed"], trace), trace))
        if not live:
            return results
        rollouts = [d.rollout for *_, d, _ in live]
        drivers = [d.driver for *_, d, _ in live]
        policies = [p for _, _, _, p, _, _ in live]

        def act(observations: list[Observation]):
            waiting = [i for i, ro in enumerate(rollouts) if ro.needs_action()]  # run_batch's order
            t0 = time.perf_counter()
            preds = planner.predict_frames([policies[i].frame(o) for i, o in zip(waiting, observations)])
            share = (time.perf_counter() - t0) / len(waiting)
            actions = []
            for i, o, pred in zip(waiting, observations, preds):
                policies[i].infer_s.append(share)
                actions.append(drivers[i].follow(o, plan_from_prediction(pred.waypoints, pred.motion, pred.valid),
                                                 share))
            return actions

        ends = run_batch(rollouts, act, cameras=True)
        drive_share = (time.perf_counter() - t_wall) / len(live)
        for (k, scene, who, policy, d, trace), end in zip(live, ends):
            t0 = time.perf_counter()
            res = model_result(who, scene, planner, policy, d.result(end), cfg)
            done += 1  # finish_task closes the renderer
            results[k] = finish_task(res, scene, cfg, trace, policy.renderer, drive_share + time.perf_counter() - t0)
    finally:
        for entry in live[done:]:  # only on an error
            entry[3].close()
    return results
