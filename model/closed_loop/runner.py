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

:func:`evaluate_task` is the per-task function (task -> :class:`TaskResult`; its ``to_dict()`` is the
JSON form) that the process pool runs; each worker builds its own planner (cached) and renderer and
uses one torch thread. The model's result also holds the expert's run of the same task (its gear
shifts are the comparison the report makes).
"""

from __future__ import annotations

import math
import os
import time
from dataclasses import asdict, dataclass, replace
from pathlib import Path

from datagen.driving.replan import DEFAULT_REPLAN, ReplanRule
from model.closed_loop.control import tracking_profile
from model.closed_loop.drive import (  # noqa: F401 (re-exported: the loop's names are part of this API)
    PARKED_YAW_TOL,
    Drive,
    PlannerDriver,
    Trace,
    drive,
    end_outcome,
    in_slot,
)
from model.closed_loop.expert import ExpertPlanningFailed, ExpertPolicy
from model.closed_loop.follower_config import FollowerConfig
from model.closed_loop.oracle import OraclePolicy, OracleSpec, is_oracle
from model.closed_loop.policies import CameraRig, ModelPolicy, SensingPolicy, calibration_mismatch  # noqa: F401 (re-exported)
from model.closed_loop.results import OUTCOMES, DriveResult, ExpertRun, TaskResult  # noqa: F401 (OUTCOMES re-exported)
from parksim.config import SimConfig
from parksim.errors import UserError
from parksim.lot import N_TARGETS
from parksim.tasks import Scene, Task, make_scene

EXPERT = "expert"
SLOT_SETS = {"train": tuple(str(i) for i in range(N_TARGETS)), "heldout": tuple(f"H{i}" for i in range(N_TARGETS))}


@dataclass(frozen=True)
class ClosedLoopConfig:
    """Settings of the loop. Times in seconds (simulated), lengths in metres.

    * the follower: ``follower``, a :class:`~model.closed_loop.follower_config.FollowerConfig` (its presets
      ``default``, ``basic``, ...; the expert drives with :meth:`expert_follower`);
    * the episode: ``max_time`` the time limit; ``settle_time``: standing still this long ends the episode
      early; ``outbound_radius``: distance of the body centre from the target slot centre that counts as
      leaving; ``sim_preset``: the simulator's preset;
    * the expert (its rows, the comparison runs, the oracle's and DAgger's labels): ``driver``, the datagen
      driver profile (its route preferences and its tracking); ``min_segment``: the rest of a segment that
      counts as driven (:class:`ExpertPolicy`); ``expert_plan_timeout``: each solve's wall-clock safety net
      (the solves are bounded by expansions); ``expert_max_replans``: the correction limit (the one re-plan
      rule's, :data:`datagen.driving.replan.DEFAULT_REPLAN`, as for the datagen episodes);
      ``compare_expert``: also drive the expert on each model task;
    * execution: ``video_dir``: write a replay of each failed task there; ``device``: torch device of the
      planner; ``batch``: a trained planner's tasks driven at once by one process, in lockstep with one
      batched planner call per tick (:mod:`model.closed_loop.batch`; 1: one task at a time; the expert
      and the oracle always drive one at a time) -- the results do not depend on it."""

    follower: FollowerConfig = FollowerConfig()
    max_time: float = 60.0
    settle_time: float = 6.0
    outbound_radius: float = 20.0
    sim_preset: str = "default"
    driver: str = "steady"
    min_segment: float = 0.15
    expert_plan_timeout: float = 120.0
    expert_max_replans: int = DEFAULT_REPLAN.max_replans
    compare_expert: bool = True
    video_dir: str | None = None
    device: str = "cpu"
    batch: int = 1

    def __post_init__(self) -> None:
        if not isinstance(self.follower, FollowerConfig):
            raise UserError(f"follower must be a FollowerConfig, got {type(self.follower).__name__}")
        if isinstance(self.batch, bool) or not isinstance(self.batch, int) or self.batch < 1:
            raise UserError(f"batch must be a whole number >= 1, got {self.batch!r}")
        sim = SimConfig.preset(self.sim_preset)
        ratio = sim.physics_hz / self.follower.policy_hz
        if abs(ratio - round(ratio)) > 1e-9:
            raise UserError(f"policy rate {self.follower.policy_hz} Hz must divide the physics rate "
                            f"{sim.physics_hz} Hz")
        for name in ("max_time", "settle_time", "outbound_radius"):
            v = getattr(self, name)
            if isinstance(v, bool) or not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise UserError(f"{name} must be a positive number of {'m' if name == 'outbound_radius' else 's'}, "
                                f"got {v!r}")
        if self.min_segment < 0:
            raise UserError("min_segment must be non-negative")
        tracking_profile(self.driver)  # an unknown driver is a UserError

    @property
    def sim(self) -> SimConfig:
        return SimConfig.preset(self.sim_preset)

    def expert_follower(self) -> FollowerConfig:
        """The follower the expert drives with: the ``expert`` preset's rules (none: it plans around the
        lot's cars and to the goal itself) on this follower's path, tracker and rate, tracked with its own
        ``driver`` profile."""
        return self.follower.for_expert(self.driver)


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
    rule = ReplanRule(cfg.expert_max_replans, DEFAULT_REPLAN.pos_dev, DEFAULT_REPLAN.yaw_dev)
    return ExpertPolicy(scene, tracking_profile(cfg.driver), cfg.expert_plan_timeout, rule, min_segment=cfg.min_segment)


def _expert_run(scene: Scene, cfg: ClosedLoopConfig, seed: int) -> ExpertRun:
    """The expert on the same task: the comparison row of a model's (or the oracle's) result."""
    try:
        e = drive(scene, _expert(scene, cfg), cfg, seed)  # the expert drives as itself (drive.expert_follower)
        return ExpertRun(e.outcome, e.gear_shifts, e.time_s, e.reason)
    except ExpertPlanningFailed as err:
        return ExpertRun("planner_failure", None, 0.0, str(err))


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
    """The scene of ``task`` ``(slot, spawn, seed)`` and the who-fields of its :class:`TaskResult`."""
    slot, spawn, seed = task
    scene = make_scene(Task(slot, int(spawn), int(seed)), cfg.sim)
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
