"""Layout benchmark: how long a random layout takes to build, and the default lot's simulation and
render rates, with the machine yardstick (``bench_closed_loop.yardstick``) beside them.

    python bench/bench_lot.py [--layouts 100] [--steps 5000] [--frames 60] [--repeat 3]

Prints the build time of ``random:0`` .. ``random:N-1`` (sampling the config plus
``parksim.lot.build_lot`` with its overlap check; median and max ms, goal: max <= 50 ms) and of each
preset, then the world step (kinematics + contacts + clearance + success test) in steps per second
and the four-camera render (RGB + depth + semantics) in frames per CPU-second, both on the default
lot (task slot 5 / 3, spawn 16, seed 0), best of ``--repeat``. The process pins itself to one core.
Run from a tree without ``parksim.layouts`` it prints only the last two (the same figures before
the layout family).
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("LP_NUM_THREADS", "0")

import numpy as np  # noqa: E402
from bench_closed_loop import yardstick  # noqa: E402

from parksim.config import SimConfig  # noqa: E402
from parksim.lot import build_lot  # noqa: E402
from parksim.sim import Simulator  # noqa: E402
from parksim.tasks import Task, make_scene  # noqa: E402
from parksim.vehicle import Controls, Gear  # noqa: E402


def layout_times(n: int) -> None:
    from parksim.config import LOT_PRESETS
    from parksim.layouts import lot_config, sample_lot

    build_lot(sample_lot(0))  # imports and first-call set-up are not part of a build
    ms = []
    kinds: dict[str, int] = {}
    for k in range(n):
        t0 = time.perf_counter()
        lot = build_lot(sample_lot(k))
        ms.append((time.perf_counter() - t0) * 1e3)
        kinds[lot.kind] = kinds.get(lot.kind, 0) + 1
    print(f"random layouts (random:0-{n - 1}) : median {statistics.median(ms):6.2f} ms, max {max(ms):6.2f} ms "
          f"(goal: max <= 50 ms); kinds {dict(sorted(kinds.items()))}")
    for name in LOT_PRESETS:
        t0 = time.perf_counter()
        lot = build_lot(lot_config(name))
        print(f"  preset {name:11s}: {(time.perf_counter() - t0) * 1e3:6.2f} ms, {len(lot.slots)} slots, "
              f"{len(lot.target_slots)} targets")


def step_rate(steps: int, repeat: int) -> float:
    scene = make_scene(Task("5", 16, 0), SimConfig())
    sim = Simulator(scene)
    rng = np.random.default_rng(0)
    controls = [Controls(float(rng.uniform(0, 0.3)), float(rng.uniform(0, 0.2)), float(rng.uniform(-1, 1)),
                         Gear.D if (i // 500) % 2 == 0 else Gear.R) for i in range(steps)]
    best = 0.0
    for _ in range(repeat):
        s = sim.initial_state(Gear.D)
        t0 = time.process_time()
        for c in controls:
            s, _ = sim.step_physics(s, c)
        best = max(best, steps / (time.process_time() - t0))
    return best


def render_rate(frames: int, repeat: int) -> float | None:
    from parksim.render import Renderer
    from parksim.render.gl import RendererUnavailable

    scene = make_scene(Task("3", 16, 0))
    try:
        r = Renderer(scene)
    except RendererUnavailable as e:
        print(f"renderer unavailable: {e}")
        return None
    s = scene.start
    k = np.arange(frames + 10)
    poses = np.stack([s.x + 0.05 * k, s.y + 0.3 * np.sin(k / 40.0), s.yaw + 0.25 * np.sin(k / 25.0)], 1)
    best = 0.0
    with r:
        for p in poses[:10]:
            r.render(p)
        for _ in range(repeat):
            t0 = time.process_time()
            for p in poses[10:]:
                r.render(p)
            best = max(best, frames / (time.process_time() - t0))
    return best


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--layouts", type=int, default=100)
    ap.add_argument("--steps", type=int, default=5000)
    ap.add_argument("--frames", type=int, default=60)
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {max(os.sched_getaffinity(0))})
    print(f"machine yardstick              : {yardstick():.3f} s (a fixed pure-Python loop, best of 3; lower is faster)")
    try:
        layout_times(args.layouts)
    except ImportError:
        print("no parksim.layouts in this tree: the default lot's rates only")
    print(f"world step, default lot        : {step_rate(args.steps, args.repeat):8.0f} steps per CPU-second")
    fps = render_rate(args.frames, args.repeat)
    if fps is not None:
        print(f"four-camera render, default lot: {fps:8.1f} frames per CPU-second")


if __name__ == "__main__":
    main()
