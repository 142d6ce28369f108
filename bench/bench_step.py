"""Stepping benchmark: physics steps per second without rendering, on one core.

Prints the full world step (kinematics + pymunk contacts + shapely clearance + success test) and,
as the in-process reference, the bare kinematic step, with their ratio. Goal: >= 5,000 steps/s.

    python bench/bench_step.py [--steps 20000]
"""

from __future__ import annotations

import argparse
import os
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from parksim.config import SimConfig  # noqa: E402
from parksim.sim import Simulator  # noqa: E402
from parksim.tasks import Task, make_scene  # noqa: E402
from parksim.vehicle import Controls, Gear, step_vehicle  # noqa: E402


def _controls(n: int) -> list[Controls]:
    rng = np.random.default_rng(0)
    out = []
    for i in range(n):
        gear = Gear.D if (i // 500) % 2 == 0 else Gear.R
        out.append(Controls(float(rng.uniform(0, 0.3)), float(rng.uniform(0, 0.2)), float(rng.uniform(-1, 1)), gear))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=20000)
    args = ap.parse_args()
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})
    cfg = SimConfig()
    scene = make_scene(Task("5", 16, 0), cfg)
    sim = Simulator(scene)
    controls = _controls(args.steps)

    s = sim.initial_state(Gear.D)
    t0 = time.perf_counter()
    for c in controls:
        s, _ = sim.step_physics(s, c)
    full = args.steps / (time.perf_counter() - t0)

    v = sim.initial_state(Gear.D).vehicle
    t0 = time.perf_counter()
    for c in controls:
        v = step_vehicle(v, c, cfg.vehicle, cfg.physics_dt)
    bare = args.steps / (time.perf_counter() - t0)

    print(f"obstacles in scene            : {len(scene.obstacles)}")
    print(f"world step (with contacts)    : {full:10.0f} steps/s  (goal >= 5000)")
    print(f"kinematic step only (baseline): {bare:10.0f} steps/s")
    print(f"ratio world / kinematic       : {full / bare:10.3f}")
    print(f"real-time factor at {cfg.physics_hz:.0f} Hz      : {full / cfg.physics_hz:10.0f}x")


if __name__ == "__main__":
    main()
