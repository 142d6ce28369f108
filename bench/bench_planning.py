"""Planning benchmark: Reeds-Shepp back-ends, Hybrid A* over the task grid, one driven episode.

    python bench/bench_planning.py                 # full grid, seeds 0 and 1 (~1-2 min)
    python bench/bench_planning.py --seeds 0 --episodes 8

Prints, on one core (the process is pinned to one CPU when the OS allows it):

* Reeds-Shepp: microseconds per call for OMPL's C++ distance, a dense 0.1 m path through OMPL's
  ``interpolate``, ``rsplan``'s path, and this project's numba module (all candidate words, and
  the shortest word sampled densely);
* Hybrid A* solve time over the grid (16 target slots x 33 spawns per seed, invalid spawns
  skipped): median, p95 and max, with the per-lot holonomic-map cache as used in production
  ("warm", the 33 spawns of a lot share it) and with the cache cleared before every solve
  ("cold"); plus success and collision-free rates;
* the wall time to drive one episode (plan + 50 Hz physics + recording), mean over a few tasks.
"""

from __future__ import annotations

import argparse
import math
import os
import time
from collections import Counter

import numpy as np

from parksim.config import SpawnConfig, VehicleConfig
from parksim.lot import N_TARGETS


def _pin_one_core() -> None:
    try:
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})
    except (AttributeError, OSError):
        pass


def bench_reeds_shepp(n: int = 2000) -> None:
    from datagen.planning import reeds_shepp as rs

    v = VehicleConfig()
    R = v.wheelbase / math.tan(v.max_steer)
    rng = np.random.default_rng(0)
    pairs = [(np.array([*rng.uniform(-10, 10, 2), rng.uniform(-3, 3)]), np.array([*rng.uniform(-10, 10, 2),
                                                                                  rng.uniform(-3, 3)]))
             for _ in range(n)]
    rs.all_words(*pairs[0], R)
    rs.shortest_path(*pairs[0], R, 0.1)
    out = {}
    t = time.perf_counter()
    for s, g in pairs:
        rs.rs_length(s, g, R)
    out["ours: shortest length (all words enumerated)"] = (time.perf_counter() - t) / n
    t = time.perf_counter()
    for s, g in pairs:
        rs.all_words(s, g, R)
    out["ours: all candidate words to Python"] = (time.perf_counter() - t) / n
    t = time.perf_counter()
    for s, g in pairs:
        rs.shortest_path(s, g, R, 0.1)
    out["ours: shortest word sampled every 0.1 m"] = (time.perf_counter() - t) / n
    try:
        from ompl import base as ob

        sp = ob.ReedsSheppStateSpace(R)
        a, b, c = sp.allocState(), sp.allocState(), sp.allocState()

        def set_(st, p):
            st.setX(float(p[0])); st.setY(float(p[1])); st.setYaw(float(p[2]))

        t = time.perf_counter()
        for s, g in pairs:
            set_(a, s); set_(b, g)
            sp.distance(a, b)
        out["OMPL 2.0.1: distance (C++)"] = (time.perf_counter() - t) / n
        m = n // 10
        t = time.perf_counter()
        for s, g in pairs[:m]:
            set_(a, s); set_(b, g)
            L = sp.distance(a, b)
            for f in np.linspace(0, 1, max(2, int(L / 0.1) + 1)):
                sp.interpolate(a, b, float(f), c)
        out["OMPL 2.0.1: path every 0.1 m via interpolate"] = (time.perf_counter() - t) / m
    except ImportError:
        print("  (ompl not installed)")
    try:
        import rsplan

        m = n // 10
        t = time.perf_counter()
        for s, g in pairs[:m]:
            rsplan.path(tuple(s), tuple(g), R, 0.0, 0.1)
        out["rsplan: path every 0.1 m (pure Python)"] = (time.perf_counter() - t) / m
    except ImportError:
        print("  (rsplan not installed)")
    print("Reeds-Shepp, per call:")
    for k, v in out.items():
        print(f"  {k:48s} {v * 1e6:9.1f} us")


def bench_grid(seeds) -> None:
    from datagen.planning import heuristics
    from datagen.planning.hybrid_astar import plan, warm_up
    from datagen.planning.scenario import Scenario
    from parksim.tasks import Task, make_scene, scenario_dict

    warm_up()
    scns = []
    invalid = 0
    for seed in seeds:
        for slot in range(N_TARGETS):
            for sp in range(SpawnConfig().n_cells):
                scene = make_scene(Task(str(slot), sp, seed))
                if scene.spawn_issue:
                    invalid += 1
                    continue
                scns.append(Scenario.from_dict(scenario_dict(scene)))
    for mode in ("warm", "cold"):
        heuristics.clear_cache()
        times, ok, cf, shots = [], 0, 0, []
        for scn in scns:
            if mode == "cold":
                heuristics.clear_cache()
            r = plan(scn)
            times.append(r.solve_time_s)
            ok += r.success
            cf += r.success and r.collision_free
            if r.success:
                shots.append(r.path.n_shots)
        t = np.array(times) * 1e3
        print(f"Hybrid A* over {len(scns)} valid tasks ({invalid} invalid spawns skipped), seeds {list(seeds)}, "
              f"holonomic cache {mode}:")
        print(f"  median {np.median(t):.1f} ms   p95 {np.percentile(t, 95):.1f} ms   max {t.max():.1f} ms   "
              f"solved {100 * ok / len(scns):.2f} %   collision-free {100 * cf / len(scns):.2f} %")
    hist = np.bincount(shots)
    print("  default-planner shots: " + ", ".join(f"{k}-shot {v}" for k, v in enumerate(hist) if v))


def bench_episode(n: int) -> None:
    from datagen.driving.episode import run_episode
    from datagen.generation.grid_eval import driver_name_for
    from parksim.tasks import Task

    run_episode(Task("0", 16, 0), "steady", 0)  # warm-up
    walls, sims, outs = [], [], []
    rng = np.random.default_rng(1)
    for _ in range(n):
        slot, sp = int(rng.integers(16)), int(rng.integers(33))
        try:
            r = run_episode(Task(str(slot), sp, 0), driver_name_for(slot, sp, 0), 0)
        except Exception as e:  # an invalid spawn
            print(f"  skipped slot {slot} spawn {sp}: {e}")
            continue
        walls.append(r.wall_time_s)
        sims.append(r.duration)
        outs.append(r.outcome)
    w = np.array(walls)
    print(f"Episode (plan + drive at 50 Hz + record), {len(w)} tasks: mean {w.mean():.2f} s wall "
          f"(max {w.max():.2f} s) for {np.mean(sims):.1f} s of driving; outcomes {dict(Counter(outs))}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1])
    ap.add_argument("--episodes", type=int, default=8)
    ap.add_argument("--skip-rs", action="store_true")
    args = ap.parse_args()
    _pin_one_core()
    if not args.skip_rs:
        bench_reeds_shepp()
    bench_grid(args.seeds)
    if args.episodes:
        bench_episode(args.episodes)


if __name__ == "__main__":
    main()
