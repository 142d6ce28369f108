"""Render benchmark: frames per second for the four surround views (RGB + z-depth + semantics) on
one core, then the RGB alone (``render(pose, depth=False)``: what the closed loop's planner reads), then
again with all three including JPEG (q90) encoding of the four RGB views and the uint16 millimetre
conversion of the four depth views (what the episode writer stores).

    python bench/bench_render.py [--frames 300] [--cpu N] [--slot 3 --spawn 16 --seed 0] [--looks plain,varied]

Each look of ``--looks`` (default ``plain,varied``: the reference look and one drawn by ``varied`` for
the task, ground textures and camera effects included) is timed in the same run, and the last lines
give each look's render-only and RGB-only frames per second over ``plain``'s, with the machine
yardstick (``bench/bench_closed_loop.py`` ``yardstick()``, a fixed pure-Python loop, timed before
and after) to put the figures on another machine's scale.

The process pins itself to one CPU and renders with llvmpipe on the calling thread
(LP_NUM_THREADS=0, unless set). Figures are given both per wall-clock second and per second of this
process's CPU time (what one dedicated core delivers while other work shares the machine), as the
best and the median of ``--repeat`` runs (on a busy machine the best is the fairest estimate of
the cost). The ego drives a path along the aisle with a changing heading, so every frame differs.

    python bench/bench_render.py --episode [--procs 2] [--repeat 3]

records one dataset episode (phase 2 of ``parksim generate``: render, BEV, encode, write the
MCAP file; task slot 3, spawn 16, seed 0, driver "steady") ``--repeat`` times in each of
``--procs`` concurrent processes (as the generator runs one worker per core) and prints CPU
(all threads) and wall milliseconds per frame. ``LP_NUM_THREADS`` is passed on as set (default 0).
"""

from __future__ import annotations

import argparse
import os
import sys
import time


def _episode_worker(args) -> list[tuple[float, float, int]]:
    """Phase 2 of one episode, ``repeat`` times after one untimed warm-up (renderer set-up, numba
    caches): [(cpu_s, wall_s, frames)]."""
    slot, spawn, seed, repeat, out = args
    from datagen.generation import job as J

    cfg = J.JobConfig(render=True)
    spec = J.RawSpec(0, slot, spawn, seed, "steady", 0)
    raw_row, frames = J.simulate_raw(spec, cfg)
    row = raw_row.to_dict()
    es = J.EpisodeSpec(spec, "ep0000", "train", os.path.join(out, "ep.mcap"), dict(row))
    J.write_episode(es, cfg, frames)
    runs = []
    for _ in range(repeat):
        w0, c0 = time.perf_counter(), time.process_time()
        res = J.write_episode(es, cfg, frames)
        runs.append((time.process_time() - c0, time.perf_counter() - w0, res.frames))
    return runs


def episode_bench(args) -> int:
    import multiprocessing as mp
    import tempfile

    os.environ.setdefault("LP_NUM_THREADS", "0")
    for k in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS"):
        os.environ.setdefault(k, "1")  # as datagen.generation.workers sets them
    with tempfile.TemporaryDirectory() as tmp:
        outs = [os.path.join(tmp, str(i)) for i in range(args.procs)]
        for o in outs:
            os.makedirs(o)
        with mp.get_context("spawn").Pool(args.procs) as pool:
            res = pool.map(_episode_worker, [(args.slot, args.spawn, args.seed, args.repeat, o) for o in outs])
    print(f"episode recording: task slot {args.slot} spawn {args.spawn} seed {args.seed}, {args.procs} concurrent "
          f"process(es), LP_NUM_THREADS={os.environ['LP_NUM_THREADS']}, load average {os.getloadavg()[0]:.1f} on "
          f"{os.cpu_count()} CPUs")
    for i, runs in enumerate(res):
        cpu = sorted(1000 * c / n for c, _, n in runs)
        wall = sorted(1000 * w / n for _, w, n in runs)
        print(f"  process {i}: {runs[0][2]} frames; CPU ms/frame best {cpu[0]:.2f} median {cpu[len(cpu) // 2]:.2f}; "
              f"wall ms/frame best {wall[0]:.2f} median {wall[len(wall) // 2]:.2f}")
    return 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=300, help="frames per run")
    ap.add_argument("--repeat", type=int, default=3, help="runs of each measurement")
    ap.add_argument("--cpu", type=int, default=None, help="CPU to pin to (default: the last allowed one)")
    ap.add_argument("--slot", default="3")
    ap.add_argument("--spawn", type=int, default=16)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--no-cull", action="store_true", help="draw every chunk in every view")
    ap.add_argument("--episode", action="store_true", help="time phase 2 of dataset generation instead")
    ap.add_argument("--procs", type=int, default=1, help="--episode: concurrent recording processes")
    ap.add_argument("--looks", default="plain,varied", help="looks to time, comma separated (parksim.visual.LOOKS)")
    args = ap.parse_args(argv)
    if args.episode:
        return episode_bench(args)

    cpus = sorted(os.sched_getaffinity(0))
    cpu = args.cpu if args.cpu is not None else cpus[-1]
    os.sched_setaffinity(0, {cpu})
    os.environ.setdefault("LP_NUM_THREADS", "0")
    import cv2

    cv2.setNumThreads(1)
    from bench_closed_loop import yardstick

    y0 = yardstick()
    from parksim.visual import check_look_name

    looks = [check_look_name(v.strip()) for v in args.looks.split(",") if v.strip()]
    fps = {look: _time_look(args, look, cpu, first=i == 0) for i, look in enumerate(looks)}
    y1 = yardstick()
    print(f"yardstick (pure-Python loop): {y0:.3f} s before, {y1:.3f} s after")
    base = fps[looks[0]]
    for look in looks:
        print(f"{look:10s}: render only {fps[look][0]:6.1f} frames/s per CPU-second ({fps[look][0] / base[0]:.2f} of "
              f"{looks[0]}), RGB only {fps[look][1]:6.1f} ({fps[look][1] / base[1]:.2f}); "
              f"{1 / fps[look][0] / y0:.4f} yardsticks per frame")
    return 0


def _time_look(args, look: str, cpu: int, first: bool) -> tuple[float, float]:
    """Time the renderer under ``look``: the best render-only and RGB-only frames per CPU-second."""
    import numpy as np

    from parksim.config import SimConfig
    from parksim.render import Renderer
    from parksim.render.encode import depth_to_mm, encode_jpeg
    from parksim.tasks import Task, make_scene

    scene = make_scene(Task(args.slot, args.spawn, args.seed), SimConfig(visual=look))
    t0 = time.perf_counter()
    r = Renderer(scene, cull=not args.no_cull)
    t_init = time.perf_counter() - t0
    s = scene.start
    n = args.frames
    k = np.arange(n + 10)
    poses = np.stack([s.x + 0.05 * k, s.y + 0.3 * np.sin(k / 40.0), s.yaw + 0.25 * np.sin(k / 25.0)], 1)

    def run(encode: bool, depth: bool = True):
        for p in poses[:10]:
            r.render(p, depth)
        nbytes = 0
        w0, c0 = time.perf_counter(), time.process_time()
        for p in poses[10:]:
            views = r.render(p, depth)
            if encode:
                for v in views.values():
                    nbytes += len(encode_jpeg(v.rgb, 90)) + depth_to_mm(v.depth).nbytes
        return n / (time.perf_counter() - w0), n / (time.process_time() - c0), nbytes / max(n, 1) / 4

    def line(label, runs):
        wall = sorted(x[0] for x in runs)
        cpu = sorted(x[1] for x in runs)
        extra = (f"; JPEG q90 + raw uint16 depth = {runs[0][2] / 1024:.1f} kB per view"
                 if runs[0][2] else "")
        print(f"{label:18s}: best {cpu[-1]:6.1f} frames/s per CPU-second ({1000 / cpu[-1]:.2f} ms), median "
              f"{cpu[len(cpu) // 2]:6.1f}; wall best {wall[-1]:6.1f}, median {wall[len(wall) // 2]:6.1f} frames/s{extra}")

    info = r.ctx.info
    if first:
        print(f"renderer: {info['GL_RENDERER']} | {info['GL_VERSION']} | LP_NUM_THREADS={os.environ.get('LP_NUM_THREADS')} "
              f"| pinned to CPU {cpu} | culling {'off' if args.no_cull else 'on'} | load average {os.getloadavg()[0]:.1f} "
              f"on {os.cpu_count()} CPUs")
    print(f"look {look}: task slot {args.slot} spawn {args.spawn} seed {args.seed}: {r.mesh.n_triangles} triangles; "
          f"{len(r.rig)} views of {r.W}x{r.H}; renderer set-up {t_init * 1000:.0f} ms; {n} frames x {args.repeat} runs")
    full, rgb = [run(False) for _ in range(args.repeat)], [run(False, depth=False) for _ in range(args.repeat)]
    line("render only", full)
    line("RGB only", rgb)
    line("render + encoding", [run(True) for _ in range(args.repeat)])
    r.close()
    return max(x[1] for x in full), max(x[1] for x in rgb)


if __name__ == "__main__":
    sys.exit(main())
