"""Training: Adam, cosine schedule with linear warm-up to ``min_lr``, gradient clipping, mixed precision on
CUDA, scheduled sampling, checkpoints, per-epoch CSV metrics, and DDP under ``torchrun`` (gloo on CPU,
NCCL on CUDA).

A run directory holds ``config.json``, ``metrics.csv`` (one row per epoch), ``checkpoint_last.pt``
(after every epoch, every ``ckpt_every_s`` seconds and at the end) and ``checkpoint_best.pt`` (lowest
validation L2; only with a ``val`` split), and ``summary.json`` at the end. ``resume=True`` continues
from ``checkpoint_last.pt`` (model, optimiser, schedule, scaler, position inside the epoch) with the
stored configuration; the data order, the target noise, dropout and the scheduled-sampling draws are all
functions of (seed, epoch or step, rank), so an interrupted and resumed run ends with the same weights as
an uninterrupted one. ``max_steps`` only stops early: the learning-rate schedule spans every epoch (with
``TrainOptions.anneal_to_stop`` it spans the steps the run takes).
``train_processes`` runs DDP over local CPU processes without torchrun. The session's set-up (options,
run directory, data, network, optimiser, schedule) and the checkpoints' contents are in
:mod:`model.training.session`.
"""

from __future__ import annotations

import csv
import json
import math
import os
import socket
import time
from dataclasses import dataclass, fields
from pathlib import Path

import numpy as np
import torch
import torch.distributed as dist
import torch.multiprocessing as mp
from tqdm import tqdm

from model.configs import ExperimentConfig
from model.data.dataset import EpisodeDataset
from model.evaluation.metrics import summarize
from model.predict import Planner, to_device
from model.training.losses import compute_losses
from model.training.session import (  # noqa: F401 - the session's parts, importable from here too
    CSV_COLUMNS,
    LOSS_PARTS,
    METRIC_COLUMNS,
    TrainOptions,
    TrainSession,
    load_data,
    lr_factor,
    run_config,
    save_checkpoint,
    setup_session,
)


def teacher_prob(progress: float, cfg: ExperimentConfig) -> float:
    """Probability of feeding the ground-truth token (1 without scheduled sampling); progress in [0, 1]."""
    t = cfg.train
    if not t.scheduled_sampling:
        return 1.0
    return float(np.clip((t.ss_end - progress) / (t.ss_end - t.ss_start), 0.0, 1.0))


def _fmt(v) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return ""
    return f"{v:.6g}" if isinstance(v, float) else str(v)


@torch.no_grad()
def validate(model: torch.nn.Module, ds: EpisodeDataset, cfg: ExperimentConfig, device, max_samples: int,
             batch_size: int) -> dict:
    """Teacher-forced losses and open-loop metrics (autoregressive predictions, ``model.evaluation.metrics``) on up to
    ``max_samples`` evenly spaced validation samples."""
    n = len(ds)
    idx = np.unique(np.linspace(0, n - 1, min(max_samples, n)).round().astype(int)) if max_samples else np.arange(n)
    loader = torch.utils.data.DataLoader(torch.utils.data.Subset(ds, idx.tolist()), batch_size=batch_size)
    was = model.training
    model.eval()
    planner = Planner(model, cfg, device=device)
    sums, count = {}, 0
    preds = {k: [] for k in ("pred_xy", "pred_yaw", "pred_motion", "gt_xy", "gt_yaw", "gt_motion", "valid", "shots")}
    for batch in loader:
        b = to_device(batch, device)
        total, parts = compute_losses(model(b), b, cfg)
        k = b["images"].shape[0]
        for name, v in {"loss": float(total), **parts}.items():
            sums[name] = sums.get(name, 0.0) + v * k
        count += k
        p = planner.predict_batch(batch)
        preds["pred_xy"].append(p["pred_xy"])
        preds["pred_yaw"].append(p["pred_yaw"])
        preds["pred_motion"].append(p["pred_motion"])
        preds["gt_xy"].append(batch["waypoints"][..., :2].numpy())
        preds["gt_yaw"].append(batch["waypoints"][..., 2].numpy())
        preds["gt_motion"].append(batch["motion"].numpy())
        preds["valid"].append(batch["valid"].numpy())
        preds["shots"].append(batch["shots"].numpy())
    model.train(was)
    a = {k: np.concatenate(v) for k, v in preds.items()}
    summary = summarize(a["pred_xy"], a["gt_xy"], a["pred_yaw"], a["gt_yaw"], a["pred_motion"], a["gt_motion"],
                        a["valid"], a["shots"])
    out = {f"val_{k}": v / count for k, v in sums.items()}
    out.update({f"val_{m}": summary.get(m) for m in METRIC_COLUMNS})
    out["val_samples"] = count
    return out


def _step_seed(seed: int, rank: int, step: int) -> int:
    return (seed * 1_000_003 + rank * 7_919 + step * 2) % (2 ** 63)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _spawned(rank: int, world: int, port: int, threads: int, kwargs: dict) -> None:
    os.environ.update(RANK=str(rank), LOCAL_RANK=str(rank), WORLD_SIZE=str(world), MASTER_ADDR="127.0.0.1",
                      MASTER_PORT=str(port))
    torch.set_num_threads(threads)
    train(**kwargs)


def train_processes(nprocs: int, threads: int, cfg: ExperimentConfig, data_dir, out_dir, resume: bool = False,
                    cache_dir=None, opener=None, pattern: str = "*.mcap", progress: bool = True, **kwargs) -> TrainSummary:
    """:func:`train` with DDP over ``nprocs`` local CPU processes of ``threads`` torch threads each (what
    ``torchrun --nproc_per_node`` does, without it). Single-threaded ranks keep a shared or busy machine
    efficient: several threads per process wait on each other whenever one is descheduled. The run
    directory is checked and the data preprocessed here first, so user errors surface as UserError."""
    run_config(cfg, Path(out_dir), resume)
    load_data(cfg, data_dir, cache_dir, opener, progress, pattern)
    kw = dict(cfg=cfg, data_dir=str(data_dir), out_dir=str(out_dir), resume=resume, cache_dir=cache_dir,
              device="cpu", opener=opener, pattern=pattern, progress=progress, **kwargs)
    try:
        mp.start_processes(_spawned, args=(nprocs, _free_port(), threads, kw), nprocs=nprocs, start_method="spawn")
    except mp.ProcessRaisedException as e:
        lines = [ln for ln in str(e).strip().splitlines() if ln.strip()]
        raise RuntimeError(f"a training process failed: {lines[-1] if lines else e}") from None
    return TrainSummary.from_dict(json.loads((Path(out_dir) / "summary.json").read_text()))


@dataclass(frozen=True)
class TrainSummary:
    """What a training run did (written as ``summary.json``): the config and variant names, optimiser
    ``steps``, finished ``epochs_done``, wall time ``elapsed_s`` [s] (over resumes), sample counts, the best
    validation L2 [m] (None without a val split), the DDP world size, the device and the last CSV row."""

    config: str
    variant: str
    steps: int
    epochs_done: int
    elapsed_s: float
    train_samples: int
    val_samples: int
    best_val_l2_m: float | None
    world_size: int
    device: str
    last: dict | None

    def to_dict(self) -> dict:
        return {f.name: getattr(self, f.name) for f in fields(self)}

    @classmethod
    def from_dict(cls, d: dict) -> TrainSummary:
        return cls(**{f.name: d[f.name] for f in fields(cls)})

    def __getitem__(self, key: str):
        """``summary["steps"]``: the dict-style reads of the command-line front end."""
        if key not in {f.name for f in fields(self)}:
            raise KeyError(key)
        return getattr(self, key)


def _step(run: TrainSession, batch: dict, p_teacher: float) -> tuple[float, dict, int]:
    """One optimiser step on ``batch``; returns ``(loss, loss parts, batch size)``. Dropout and sampling
    draws are a function of (seed, rank, step), so a resumed run repeats them."""
    tc = run.cfg.train
    b = to_device(batch, run.device)
    torch.manual_seed(_step_seed(tc.seed, run.rank, run.step))
    run.gen.manual_seed(_step_seed(tc.seed, run.rank, run.step) + 1)
    with torch.autocast(run.device.type, dtype=run.amp_dtype, enabled=run.use_amp):
        loss, parts = compute_losses(run.model(b, p_teacher, run.gen), b, run.cfg)
    run.opt.zero_grad(set_to_none=True)
    run.scaler.scale(loss).backward()
    run.scaler.unscale_(run.opt)
    torch.nn.utils.clip_grad_norm_(run.net.parameters(), tc.grad_clip)
    run.scaler.step(run.opt)
    run.scaler.update()
    run.sched.step()
    lv = float(loss.detach())
    if not math.isfinite(lv):
        raise FloatingPointError(f"loss became {lv} at step {run.step}")
    return lv, parts, b["images"].shape[0]


def _epoch(run: TrainSession, progress: bool) -> tuple[dict, bool]:
    """Train from the current position to the end of the epoch (or to ``stop``); returns the epoch's
    metrics row (train part) and whether the run reached ``stop``."""
    tc = run.cfg.train
    run.sampler.set_epoch(run.epoch, run.epoch_step * run.per_rank_batch)
    run.model.train()
    sums, n_seen, t_epoch, done = {}, 0, time.time(), False
    bar = tqdm(total=run.steps_per_epoch, initial=run.epoch_step, desc=f"epoch {run.epoch + 1}/{tc.epochs}",
               disable=not (progress and run.main), dynamic_ncols=True)
    p_teacher = teacher_prob(run.step / max(run.total, 1), run.cfg)
    for batch in run.loader:
        if run.epoch_step >= run.steps_per_epoch:
            break
        p_teacher = teacher_prob(run.step / max(run.total, 1), run.cfg)
        lv, parts, k = _step(run, batch, p_teacher)
        for name, v in {"loss": lv, **parts}.items():
            sums[name] = sums.get(name, 0.0) + v * k
        n_seen += k
        run.step, run.epoch_step = run.step + 1, run.epoch_step + 1
        bar.update()
        bar.set_postfix(loss=f"{sums['loss'] / n_seen:.3f}", lr=f"{run.sched.get_last_lr()[0]:.1e}")
        if run.main and time.time() - run.last_ckpt > tc.ckpt_every_s:
            save_checkpoint(run, run.out / "checkpoint_last.pt")
            run.last_ckpt = time.time()
        if run.step >= run.stop:
            done = True
            break
    bar.close()
    epoch_time = time.time() - t_epoch
    row = {"epoch": run.epoch + 1, "step": run.step, "lr": run.sched.get_last_lr()[0], "teacher_prob": p_teacher,
           "epoch_time_s": epoch_time, "samples_per_s": n_seen * run.world / max(epoch_time, 1e-9)}
    row.update({("train_loss" if k == "loss" else f"train_{k}"): v / max(n_seen, 1) for k, v in sums.items()})
    return row, done


def _end_epoch(run: TrainSession, row: dict, log) -> None:
    """On rank 0: validate, keep the best checkpoint, append the CSV row, log, write ``checkpoint_last.pt``."""
    if run.val_ds is not None:
        row.update(validate(run.net, run.val_ds, run.cfg, run.device, run.cfg.train.val_samples, run.per_rank_batch))
        score = row.get("val_l2_m")
        if score is not None and score < run.best:
            run.best = score
            save_checkpoint(run, run.out / "checkpoint_best.pt")
    row["elapsed_s"] = run.elapsed0 + time.time() - run.t_start
    run.history.append({k: row.get(k) for k in CSV_COLUMNS})
    with open(run.out / "metrics.csv", "a", newline="") as f:
        csv.writer(f).writerow([_fmt(row.get(c)) for c in CSV_COLUMNS])
    msg = f"epoch {run.epoch + 1}: train loss {row.get('train_loss', float('nan')):.4f}"
    if run.val_ds is not None:
        l2 = row.get("val_l2_m")
        msg += f", val loss {row['val_loss']:.4f}, val L2 {l2:.3f} m" if l2 is not None else ""
    log(msg)
    save_checkpoint(run, run.out / "checkpoint_last.pt")
    run.last_ckpt = time.time()


def train(cfg: ExperimentConfig, data_dir, out_dir, opts: TrainOptions | None = None, **options) -> TrainSummary:
    """Train ``cfg`` on the ``train`` split under ``data_dir`` into ``out_dir``; returns the run's summary.

    ``opts`` is a :class:`TrainOptions`; its fields may instead be given as keywords (``max_steps=3``)."""
    if opts is None:
        opts = TrainOptions(**options)
    elif options:
        raise TypeError("pass either a TrainOptions or its fields as keywords, not both")
    out = Path(out_dir)
    run = setup_session(cfg, data_dir, opts, out)
    run.t_start = run.last_ckpt = time.time()
    done = run.step >= run.stop
    while not done and run.epoch < run.cfg.train.epochs:
        row, done = _epoch(run, opts.progress)
        if run.main:
            _end_epoch(run, row, opts.log)
        if run.world > 1:
            dist.barrier()
        if run.epoch_step >= run.steps_per_epoch:
            run.epoch, run.epoch_step = run.epoch + 1, 0
    summary = TrainSummary(
        config=run.cfg.name, variant=run.cfg.variant, steps=run.step, epochs_done=run.epoch,
        elapsed_s=run.elapsed0 + time.time() - run.t_start, train_samples=len(run.train_ds),
        val_samples=len(run.val_ds) if run.val_ds else 0,
        best_val_l2_m=None if not math.isfinite(run.best) else run.best, world_size=run.world,
        device=str(run.device), last=run.history[-1] if run.history else None)
    if run.main:
        (out / "summary.json").write_text(json.dumps(summary.to_dict(), indent=1) + "\n")
    if run.world > 1:
        dist.barrier()
        dist.destroy_process_group()
    return summary
