"""Closed-loop evaluation: a trained planner (or the expert) parks the car inside parksim.

For each task (target slot, spawn cell, scene seed) :func:`drive` runs, at the policy rate (5 Hz, the
recording rate the planners were trained at):

1. render the four cameras at the current pose (:class:`parksim.render.Renderer`) and compute the
   target slot pose in ``base_link`` (:func:`model.data.samples.target_in_ego`, as for training);
2. call the planner through :meth:`model.predict.Planner.predict` -- the same input builder
   (:func:`model.data.features.inputs_from_frame`) the training samples went through;
3. hand the plan to the follower (:mod:`model.closed_loop.follower`, its settings
   ``ClosedLoopConfig.follower``): plan rules, the path to follow (:mod:`model.closed_loop.control`: the
   current direction segment, stop-and-shift at a reversal), segment rules, the depth-camera guard;
4. step :class:`parksim.sim.Simulator` at its physics rate (50 Hz) with the follower's tracker until the
   next policy tick.

The policy runs on the one rollout loop (:mod:`parksim.rollout`): :class:`PlannerDriver` is the rollout
policy (the planner at each tick, :class:`Follow` -- the tracker -- at every physics step), the
camera views come with the tick's observation, and the trace for the video is a tick hook.

An episode ends on **success** (stopped, position error < 0.25 m, heading error < 2.5 deg, no
contact), **collision** (contact at any physics step), **outbound** (the footprint left the lot, or
the body centre went farther than ``outbound_radius`` from the target slot's centre), or at the time
limit -- or earlier once the car has stood still for ``settle_time`` (a deterministic planner that
stands keeps standing); these are the loop's ending rules. Such an end is classified as E2E Parking
does at its timeout: **target_fail** when the car stands with its body centre inside the target slot
(outside the tolerance), **non_target_success** when it stands parked in another slot (body centre
inside it, heading within 10 deg of its axis either way), else **timeout**. The expert
(``--checkpoint expert``) can also end in **planner_failure**; a worker that crashed gives **crash**.
Nothing is ever re-labelled.

:func:`model.closed_loop.task.evaluate_task` is the per-task function (task -> :class:`TaskResult`; its
``to_dict()`` is the JSON form) that the process pool runs (:func:`run_closed_loop`; chunks of tasks in
lockstep: :mod:`model.closed_loop.batch`); each worker builds its own planner (cached) and renderer and
uses one torch thread; the settings are :class:`model.closed_loop.config.ClosedLoopConfig`. The model's result also holds the expert's run of the same task (its gear
shifts are the comparison the report makes).
"""

from __future__ import annotations

from dataclasses import asdict
from pathlib import Path

from model.closed_loop.config import ClosedLoopConfig
from model.closed_loop.drive import (  # noqa: F401 (re-exported: the loop's names are part of this API)
    PARKED_YAW_TOL,
    Drive,
    PlannerDriver,
    Trace,
    drive,
    end_outcome,
    in_slot,
)
from model.closed_loop.oracle import OracleSpec, is_oracle
from model.closed_loop.policies import CameraRig, ModelPolicy, SensingPolicy, calibration_mismatch  # noqa: F401 (re-exported)
from model.closed_loop.results import OUTCOMES, DriveResult, ExpertRun, TaskResult  # noqa: F401 (re-exported)
from model.closed_loop.task import (  # noqa: F401 (re-exported)
    EXPERT,
    _planner,
    crash_result,
    evaluate_task,
    finish_task,
    model_result,
    slot_set_of,
    task_scene,
)
from parksim.errors import UserError
from parksim.lot import N_TARGETS
from parksim.tasks import Task

SLOT_SETS = {"train": tuple(str(i) for i in range(N_TARGETS)), "heldout": tuple(f"H{i}" for i in range(N_TARGETS))}


def slot_sets(lot: str | None = None) -> dict[str, tuple[str, ...]]:
    """``train`` (the target slots' labels ``0``..) and ``heldout`` (``H0``..) of the lot named by ``lot``
    (a ``--lot`` name; None: the default lot, :data:`SLOT_SETS`)."""
    if lot is None:
        return SLOT_SETS
    from parksim.layouts import lot_config
    from parksim.lot import build_lot

    built = build_lot(lot_config(lot))
    return {"train": tuple(s.label for s in built.target_slots), "heldout": tuple(s.label for s in built.heldout_slots)}


def tasks_for(slots: str | list[str], spawns, seeds, lot: str | None = None) -> list[Task]:
    """Tasks of a slot set (``train``, ``heldout``, ``all``: of the lot named by ``lot``) or explicit slot
    labels x spawns x seeds."""
    if isinstance(slots, str):
        sets = slot_sets(lot)
        if slots == "all":
            labels = sets["train"] + sets["heldout"]
        elif slots in sets:
            labels = sets[slots]
        else:
            raise UserError(f"unknown slot set {slots!r}: use train, heldout or all")
    else:
        labels = tuple(slots)
    return [Task(s, int(j), int(seed)) for s in labels for seed in seeds for j in spawns]


CHUNK_BATCHES = 4  # a batched work item holds at most this many batches of tasks


def chunk_size(n_tasks: int, batch: int, workers: int) -> int:
    """Tasks per work item with ``batch`` > 1: enough to keep ``batch`` rollouts live most of the time
    (an item's last tasks run with fewer beside them), at most ``CHUNK_BATCHES`` batches (progress and a
    crashed worker's loss come per item), and at least two items per worker where the tasks allow, so the
    workers end together. 1 with ``batch`` 1."""
    if batch <= 1:
        return 1
    return max(batch, min(CHUNK_BATCHES * batch, -(-n_tasks // (2 * max(1, workers)))))


def run_closed_loop(checkpoint: str, tasks: list[Task], cfg: ClosedLoopConfig, workers: int = 1,
                    progress: bool = True, ray: str | None = None) -> list[dict]:
    """Evaluate every task (on ``workers`` processes; 1 = in this process; or as Ray tasks on the cluster at
    ``ray``, the checkpoint shipped through the object store) -> their result dicts
    (:meth:`TaskResult.to_dict`, the JSON form) in task order. With ``cfg.batch`` > 1 a trained planner's
    tasks go in work items of consecutive tasks (:func:`chunk_size`), each driven ``cfg.batch`` at a time
    (:func:`model.closed_loop.batch.evaluate_tasks`); a worker that dies takes its whole item's tasks to
    ``crash``."""
    from tqdm import tqdm

    if is_oracle(checkpoint):
        OracleSpec.parse(checkpoint)  # a bad spec fails here, with a one-line message
    elif checkpoint != EXPERT:
        from model.predict import load_checkpoint
        from model.pretrained import resolve_checkpoint

        checkpoint = str(resolve_checkpoint(checkpoint))  # a shipped planner's name -> its file
        if not Path(checkpoint).is_file():
            raise UserError(f"no such checkpoint: {checkpoint}")
        load_checkpoint(checkpoint)  # a foreign file fails here, with a one-line message
    triples = [(t.slot, t.spawn, t.seed) for t in tasks]
    size = 1 if checkpoint == EXPERT or is_oracle(checkpoint) else chunk_size(len(triples), cfg.batch, workers)
    if size == 1:  # one task per work item: evaluate_task
        fn, items = evaluate_task, [(i, (checkpoint, tr, cfg)) for i, tr in enumerate(triples)]
        crash = lambda i: crash_result(triples[i], checkpoint)  # noqa: E731
    else:  # chunks of up to `batch` consecutive tasks, keyed by their first index: evaluate_tasks
        from model.closed_loop.batch import evaluate_tasks

        fn = evaluate_tasks
        items = [(i, (checkpoint, tuple(triples[i:i + size]), cfg)) for i in range(0, len(triples), size)]
        crash = lambda i: [crash_result(tr, checkpoint) for tr in triples[i:i + size]]  # noqa: E731
    out: dict[int, dict] = {}
    bar = tqdm(total=len(triples), desc="closed loop", unit="task", disable=not progress, dynamic_ncols=True)

    def on_result(i, res: TaskResult | list[TaskResult]):
        for j, r in enumerate(res if isinstance(res, list) else [res]):
            out[i + j] = r.to_dict()
            bar.update()
        ok = sum(r.get("outcome") == "success" for r in out.values())
        bar.set_postfix(success=f"{ok}/{sum(r.get('outcome') is not None for r in out.values())}")

    import torch

    threads = torch.get_num_threads()
    try:
        if ray:
            from datagen.generation.ray_backend import run_ray

            run_ray(fn, items, on_result, ray, crash_result=crash,
                    files=[] if checkpoint == EXPERT or is_oracle(checkpoint) else [checkpoint])
        elif workers <= 1:  # in this process, on one thread like a worker (restored afterwards)
            torch.set_num_threads(1)
            for i, args in items:
                on_result(i, fn(*args))
        else:
            from datagen.generation.workers import run_local

            run_local(fn, items, workers, on_result, crash_result=crash)
    finally:
        bar.close()
        torch.set_num_threads(threads)
    return [out[i] for i in range(len(triples))]


def config_dict(cfg: ClosedLoopConfig) -> dict:
    """The resolved config as JSON data (the follower's every setting, its preset name and overrides)."""
    d = asdict(cfg)
    d["follower"] = cfg.follower.to_dict()
    return d
