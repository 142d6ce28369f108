"""Closed-loop benchmark: the planner call per policy step inside the real loop, on one core.

    python bench/bench_closed_loop.py [--config cpu] [--variants sunnyparking,parking_e2e,transfuser]
                                      [--checkpoint CKPT ...] [--steps 100] [--no-pin]

Each planner drives real tasks (slot 3 spawn 16, then further spawns when an episode ends) through
``model.closed_loop.runner.drive``: the cameras are rendered at every 5 Hz step and the planner is called through
``Planner.predict`` (input building, resize, autoregressive decoding, motion branch). The process is
pinned to one core with one torch thread. Printed per planner: median / p90 / max of the planner call,
the render time and the whole step (render + planner + 10 physics steps with the tracking controller),
in ms. Goal for the ``cpu`` preset: planner call <= 50 ms, real time at 5 Hz (200 ms per step).

Without ``--checkpoint`` the networks are freshly initialised (their latency does not depend on the
weights: decoding always runs all Q steps); with checkpoints, their planners are used instead.

    python bench/bench_closed_loop.py --grid [--config cpu] [--tasks 8] [--max-time 10] [--batches 1,4,8]

``--grid``: the throughput of ``run_closed_loop`` for a fresh SunnyParking of ``--config`` saved
as a checkpoint (or the first ``--checkpoint``, a path or a shipped planner's name), on one core with one
torch thread: ``--tasks`` tasks (slots 0, 5, 10, 15, ... at spawn 16,
seed 100) with ``max_time = --max-time`` at each ``--batches`` value, in this one process. Printed per batch:
wall time per task and per 5 Hz tick, the planner call per tick, their ratios to batch 1, and the full grid
projected (32 slots x 33 spawns = 1056 tasks, every task the 300 ticks of the 60 s limit, on 2 cores) against
the 30-minute goal -- a tick's own cost (the run's wall time less its tasks' set-ups) times the ticks, plus
each task's set-up, timed apart (a slot's first spawn builds the scene mesh, its 32 later spawns share it) --, with and without the expert's comparison run (its mean over the same tasks, after a
warm-up task, unless ``--no-expert``).
The last batch runs once more with ``CameraRig.repeat_frames`` off (every frame rendered and planned anew,
"N anew"): the baseline of the standing car's repeated frames, whose views and prediction are reused; the
row's "repeated" column is the share of ticks that reused them, and the results must be the same.
The machine yardstick (a fixed pure-Python loop, timed before and after) puts the figures on another
machine's scale: divide by it. ``--ticks-from CL.json`` also projects the grid with the mean episode length
of a real run (a trained planner's tasks end early: success, collision, or 6 s standing).
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np
import torch

from model.closed_loop.follower_config import FollowerConfig
from model.closed_loop.runner import ClosedLoopConfig, ModelPolicy, drive
from model.nets.factory import build_model
from model.predict import Planner
from model.presets import get_config
from parksim.tasks import Task, make_scene


class _Timed(ModelPolicy):
    """ModelPolicy that also times the whole step (policy call + the physics until the next call)."""

    def __init__(self, planner, scene):
        super().__init__(planner, scene, depth=False)  # as the closed loop reads it without the guard
        self.ticks: list[float] = []
        self._last = None

    def render(self, pose):
        now = time.perf_counter()  # the loop renders first at each tick
        if self._last is not None:
            self.ticks.append(now - self._last)
        self._last = now
        return super().render(pose)


def bench(planner: Planner, steps: int, cfg: ClosedLoopConfig) -> dict:
    infer, render, ticks = [], [], []
    spawn = 16
    while len(infer) < steps + 3:
        scene = make_scene(Task("3", spawn, 100), cfg.sim)
        spawn = (spawn + 7) % cfg.sim.spawn.n_cells
        if scene.spawn_issue:
            continue
        pol = _Timed(planner, scene)
        try:
            drive(scene, pol, cfg)
        finally:
            pol.close()
        infer += pol.infer_s
        render += pol.render_s
        ticks += pol.ticks
    ms = lambda xs: 1000 * np.asarray(xs[3:])  # noqa: E731 (drop warm-up)
    i, r, t = ms(infer), ms(render), ms(ticks)
    return {"calls": len(i), "infer_median": float(np.median(i)), "infer_p90": float(np.percentile(i, 90)),
            "infer_max": float(i.max()), "render_median": float(np.median(r)),
            "step_median": float(np.median(t)) if len(t) else float("nan")}


GRID_TASKS, GRID_TICKS, GRID_CORES, GOAL_MIN = 1056, 300, 2, 30.0


def yardstick() -> float:
    """Seconds of a fixed pure-Python loop (the best of 3): the machine's speed for this kind of work."""
    best = float("inf")
    for _ in range(3):
        t0 = time.perf_counter()
        acc = 0
        for i in range(2_000_000):
            acc = (acc + i * i) % 1_000_003
        best = min(best, time.perf_counter() - t0)
    return best


GRID_SLOTS = 32  # the grid's scenes: a scene's mesh is built once per slot and seed (``scene_mesh``), then shared


def _grid_minutes(ticks_per_task: float, tick_s: float, setup: tuple[float, float], expert_s: float
                  ) -> tuple[float, float]:
    """The full grid's projected minutes on ``GRID_CORES`` cores, without and with the expert's comparison
    run: every task's ticks, plus its set-up (``setup`` = (first spawn of a slot, a later spawn) [s])."""
    first, later = setup
    grid = (GRID_TASKS * ticks_per_task * tick_s + GRID_SLOTS * first + (GRID_TASKS - GRID_SLOTS) * later)
    grid /= GRID_CORES * 60
    return grid, grid + GRID_TASKS * expert_s / GRID_CORES / 60


def setup_seconds(planner, tasks, cfg) -> tuple[float, float]:
    """A task's set-up [s] (scene, renderer, simulator, tracker; what ``evaluate_tasks`` does before the
    first tick), the median over ``tasks`` for the first spawn of a slot (its scene mesh is built) and for
    the next spawn of the same slot (the mesh is shared)."""
    import parksim.render.scene_mesh as sm
    from model.closed_loop.runner import Drive, ModelPolicy, task_scene

    first, later = [], []
    for t in tasks:
        for spawn, out in ((t.spawn, first), (t.spawn + 1, later)):
            if out is first:
                sm._MESH_CACHE.clear()
            t0 = time.perf_counter()
            scene, who = task_scene((t.slot, spawn, t.seed), cfg)
            policy = ModelPolicy(planner, scene, depth=cfg.follower.guard.enabled)
            Drive(scene, policy, cfg, who["seed"])
            out.append(time.perf_counter() - t0)
            policy.close()
    return float(np.median(first)), float(np.median(later))


def bench_grid(args) -> None:
    import tempfile

    from model.closed_loop.runner import _planner, run_closed_loop
    from model.pretrained import resolve_checkpoint

    torch.set_num_threads(1)
    if args.checkpoint:
        ckpt = str(resolve_checkpoint(args.checkpoint[0]))
        label = args.checkpoint[0]
    else:
        c = get_config(args.config)
        torch.manual_seed(0)
        net = build_model(c)
        ckpt = os.path.join(tempfile.mkdtemp(prefix="bench_cl_"), "fresh.pt")
        torch.save({"format": "parksim.model/1", "config": c.to_dict(), "model": net.state_dict(),
                    "variant": c.variant}, ckpt)
        label = f"fresh {c.name} SunnyParking"
    slots = [str((5 * k) % 16) for k in range(args.tasks)]
    tasks = [Task(s, 16, 100) for s in slots]
    y0 = yardstick()
    rows = {}
    outcomes = {}
    from model.closed_loop.runner import CameraRig

    batches = [int(x) for x in args.batches.split(",")]
    # the last batch once more with every frame made anew (CameraRig.repeat_frames off): the baseline of the
    # standing car's repeated frames (views and prediction reused)
    # and once with the basic follower (no guard, goal rest, goal hold, unstick or retrace), the baseline of
    # what the guard's depth images and tests cost
    for key in [*batches, f"{batches[-1]} anew", f"{batches[-1]} plain"]:
        b = int(str(key).split()[0])
        CameraRig.repeat_frames = not str(key).endswith("anew")
        follower = FollowerConfig.preset("basic" if str(key).endswith("plain") else "default")
        cfg = ClosedLoopConfig(follower=follower, max_time=args.max_time, compare_expert=False, batch=b)
        import parksim.render.scene_mesh as sm

        sm._MESH_CACHE.clear()  # every task of this run builds its scene: the bench's slots differ
        t0 = time.perf_counter()
        res = run_closed_loop(ckpt, tasks, cfg, workers=1, progress=False)
        wall = time.perf_counter() - t0
        CameraRig.repeat_frames = True
        ticks = sum(r["policy_calls"] or 0 for r in res)
        calls = sum(r.get("planner_calls", r["policy_calls"]) or 0 for r in res)
        infer = sum((r["infer_ms_mean"] or 0) * (r.get("planner_calls", r["policy_calls"]) or 0) for r in res) / 1000
        render = sum((r["render_ms_mean"] or 0) * (r["policy_calls"] or 0) for r in res) / 1000
        rows[key] = dict(task=wall / len(tasks), wall=wall, ticks=ticks, infer=infer / ticks, render=render / ticks,
                         repeats=1 - calls / ticks)
        outcomes[key] = [(r["outcome"], r["final_pose"], r["gear_shifts"], r["policy_calls"]) for r in res]
    setup = setup_seconds(_planner(ckpt, "cpu"), tasks[:4], ClosedLoopConfig(max_time=args.max_time))
    for r in rows.values():  # a tick's own cost: the run less its tasks' set-ups (each the first of its slot)
        r["tick"] = (r["wall"] - len(tasks) * setup[0]) / r["ticks"]
    expert_s = 0.0
    if not args.no_expert:
        from model.closed_loop.task import _expert_run
        from parksim.tasks import make_scene

        ecfg = ClosedLoopConfig()
        _expert_run(make_scene(Task("1", 16, 100), ecfg.sim), ecfg, 100)  # warm-up (imports, caches)
        t0 = time.perf_counter()
        for t in tasks:
            _expert_run(make_scene(t, ecfg.sim), ecfg, 100)
        expert_s = (time.perf_counter() - t0) / len(tasks)
    from model.closed_loop.runner import _PLANNERS

    inv = {n: v for p in _PLANNERS.values() for n, v in sorted(p._invariant.items())}
    y1 = yardstick()
    first = next(iter(rows))
    base = rows[first]
    print(f"torch {torch.__version__}, 1 thread, cores {sorted(os.sched_getaffinity(0))}; {label}; "
          f"{len(tasks)} tasks (slots {','.join(slots)}, spawn 16, seed 100), max_time {args.max_time:g} s")
    print("batched forward bitwise the per-frame one (else frame by frame), by batch size: "
          + (", ".join(f"{n}: {'yes' if v else 'NO'}" for n, v in inv.items()) or "-"))
    print(f"yardstick (pure-Python loop): {y0:.3f} s before, {y1:.3f} s after")
    print(f"task set-up: {1000 * setup[0]:.0f} ms for a slot's first spawn (its scene mesh built), "
          f"{1000 * setup[1]:.0f} ms for a later one (shared)")
    print(f"{'batch':>8} {'s/task':>7} {'ms/tick':>8} {'x b1':>6} {'model ms/tick':>14} {'x b1':>6} {'render ms':>10} "
          f"{'rest ms':>8} {'grid min':>9} {'+expert':>8} {'<= 30 min':>9} {'same results':>13} {'repeated':>9}")
    for b, r in rows.items():
        grid, grid_e = _grid_minutes(GRID_TICKS, r["tick"], setup, expert_s)
        rest = r["tick"] - r["infer"] - r["render"]
        print(f"{str(b):>8} {r['task']:>7.2f} {1000 * r['tick']:>8.1f} {r['tick'] / base['tick']:>6.2f} "
              f"{1000 * r['infer']:>14.1f} {r['infer'] / base['infer']:>6.2f} {1000 * r['render']:>10.1f} "
              f"{1000 * rest:>8.1f} {grid:>9.1f} {grid_e if expert_s else float('nan'):>8.1f} "
              f"{'yes' if grid <= GOAL_MIN else 'NO':>9} "
              f"{'-' if str(b).endswith('plain') else 'yes' if outcomes[b] == outcomes[first] else 'NO':>13} "
              f"{100 * r['repeats']:>8.1f}%", flush=True)
    print("(ms/tick: a 5 Hz tick's own wall time, set-up excluded; model: the planner calls per tick incl. their "
          "input building; rest: the 10 physics steps, the follower and the rollout loop; repeated: the ticks whose "
          "frame repeated the last one's -- a standing car -- and reused its views and prediction; 'anew': every "
          "frame rendered and planned, the baseline; 'plain': the basic follower, without the guard, the goal rest, goal hold, unstick and retrace)")
    anew = f"{batches[-1]} anew"
    print(f"repeated frames reused against made anew, batch {batches[-1]}: tick x "
          f"{rows[batches[-1]]['tick'] / rows[anew]['tick']:.3f}, the same results: "
          f"{'yes' if outcomes[batches[-1]] == outcomes[anew] else 'NO'}")
    plain = f"{batches[-1]} plain"
    print(f"the default follower (guard, goal rest, goal hold, unstick, retrace) against the basic one (--follower basic), batch "
          f"{batches[-1]}: tick x {rows[batches[-1]]['tick'] / rows[plain]['tick']:.3f}, render x "
          f"{rows[batches[-1]]['render'] / max(rows[plain]['render'], 1e-9):.3f}")
    if expert_s:
        print(f"expert comparison run: {expert_s:.2f} s per task, mean of the {len(tasks)} tasks after a warm-up one "
              f"({GRID_TASKS * expert_s / GRID_CORES / 60:.1f} min for the grid on {GRID_CORES} cores)")
    print("tick time in yardsticks: " + ", ".join(f"batch {b}: {r['tick'] / y0:.3f}" for b, r in rows.items()))
    if args.ticks_from:
        import json

        res = json.loads(open(args.ticks_from).read())["tasks"]
        run = [r for r in res if r.get("policy_calls")]
        mean_ticks = sum(r["policy_calls"] for r in run) / len(run)
        print(f"with the episode lengths of {args.ticks_from} ({len(run)} tasks, {mean_ticks:.0f} ticks per task "
              f"on average instead of {GRID_TICKS}):")
        for b, r in rows.items():
            grid, grid_e = _grid_minutes(mean_ticks, r["tick"], setup, expert_s)
            model = GRID_TASKS * mean_ticks * r["infer"] / GRID_CORES / 60
            print(f"  batch {b}: grid {grid:.1f} min ({'<=' if grid <= GOAL_MIN else '>'} {GOAL_MIN:g} min), with the "
                  f"expert's comparison run {grid_e if expert_s else float('nan'):.1f} min; the planner calls alone "
                  f"{model:.1f} min")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--config", default="cpu", help="preset of the fresh networks (paper, cpu, tiny)")
    ap.add_argument("--variants", default="sunnyparking,parking_e2e,transfuser")
    ap.add_argument("--checkpoint", nargs="*", default=(), help="benchmark these checkpoints instead")
    ap.add_argument("--steps", type=int, default=100, help="planner calls per planner (after 3 warm-up calls)")
    ap.add_argument("--no-pin", action="store_true", help="do not pin the process to one core")
    ap.add_argument("--grid", action="store_true", help="the full-grid throughput benchmark (see above)")
    ap.add_argument("--tasks", type=int, default=8, help="--grid: tasks per batch setting")
    ap.add_argument("--max-time", type=float, default=10.0, help="--grid: time limit per task, simulated s")
    ap.add_argument("--batches", default="1,4,8", help="--grid: batch sizes to time (the first is the base)")
    ap.add_argument("--no-expert", action="store_true", help="--grid: do not time the expert's comparison run")
    ap.add_argument("--ticks-from", metavar="CL.json", help="--grid: also project the grid with the mean episode "
                                                            "length (policy calls per task) of this `parksim "
                                                            "closed-loop --json` result instead of every task's 300")
    args = ap.parse_args()
    if not args.no_pin and hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})
    if args.grid:
        bench_grid(args)
        return
    torch.set_num_threads(1)
    cfg = ClosedLoopConfig(max_time=60.0, settle_time=4.0, compare_expert=False)
    from model.data.features import CameraModel
    from parksim.render import e2e_parking_rig

    rig = {c.name: CameraModel(c.width, c.height, c.K, c.T_base_cam) for c in e2e_parking_rig(cfg.sim.vehicle)}
    planners = []
    if args.checkpoint:
        planners = [(p, Planner.from_checkpoint(p, device="cpu")) for p in args.checkpoint]
    else:
        for v in args.variants.split(","):
            c = get_config(args.config if v == "sunnyparking" else f"{args.config}/{v}")
            torch.manual_seed(0)
            planners.append((c.name, Planner(build_model(c), c, rig, device="cpu")))
    aff = sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else "?"
    print(f"torch {torch.__version__}, {torch.get_num_threads()} thread(s), cores {aff}; "
          f"4 cameras 400x300 per step, policy 5 Hz, physics {cfg.sim.physics_hz:g} Hz")
    print(f"{'planner':<22} {'calls':>6} {'infer ms median':>16} {'p90':>7} {'max':>7} {'render ms':>10} "
          f"{'step ms':>8} {'<= 50 ms':>9}")
    for name, planner in planners:
        r = bench(planner, args.steps, cfg)
        print(f"{name:<22} {r['calls']:>6} {r['infer_median']:>16.1f} {r['infer_p90']:>7.1f} {r['infer_max']:>7.1f} "
              f"{r['render_median']:>10.1f} {r['step_median']:>8.1f} {'yes' if r['infer_median'] <= 50 else 'NO':>9}",
              flush=True)


if __name__ == "__main__":
    main()
