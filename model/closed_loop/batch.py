"""Batched closed loop: a trained planner drives several tasks at once in one process.

:func:`evaluate_tasks` is :func:`model.closed_loop.runner.evaluate_task` for a chunk of tasks (what one
work item of :func:`model.closed_loop.runner.run_closed_loop` holds with ``ClosedLoopConfig.batch`` > 1).
Each drive is set up exactly as :func:`~model.closed_loop.runner.drive` sets up one
(:class:`~model.closed_loop.runner.Drive`: same simulator, tracker and its seed, ending rules, hooks), and
up to ``batch`` of them advance in lockstep on :func:`parksim.rollout.run_pool`, the next task of the chunk
starting as soon as one ends: at each round the cameras of every live rollout are rendered, their frames
go through :meth:`model.predict.Planner.predict_frames` (one forward pass over the stack when that is
bitwise the per-frame pass -- SunnyParking and the ParkingE2E-style planner are so by construction --,
else one per frame), and each prediction becomes that rollout's plan for its own
:class:`~model.closed_loop.runner.PlannerDriver`. A rollout whose frame repeats its last one -- a car
standing still, whose views are rendered once (:meth:`~model.closed_loop.policies.CameraRig.render`) --
takes its last prediction again (:meth:`~model.closed_loop.policies.ModelPolicy.recall`) and is left out of
the call: the same plan, bit for bit, for no planner time.

A rollout's plans therefore never depend on the rollouts beside it: each task's outcome, final pose and
gear shifts are those of ``batch = 1``. Only the wall times are shared: the batched planner call's time
is split evenly over the frames in it (``infer_s`` and the planner part of ``call_s``), and a task's
``wall_s`` is its even share of each round it was live in, plus its own set-up, expert run and video.
"""

from __future__ import annotations

import time

from model.closed_loop.config import ClosedLoopConfig
from model.closed_loop.control import plan_from_prediction
from model.closed_loop.drive import Drive, Trace
from model.closed_loop.policies import ModelPolicy
from model.closed_loop.results import TaskResult
from model.closed_loop.task import _planner, evaluate_task, finish_task, model_result, task_scene
from parksim.rollout import Observation, run_pool


def evaluate_tasks(checkpoint: str, tasks: tuple, cfg: ClosedLoopConfig) -> list[TaskResult]:
    """A chunk of ``(slot, spawn, seed)`` tasks of one trained planner -> their :class:`TaskResult` in
    task order, the same as :func:`~model.closed_loop.runner.evaluate_task` on each (see the module
    docstring for the wall times). A task with an invalid spawn is skipped as there."""
    if len(tasks) == 1:
        return [evaluate_task(checkpoint, tasks[0], cfg)]
    planner = _planner(checkpoint, cfg.device)
    results: list[TaskResult | None] = [None] * len(tasks)
    live: dict[int, tuple] = {}  # task index -> (scene, who, policy, drive, trace)
    wall = [0.0] * len(tasks)
    clock = {"t": time.perf_counter(), "keys": []}  # the round's start and the tasks live in it

    def charge() -> None:
        """The time since the last mark, evenly over the tasks live in the last round."""
        now = time.perf_counter()
        for k in clock["keys"]:
            wall[k] += (now - clock["t"]) / len(clock["keys"])
        clock["t"] = now

    def start():
        for k, task in enumerate(tasks):
            t0 = time.perf_counter()
            scene, who = task_scene(task, cfg)
            if scene.spawn_issue:
                results[k] = TaskResult(**who, policy=None, skipped=scene.spawn_issue)
                continue
            trace = Trace() if cfg.video_dir else None
            policy = ModelPolicy(planner, scene, depth=cfg.follower.guard.enabled)
            d = Drive(scene, policy, cfg, who["seed"], trace)
            live[k] = (scene, who, policy, d, trace)
            wall[k] += time.perf_counter() - t0
            clock["t"] += time.perf_counter() - t0  # its own set-up is not the round's
            yield k, d.rollout

    def act(keys: list[int], observations: list[Observation]):
        charge()  # the last round's stepping and this round's renders
        clock["keys"] = keys
        t0 = time.perf_counter()
        frames = [live[k][2].frame(o) for k, o in zip(keys, observations)]
        preds = [live[k][2].recall(f) for k, f in zip(keys, frames)]  # a standing car's repeated frame
        todo = [i for i, p in enumerate(preds) if p is None]
        share = 0.0
        if todo:
            for i, pred in zip(todo, planner.predict_frames([frames[i] for i in todo])):
                preds[i] = pred
                live[keys[i]][2].remember(frames[i], pred)
            share = (time.perf_counter() - t0) / len(todo)
        actions = []
        called_at = set(todo)
        for i, (k, o, pred) in enumerate(zip(keys, observations, preds)):
            called = i in called_at
            if called:
                live[k][2].infer_s.append(share)
            actions.append(live[k][3].driver.follow(o, plan_from_prediction(pred.waypoints, pred.motion, pred.valid),
                                                    share if called else 0.0))
        return actions

    def on_end(k: int, end) -> None:
        charge()
        scene, who, policy, d, trace = live.pop(k)
        t0 = time.perf_counter()
        res = model_result(who, scene, planner, policy, d.result(end), cfg)
        results[k] = finish_task(res, scene, cfg, trace, policy.renderer, wall[k] + time.perf_counter() - t0)
        clock["t"] = time.perf_counter()  # its expert run and video are its own

    try:
        run_pool(start(), act, cfg.batch, on_end, cameras=True)
    finally:
        for *_, policy, _, _ in live.values():  # only on an error: finish_task closed the others
            policy.close()
    return results
