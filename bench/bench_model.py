"""Model benchmark: training samples per second and per-frame inference latency.

    python bench/bench_model.py [--config cpu] [--variants sunnyparking,parking_e2e,transfuser]
                                [--threads 1] [--train-threads 2] [--steps 8] [--frames 30]

Training: full optimisation steps (forward, losses, backward, clipping, Adam) of the configuration's batch
size on synthetic batches with the E2E Parking camera rig, after two warm-up steps, with
``--train-threads`` torch threads (one per process is what ``parksim train`` runs on a CPU: multiply by
the number of processes, one per core). Inference: ``Planner.predict`` on one frame of four 400 x 300 images
(resize, input building, autoregressive decoding, motion branch) with ``--threads`` threads (one core by
default). Goal for ``cpu``: <= 50 ms per frame, real time at the recording rate of 5 Hz.
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

import numpy as np
import torch

from model.data.synthetic import e2e_rig, synthetic_batch
from model.nets.factory import build_model
from model.predict import Planner
from model.presets import get_config
from model.training.losses import compute_losses


def bench_train(cfg, rig, steps: int, threads: int) -> tuple[float, float]:
    torch.set_num_threads(threads)
    torch.manual_seed(0)
    model = build_model(cfg).train()
    opt = torch.optim.Adam(model.parameters(), cfg.train.lr)
    batch = synthetic_batch(cfg, cfg.train.batch_size, np.random.default_rng(0), rig)
    p_teacher = 0.5 if cfg.train.scheduled_sampling else 1.0
    times, cpu = [], []
    for i in range(steps + 2):
        t0, c0 = time.perf_counter(), time.process_time()
        loss, _ = compute_losses(model(batch, p_teacher), batch, cfg)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), cfg.train.grad_clip)
        opt.step()
        if i >= 2:
            times.append(time.perf_counter() - t0)
            cpu.append(time.process_time() - c0)
    b = cfg.train.batch_size
    return b / statistics.median(times), b / statistics.median(cpu)


def bench_infer(cfg, rig, frames: int, threads: int) -> tuple[float, float, float, int]:
    torch.set_num_threads(threads)
    torch.manual_seed(0)
    model = build_model(cfg)
    planner = Planner(model, cfg, rig)
    rng = np.random.default_rng(1)
    images = {c: rng.integers(0, 256, (rig[c].height, rig[c].width, 3), dtype=np.uint8) for c in cfg.data.cameras}
    target = np.array([4.0, -5.0, 1.5], np.float32)
    times, cpu = [], []
    for i in range(frames + 3):
        t0, c0 = time.perf_counter(), time.process_time()
        planner.predict(images, target)
        if i >= 3:
            times.append(1000 * (time.perf_counter() - t0))
            cpu.append(1000 * (time.process_time() - c0))
    return (statistics.median(times), float(np.percentile(times, 90)), statistics.median(cpu),
            sum(p.numel() for p in model.parameters()))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--config", default="cpu", help="preset (paper, cpu, tiny)")
    ap.add_argument("--variants", default="sunnyparking,parking_e2e,transfuser")
    ap.add_argument("--threads", type=int, default=1, help="torch threads for inference (one core: 1)")
    ap.add_argument("--train-threads", type=int, default=1,
                    help="torch threads for training (1: what each `parksim train` process uses on a CPU)")
    ap.add_argument("--steps", type=int, default=8)
    ap.add_argument("--frames", type=int, default=30)
    ap.add_argument("--no-train", action="store_true")
    args = ap.parse_args()
    rig = e2e_rig()
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(f"torch {torch.__version__}; preset {args.config}; train threads {args.train_threads}, inference threads "
          f"{args.threads}; load average {load:.1f} on {os.cpu_count()} cores (wall-clock figures suffer when it is "
          f"high; the cpu columns count this process's CPU time only)")
    print(f"{'variant':<14} {'params':>8} {'train samp/s':>13} {'(per cpu-s)':>12} {'infer ms':>9} {'p90':>6} "
          f"{'cpu ms':>7}")
    for v in args.variants.split(","):
        name = args.config if v == "sunnyparking" else f"{args.config}/{v}"
        cfg = get_config(name)
        sps, sps_cpu = (float("nan"),) * 2 if args.no_train else bench_train(cfg, rig, args.steps, args.train_threads)
        med, p90, cpu, n = bench_infer(cfg, rig, args.frames, args.threads)
        print(f"{v:<14} {n / 1e6:>7.2f}M {sps:>13.1f} {sps_cpu:>12.1f} {med:>9.1f} {p90:>6.1f} {cpu:>7.1f}", flush=True)


if __name__ == "__main__":
    main()
