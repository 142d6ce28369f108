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
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np
import torch

from model.closed_loop.runner import ClosedLoopConfig, ModelPolicy, drive
from model.configs import get_config
from model.nets.factory import build_model
from model.predict import Planner
from parksim.tasks import Task, make_scene


class _Timed(ModelPolicy):
    """ModelPolicy that also times the whole step (policy call + the physics until the next call)."""

    def __init__(self, planner, scene):
        super().__init__(planner, scene)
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


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--config", default="cpu", help="preset of the fresh networks (paper, cpu, tiny)")
    ap.add_argument("--variants", default="sunnyparking,parking_e2e,transfuser")
    ap.add_argument("--checkpoint", nargs="*", default=(), help="benchmark these checkpoints instead")
    ap.add_argument("--steps", type=int, default=100, help="planner calls per planner (after 3 warm-up calls)")
    ap.add_argument("--no-pin", action="store_true", help="do not pin the process to one core")
    args = ap.parse_args()
    if not args.no_pin and hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})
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
