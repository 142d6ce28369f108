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
``train_processes`` runs DDP over local CPU processes without torchrun.
"""

from __future__ import annotations

import csv
import json
import math
import os
import socket
import time
from collections.abc import Callable
from dataclasses import dataclass, field, fields
from pathlib import Path

import numpy as np
import torch
import torch.distributed as dist
import torch.multiprocessing as mp
from tqdm import tqdm

from model.configs import ExperimentConfig
from model.data.dataset import EpisodeDataset, EpochSampler, load_split
from model.data.features import calibration_to_arrays
from model.evaluation.metrics import summarize
from model.nets.factory import build_model
from model.predict import CHECKPOINT_FORMAT, Planner, load_checkpoint, to_device
from model.training.losses import compute_losses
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


def teacher_prob(progress: float, cfg: ExperimentConfig) -> float:
    """Probability of feeding the ground-truth token (1 without scheduled sampling); progress in [0, 1]."""
    t = cfg.train
    if not t.scheduled_sampling:
        return 1.0
    return float(np.clip((t.ss_end - progress) / (t.ss_end - t.ss_start), 0.0, 1.0))


def _dist_env() -> tuple[int, int, int]:
    return int(os.environ.get("RANK", 0)), int(os.environ.get("WORLD_SIZE", 1)), int(os.environ.get("LOCAL_RANK", 0))


def _save(obj: dict, path: Path) -> None:
    tmp = path.with_suffix(".tmp")
    torch.save(obj, tmp)
    os.replace(tmp, path)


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


@dataclass
class _Run:
    """One training session: what :func:`_setup` builds and the loop mutates (the position in the schedule,
    the best score and the history are what a checkpoint stores)."""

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


def _restore(run: _Run, ck: dict | None, opts: TrainOptions) -> None:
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


def _log_start(run: _Run, opts: TrainOptions, t_data: float) -> None:
    world, val_ds = run.world, run.val_ds
    opts.log(f"train: {run.cfg.name} ({sum(p.numel() for p in run.net.parameters()) / 1e6:.2f}M parameters) on "
             f"{run.device}{f' x{world}' if world > 1 else ''}; {len(run.train_ds)} train / "
             f"{len(val_ds) if val_ds else 0} val samples; {run.steps_per_epoch} steps/epoch, {run.total} steps"
             + (f" (stopping at {run.stop})" if run.stop < run.total else "")
             + f"; data ready in {time.time() - t_data:.0f} s")


def _setup(cfg: ExperimentConfig, data_dir, opts: TrainOptions, out: Path) -> _Run:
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
    run = _Run(cfg, out, device, rank, world, train_ds, val_ds, sampler, loader, per_rank_batch, steps_per_epoch,
               total, stop, net, model, opt, sched, scaler, use_amp, torch.Generator(), calib)
    _restore(run, ck, opts)
    if main and not (out / "metrics.csv").exists():
        with open(out / "metrics.csv", "w", newline="") as f:
            csv.writer(f).writerow(CSV_COLUMNS)
    if main:
        _log_start(run, opts, t_data)
    return run


def _checkpoint(run: _Run, path: Path) -> None:
    """Write everything a resume needs (model, optimiser, schedule, scaler, position, best, history)."""
    _save({"format": CHECKPOINT_FORMAT, "config": run.cfg.to_dict(), "model": run.net.state_dict(),
           "optimizer": run.opt.state_dict(), "scheduler": run.sched.state_dict(), "scaler": run.scaler.state_dict(),
           "step": run.step, "epoch": run.epoch, "epoch_step": run.epoch_step,
           "best": run.best, "history": run.history, "elapsed_s": run.elapsed0 + time.time() - run.t_start,
           "calibration": run.calib, "variant": run.cfg.variant}, path)


def _step(run: _Run, batch: dict, p_teacher: float) -> tuple[float, dict, int]:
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


def _epoch(run: _Run, progress: bool) -> tuple[dict, bool]:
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
            _checkpoint(run, run.out / "checkpoint_last.pt")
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


def _end_epoch(run: _Run, row: dict, log) -> None:
    """On rank 0: validate, keep the best checkpoint, append the CSV row, log, write ``checkpoint_last.pt``."""
    if run.val_ds is not None:
        row.update(validate(run.net, run.val_ds, run.cfg, run.device, run.cfg.train.val_samples, run.per_rank_batch))
        score = row.get("val_l2_m")
        if score is not None and score < run.best:
            run.best = score
            _checkpoint(run, run.out / "checkpoint_best.pt")
    row["elapsed_s"] = run.elapsed0 + time.time() - run.t_start
    run.history.append({k: row.get(k) for k in CSV_COLUMNS})
    with open(run.out / "metrics.csv", "a", newline="") as f:
        csv.writer(f).writerow([_fmt(row.get(c)) for c in CSV_COLUMNS])
    msg = f"epoch {run.epoch + 1}: train loss {row.get('train_loss', float('nan')):.4f}"
    if run.val_ds is not None:
        l2 = row.get("val_l2_m")
        msg += f", val loss {row['val_loss']:.4f}, val L2 {l2:.3f} m" if l2 is not None else ""
    log(msg)
    _checkpoint(run, run.out / "checkpoint_last.pt")
    run.last_ckpt = time.time()


def train(cfg: ExperimentConfig, data_dir, out_dir, opts: TrainOptions | None = None, **options) -> TrainSummary:
    """Train ``cfg`` on the ``train`` split under ``data_dir`` into ``out_dir``; returns the run's summary.

    ``opts`` is a :class:`TrainOptions`; its fields may instead be given as keywords (``max_steps=3``)."""
    if opts is None:
        opts = TrainOptions(**options)
    elif options:
        raise TypeError("pass either a TrainOptions or its fields as keywords, not both")
    out = Path(out_dir)
    run = _setup(cfg, data_dir, opts, out)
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
