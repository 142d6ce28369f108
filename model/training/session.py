"""One training session's set-up and state (:func:`setup_session` builds it, :mod:`model.training.train`
runs it): how to run (:class:`TrainOptions`), the run directory and the configuration to resume
(:func:`run_config`), the data (:func:`load_data`), the process group, the network, the optimiser, the
learning-rate schedule (:func:`lr_factor`), the columns of ``metrics.csv`` and what a checkpoint holds
(:func:`save_checkpoint`).
"""

from __future__ import annotations

import csv
import math
import os
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import torch
import torch.distributed as dist

from model.configs import ExperimentConfig
from model.data.dataset import EpisodeDataset, EpochSampler, load_split
from model.data.features import calibration_to_arrays
from model.nets.factory import build_model
from model.predict import CHECKPOINT_FORMAT, load_checkpoint
from parksim.errors import UserError

METRIC_COLUMNS = ("l2_m", "fourier_diff", "hausdorff_m", "ahe_deg", "motion_accuracy", "shift_error_m",
                  "shift_count_accuracy")

LOSS_PARTS = ("depth", "token_ce", "waypoint", "motion_ce", "smooth")

CSV_COLUMNS = (("epoch", "step", "lr", "teacher_prob", "train_loss") + tuple(f"train_{p}" for p in LOSS_PARTS)
               + ("val_loss",) + tuple(f"val_{p}" for p in LOSS_PARTS) + tuple(f"val_{m}" for m in METRIC_COLUMNS)
               + ("val_samples", "epoch_time_s", "samples_per_s", "elapsed_s"))



def lr_factor(step: int, total: int, warmup: int, lr: float, min_lr: float) -> float:
    """Multiplier of the base lr at optimiser step ``step``: linear warm-up over ``warmup`` steps, then a
    cosine from 1 down to min_lr / lr at ``total``."""
    if step < warmup:
        return (step + 1) / warmup
    t = min(max(step - warmup, 0) / max(total - warmup, 1), 1.0)
    floor = min_lr / lr
    return floor + (1 - floor) * 0.5 * (1 + math.cos(math.pi * t))



def _dist_env() -> tuple[int, int, int]:
    return int(os.environ.get("RANK", 0)), int(os.environ.get("WORLD_SIZE", 1)), int(os.environ.get("LOCAL_RANK", 0))



def _save(obj: dict, path: Path) -> None:
    tmp = path.with_suffix(".tmp")
    torch.save(obj, tmp)
    os.replace(tmp, path)



def run_config(cfg: ExperimentConfig, out: Path, resume: bool) -> tuple[ExperimentConfig, dict | None]:
    """The configuration to train and the checkpoint to resume from (None for a new run); UserError when
    ``out`` holds a run and ``resume`` is off, or resuming finds no checkpoint or another config."""
    last = Path(out) / "checkpoint_last.pt"
    if not resume:
        if last.exists():
            raise UserError(f"{out} already holds a run; pass --resume to continue it or choose another --out")
        return cfg, None
    if not last.exists():
        raise UserError(f"--resume: no {last}")
    ck = load_checkpoint(last)
    stored = ExperimentConfig.from_dict(ck["config"])
    if cfg.name != stored.name:
        raise UserError(f"--resume: {out} was trained with config {stored.name!r}, not {cfg.name!r}")
    train_cfg = {**ck["config"]["train"], "epochs": cfg.train.epochs}
    return ExperimentConfig.from_dict({**ck["config"], "train": train_cfg}), ck



def load_data(cfg: ExperimentConfig, data_dir, cache_dir=None, opener=None, progress: bool = False,
              pattern: str = "*.mcap"):
    """(train, val) cached episodes under ``data_dir`` (preprocessing what is missing); UserError without
    training episodes."""
    def _load(split):
        try:
            return load_split(data_dir, split, cfg, cache_dir, workers=cfg.train.num_workers, opener=opener,
                              progress=progress, pattern=pattern)
        except FileNotFoundError as e:
            raise UserError(str(e)) from None
    train_eps, val_eps = _load("train"), _load("val")
    if not train_eps:
        raise UserError(f"no episodes of the train split under {data_dir}")
    return train_eps, val_eps



@dataclass(frozen=True)
class TrainOptions:
    """How to run one training (not what to train: that is the :class:`ExperimentConfig`).

    ``max_steps``: stop after this many optimiser steps (None: train every epoch; the schedule spans every
    epoch unless ``anneal_to_stop``); ``anneal_to_stop``: the schedule (learning rate, scheduled sampling)
    spans the steps this run takes -- ``max_steps`` when it stops early -- so a run stopped by it ends
    annealed, not at the schedule's midpoint (``parksim dagger``'s fine-tunings); ``resume``: continue
    ``checkpoint_last.pt``; ``cache_dir``: the preprocessed episode cache (default next to the data); ``device``: torch device (None: this rank's CUDA device, else
    CPU); ``opener``/``pattern``: how episode files are found and opened; ``progress``: tqdm bars;
    ``log``: where the one-line progress messages go; ``init_weights``: a checkpoint whose model weights a
    new run starts from (fine-tuning, ``parksim dagger``; its config must build the same network; a
    resumed run takes its weights from ``checkpoint_last.pt`` instead).
    """

    max_steps: int | None = None
    anneal_to_stop: bool = False
    resume: bool = False
    cache_dir: str | os.PathLike | None = None
    device: str | None = None
    opener: Callable | None = None
    pattern: str = "*.mcap"
    progress: bool = True
    log: Callable[[str], object] = print
    init_weights: str | os.PathLike | None = None

    def __post_init__(self) -> None:
        if self.max_steps is not None and self.max_steps < 1:
            raise UserError("max_steps must be at least 1")



@dataclass
class TrainSession:
    """One training session: what :func:`setup_session` builds and the loop mutates (the position in the
    schedule, the best score and the history are what a checkpoint stores)."""

    cfg: ExperimentConfig
    out: Path
    device: torch.device
    rank: int
    world: int
    train_ds: EpisodeDataset
    val_ds: EpisodeDataset | None
    sampler: EpochSampler
    loader: torch.utils.data.DataLoader
    per_rank_batch: int
    steps_per_epoch: int
    total: int
    stop: int
    net: torch.nn.Module
    model: torch.nn.Module
    opt: torch.optim.Optimizer
    sched: torch.optim.lr_scheduler.LambdaLR
    scaler: torch.amp.GradScaler
    use_amp: bool
    gen: torch.Generator
    calib: dict
    amp_dtype: torch.dtype = torch.float16  # of the autocast when use_amp (bench/bench_train.py tries bfloat16)
    step: int = 0
    epoch: int = 0
    epoch_step: int = 0
    best: float = math.inf
    history: list = field(default_factory=list)
    elapsed0: float = 0.0
    t_start: float = 0.0
    last_ckpt: float = 0.0

    @property
    def main(self) -> bool:
        return self.rank == 0



def _start_process(opts: TrainOptions) -> tuple[int, int, torch.device]:
    """This process's rank, the world size and its device; joins the process group when there are several."""
    rank, world, local_rank = _dist_env()
    device = opts.device
    if device is None:
        device = f"cuda:{local_rank}" if torch.cuda.is_available() else "cpu"
    device = torch.device(device)
    if world > 1 and not dist.is_initialized():
        if device.type == "cuda":
            torch.cuda.set_device(device)
        dist.init_process_group("nccl" if device.type == "cuda" else "gloo")
    return rank, world, device



def _datasets(cfg: ExperimentConfig, data_dir, opts: TrainOptions, main: bool,
              world: int) -> tuple[EpisodeDataset, EpisodeDataset | None]:
    """The train and val datasets: rank 0 preprocesses, the others then read the finished cache."""
    if main:
        train_eps, val_eps = load_data(cfg, data_dir, opts.cache_dir, opts.opener, opts.progress, opts.pattern)
    if world > 1:
        dist.barrier()
    if not main:
        train_eps, val_eps = load_data(cfg, data_dir, opts.cache_dir, opts.opener, False, opts.pattern)
    train_ds = EpisodeDataset(train_eps, cfg, train=True, seed=cfg.train.seed)
    val_ds = EpisodeDataset(val_eps, cfg, train=False) if val_eps else None
    return train_ds, val_ds



def _loader(train_ds: EpisodeDataset, cfg: ExperimentConfig, rank: int, world: int,
            device: torch.device) -> tuple[EpochSampler, torch.utils.data.DataLoader, int]:
    """This rank's sampler and loader of the train set, and its share of the batch."""
    tc = cfg.train
    sampler = EpochSampler(len(train_ds), tc.seed, True, rank, world)
    per_rank_batch = max(tc.batch_size // world, 1)
    loader = torch.utils.data.DataLoader(
        train_ds, batch_size=per_rank_batch, sampler=sampler, num_workers=tc.num_workers,
        drop_last=len(sampler) >= per_rank_batch, pin_memory=device.type == "cuda",
        persistent_workers=tc.num_workers > 0)
    return sampler, loader, per_rank_batch



def _schedule_length(cfg: ExperimentConfig, opts: TrainOptions, sampler: EpochSampler,
                     per_rank_batch: int) -> tuple[int, int, int]:
    """``(steps per epoch, steps the schedule spans, step the run stops at)``."""
    steps_per_epoch = max(len(sampler) // per_rank_batch, 1)
    total = cfg.train.epochs * steps_per_epoch  # the schedule spans every epoch; max_steps only stops early ...
    stop = total if opts.max_steps is None else min(total, opts.max_steps)
    if opts.anneal_to_stop:
        total = stop  # ... unless the run is to end annealed
    return steps_per_epoch, total, stop



def _optimisation(cfg: ExperimentConfig, net: torch.nn.Module, total: int, device: torch.device):
    """``(optimiser, schedule, gradient scaler, mixed precision on)`` for ``net`` over ``total`` steps."""
    tc = cfg.train
    opt = torch.optim.Adam(net.parameters(), lr=tc.lr)
    warmup = int(tc.warmup_frac * total)
    sched = torch.optim.lr_scheduler.LambdaLR(opt, lambda s: lr_factor(s, total, warmup, tc.lr, tc.min_lr))
    use_amp = tc.amp and device.type == "cuda"
    scaler = torch.amp.GradScaler("cuda", enabled=use_amp)
    return opt, sched, scaler, use_amp



def _restore(run: TrainSession, ck: dict | None, opts: TrainOptions) -> None:
    """Load a resumed run's stored state (weights, optimiser, schedule, scaler, position, best, history), or
    the initial weights of ``opts.init_weights``."""
    if ck is not None:
        run.net.load_state_dict(ck["model"])
        run.opt.load_state_dict(ck["optimizer"])
        run.sched.load_state_dict(ck["scheduler"])
        run.scaler.load_state_dict(ck["scaler"])
        run.step, run.epoch, run.epoch_step = ck["step"], ck["epoch"], ck["epoch_step"]
        run.best, run.history, run.elapsed0 = ck["best"], list(ck["history"]), ck["elapsed_s"]
        if run.epoch_step >= run.steps_per_epoch:
            run.epoch, run.epoch_step = run.epoch + 1, 0
    elif opts.init_weights is not None:
        init = load_checkpoint(opts.init_weights)
        try:
            run.net.load_state_dict(init["model"])
        except RuntimeError as e:
            raise UserError(f"{opts.init_weights}: its weights do not fit config {run.cfg.name!r} "
                            f"({str(e).splitlines()[0]})") from None



def _log_start(run: TrainSession, opts: TrainOptions, t_data: float) -> None:
    world, val_ds = run.world, run.val_ds
    opts.log(f"train: {run.cfg.name} ({sum(p.numel() for p in run.net.parameters()) / 1e6:.2f}M parameters) on "
             f"{run.device}{f' x{world}' if world > 1 else ''}; {len(run.train_ds)} train / "
             f"{len(val_ds) if val_ds else 0} val samples; {run.steps_per_epoch} steps/epoch, {run.total} steps"
             + (f" (stopping at {run.stop})" if run.stop < run.total else "")
             + f"; data ready in {time.time() - t_data:.0f} s")



def setup_session(cfg: ExperimentConfig, data_dir, opts: TrainOptions, out: Path) -> TrainSession:
    """Process group, run directory, data, model, optimiser, schedule and (when resuming) their stored state."""
    rank, world, device = _start_process(opts)
    main = rank == 0
    cfg, ck = run_config(cfg, out, opts.resume)
    if main:
        out.mkdir(parents=True, exist_ok=True)
        (out / "config.json").write_text(cfg.to_json() + "\n")
    t_data = time.time()
    train_ds, val_ds = _datasets(cfg, data_dir, opts, main, world)
    sampler, loader, per_rank_batch = _loader(train_ds, cfg, rank, world, device)
    steps_per_epoch, total, stop = _schedule_length(cfg, opts, sampler, per_rank_batch)

    torch.manual_seed(cfg.train.seed)
    net = build_model(cfg).to(device)
    if cfg.train.channels_last:
        net.to(memory_format=torch.channels_last)  # TrainConfig.channels_last: the convolutions in NHWC
    model = torch.nn.parallel.DistributedDataParallel(net, device_ids=[device.index] if device.type == "cuda" else None
                                                      ) if world > 1 else net
    opt, sched, scaler, use_amp = _optimisation(cfg, net, total, device)
    calib = {k: torch.from_numpy(v)
             for k, v in calibration_to_arrays(train_ds.calibration(0), cfg.data.cameras).items()}
    run = TrainSession(cfg, out, device, rank, world, train_ds, val_ds, sampler, loader, per_rank_batch,
                       steps_per_epoch, total, stop, net, model, opt, sched, scaler, use_amp, torch.Generator(), calib)
    _restore(run, ck, opts)
    if main and not (out / "metrics.csv").exists():
        with open(out / "metrics.csv", "w", newline="") as f:
            csv.writer(f).writerow(CSV_COLUMNS)
    if main:
        _log_start(run, opts, t_data)
    return run



def save_checkpoint(run: TrainSession, path: Path) -> None:
    """Write everything a resume needs (model, optimiser, schedule, scaler, position, best, history)."""
    _save({"format": CHECKPOINT_FORMAT, "config": run.cfg.to_dict(), "model": run.net.state_dict(),
           "optimizer": run.opt.state_dict(), "scheduler": run.sched.state_dict(), "scaler": run.scaler.state_dict(),
           "step": run.step, "epoch": run.epoch, "epoch_step": run.epoch_step,
           "best": run.best, "history": run.history, "elapsed_s": run.elapsed0 + time.time() - run.t_start,
           "calibration": run.calib, "variant": run.cfg.variant}, path)

