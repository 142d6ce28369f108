"""Dataset generation benchmark: tasks per minute, frames per second end to end, MB per task.

    python bench/bench_generate.py                     # 16 tasks, all cores, with images
    python bench/bench_generate.py --tasks 562         # the paper's full set
    python bench/bench_generate.py --workers 1 --no-render

It runs ``datagen.generation.generate.generate`` into a fresh directory (deleted afterwards unless
``--keep``), then prints the two phases and the end-to-end figures, and a per-frame breakdown of
one episode on one core (simulation, renderer set-up, rendering, BEV, encoding and writing).
"""

from __future__ import annotations

import argparse
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))


def breakdown(render: bool) -> None:
    """One episode, one core: where the time goes."""
    import numpy as np

    from datagen.dataset import schema as S
    from datagen.generation import job as J
    from parksim.config import SimConfig
    from parksim.render.bev import BevRasterizer
    from parksim.render.encode import depth_to_mm, encode_jpeg
    from parksim.tasks import Task, make_scene

    cfg = J.JobConfig(render=render)
    spec = J.RawSpec(0, "3", 16, 0, "steady", 0)
    t0 = time.perf_counter()
    raw_row, frames = J.simulate_raw(spec, cfg)
    row = raw_row.to_dict()
    t_sim = time.perf_counter() - t0
    n = len(frames["t"])
    scene = make_scene(Task("3", 16, 0), SimConfig())
    poses = frames["state"][:, :3]
    bev = BevRasterizer(scene)
    t0 = time.perf_counter()
    for p in poses:
        bev(p)
    t_bev = (time.perf_counter() - t0) / n
    print(f"one episode ({n} frames, {row['episode_s']:.1f} s simulated, {row['shots']} shots):")
    print(f"  simulate (plan + drive at {scene.config.physics_hz:.0f} Hz): {t_sim:.2f} s")
    print(f"  BEV raster: {t_bev * 1e3:.2f} ms/frame")
    if render:
        from parksim.render import Renderer

        t0 = time.perf_counter()
        r = Renderer(scene)
        t_init = time.perf_counter() - t0
        t0 = time.perf_counter()
        views = [r.render(p) for p in poses]
        t_render = (time.perf_counter() - t0) / n
        t0 = time.perf_counter()
        for v in views:
            for c in v.values():
                encode_jpeg(c.rgb)
                depth_to_mm(c.depth)
        t_enc = (time.perf_counter() - t0) / n
        r.close()
        print(f"  renderer set-up: {t_init:.2f} s per scene (reused across episodes of one slot and seed)")
        print(f"  render 4 views + depth: {t_render * 1e3:.2f} ms/frame")
        print(f"  JPEG x4 + depth to 16UC1 x4: {t_enc * 1e3:.2f} ms/frame")
    out = Path(tempfile.mkdtemp(prefix="bench_ep_"))
    es = J.EpisodeSpec(spec, "ep0000", "train", str(out / "ep.mcap"), dict(row))
    t0 = time.perf_counter()
    res = J.write_episode(es, cfg, {k: np.asarray(v) for k, v in frames.items()})
    t_write = time.perf_counter() - t0
    print(f"  record the episode (render + BEV + encode + zstd + write): {t_write:.2f} s = "
          f"{t_write / n * 1e3:.2f} ms/frame, {res.bytes / 2**20:.1f} MiB ({res.bytes / n / 1024:.0f} kB/frame, "
          f"schema {S.SCHEMA_VERSION})")
    shutil.rmtree(out)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--tasks", type=int, default=16)
    ap.add_argument("--workers", type=int, default=None)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--no-render", action="store_true")
    ap.add_argument("--out", help="generation directory (default: a temporary one)")
    ap.add_argument("--keep", action="store_true", help="keep the generated directory")
    ap.add_argument("--no-breakdown", action="store_true")
    args = ap.parse_args()

    from datagen.dataset.filtering import format_table
    from datagen.generation.generate import GenerateOptions, generate
    from datagen.generation.workers import default_workers

    out = Path(args.out) if args.out else Path(tempfile.mkdtemp(prefix="bench_gen_"))
    workers = args.workers or default_workers()
    print(f"generating {args.tasks} tasks with {workers} worker(s), images {'off' if args.no_render else 'on'}, into {out}")
    import resource

    def cpu() -> float:
        a, b = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
        return a.ru_utime + a.ru_stime + b.ru_utime + b.ru_stime

    c0 = cpu()
    rep = generate(GenerateOptions(tasks=args.tasks, out=out, seed=args.seed, workers=workers,
                                   render=not args.no_render, progress=False))
    cpu_s = cpu() - c0
    t = rep.seconds
    pool = rep.selection.pool_size
    print(format_table(rep.selection))
    print(f"phase 1 (simulate, no images): {rep.raw_simulated} raw tasks in {t['simulate']:.1f} s = "
          f"{rep.raw_simulated / t['simulate'] * 60:.0f} raw tasks/min (pool {pool})")
    print(f"phase 2 (record): {rep.written} episodes, {rep.frames} frames in {t['record']:.1f} s = "
          f"{rep.frames / max(t['record'], 1e-9):.1f} frames/s")
    mb = rep.bytes / 1e6
    print(f"END TO END: {rep.episodes} tasks in {t['total']:.1f} s = {rep.episodes / t['total'] * 60:.1f} tasks/min, "
          f"{rep.frames / t['total']:.1f} frames/s, {mb / rep.episodes:.2f} MB per task ({mb:.0f} MB in all)")
    ideal = cpu_s / workers
    print(f"CPU time (all processes): {cpu_s:.0f} s = {cpu_s / rep.episodes:.2f} s per task, "
          f"{cpu_s / max(rep.frames, 1) * 1e3:.1f} ms per recorded frame; on {workers} idle core(s) that is "
          f"{ideal:.0f} s = {rep.episodes / ideal * 60:.1f} tasks/min, {rep.frames / ideal:.1f} frames/s "
          f"(load average now {os.getloadavg()[0]:.1f})")
    if not args.no_breakdown:
        breakdown(not args.no_render)
    if not args.keep and not args.out:
        shutil.rmtree(out)


if __name__ == "__main__":
    main()
