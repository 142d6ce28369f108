"""``parksim train``: train a planner from generated episodes.

    parksim train --data DIR --config NAME --out RUN [--epochs E] [--max-steps N] [--resume]
                  [--batch-size B] [--lr LR] [--loader-workers W] [--cache DIR] [--device auto|cpu|cuda[:N]] [--procs P]
                  [--threads T] [--seed S] [--channels-last] [--quiet]

NAME is ``PRESET[/VARIANT]`` (``model.configs``: presets paper, cpu, tiny; variants sunnyparking,
parking_e2e, transfuser, set1..set8) or a ``config.json`` a run wrote. On the CPU the command
runs DDP over ``--procs`` local processes of ``--threads`` threads (default: one single-threaded process
per core, up to 8 and at least 2 samples per process), which uses a small or shared machine best. Under
``torchrun --nproc_per_node=N -m parksim.cli train ...`` (GPUs, or several machines) torchrun's processes
are the DDP ranks.
Registered through the ``parksim.commands`` entry point ``train = "model.training.cli:register"``.
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path

from parksim.cli_args import DEVICE_AUTO, add_device_arg, add_loader_workers_arg, add_quiet_arg
from parksim.errors import UserError, check_out_dir


def register(subparsers) -> None:
    p = subparsers.add_parser("train", help="train SunnyParking or a baseline on generated episodes")
    p.add_argument("--data", required=True, help="directory of generated episodes (*.mcap)")
    p.add_argument("--config", required=True, help="PRESET[/VARIANT], e.g. cpu, cpu/transfuser, paper/set3, cpu/closed_loop, "
                                                   "or a config.json")
    p.add_argument("--out", required=True, help="run directory (checkpoints, metrics.csv)")
    p.add_argument("--epochs", type=int, help="number of epochs (default: the preset's)")
    p.add_argument("--max-steps", type=int, help="stop after this many optimiser steps in total (the learning-rate "
                                                 "schedule still spans --epochs, so --resume continues it)")
    p.add_argument("--resume", action="store_true", help="continue the run in --out from checkpoint_last.pt")
    p.add_argument("--init-weights", metavar="CHECKPOINT",
                   help="start from this checkpoint's (or shipped planner's, e.g. sunnyparking-cpu) weights: "
                        "fine-tuning, e.g. under a config with other targets; the network must be the same")
    p.add_argument("--batch-size", type=int, help="global batch size (default: the preset's)")
    p.add_argument("--lr", type=float, help="peak learning rate of the schedule (default: the config's; a "
                                            "fine-tuning from --init-weights usually takes a fraction of it)")
    add_loader_workers_arg(p, default=None, default_text="the preset's")
    p.add_argument("--cache", help="preprocessed-shard cache directory (default: DATA/.model_cache)")
    add_device_arg(p, "training", onnx=False)
    p.add_argument("--procs", type=int, help="CPU training processes (DDP over gloo; default: one per core, "
                                            "at most 8); 1 on CUDA (use torchrun for several GPUs)")
    p.add_argument("--threads", type=int, help="torch threads per process (default: cores / processes)")
    p.add_argument("--seed", type=int, help="training seed (default: the preset's)")
    p.add_argument("--channels-last", action="store_true", default=None,
                   help="the convolutions in channels-last memory format (about 10 %% more samples per CPU-second "
                        "on a CPU; other bits than the default NCHW; TrainConfig.channels_last)")
    add_quiet_arg(p)
    p.set_defaults(func=run)


def check_lr(lr: float | None) -> None:
    """``--lr`` of ``parksim train`` and ``parksim dagger``: a positive, finite learning rate (None: the
    config's); else a one-line UserError."""
    if lr is not None and not (math.isfinite(lr) and lr > 0):
        raise UserError(f"--lr must be a positive number, got {lr:g}")


def resolve_config(name: str):
    """A named config, or one read from a JSON file."""
    from model.configs import ExperimentConfig
    from model.presets import get_config

    if name.endswith(".json"):
        path = Path(name)
        if not path.is_file():
            raise UserError(f"no such config file: {path}")
        try:
            return ExperimentConfig.from_dict(json.loads(path.read_text()))
        except (ValueError, TypeError) as e:
            raise UserError(f"{path}: not a valid config ({e})") from None
    try:
        return get_config(name)
    except ValueError as e:
        raise UserError(str(e)) from None


def run(args) -> int:
    import torch

    from model.presets import with_overrides
    from model.training.train import train, train_processes

    for flag in ("epochs", "max_steps", "batch_size", "threads", "procs"):
        v = getattr(args, flag)
        if v is not None and v < 1:
            raise UserError(f"--{flag.replace('_', '-')} must be at least 1")
    check_lr(args.lr)
    if args.loader_workers is not None and args.loader_workers < 0:
        raise UserError("--loader-workers must be >= 0")
    if not Path(args.data).is_dir():
        raise UserError(f"no such data directory: {args.data}")
    check_out_dir(args.out, "--out")
    if args.cache:
        check_out_dir(args.cache, "--cache")
    device = None if args.device == DEVICE_AUTO else args.device  # None: train() picks CUDA when present
    if device and device.startswith("cuda") and not torch.cuda.is_available():
        raise UserError("--device cuda: no CUDA device here")
    if device == "onnx":
        raise UserError("--device onnx runs the planner call (evaluate, closed-loop, benchmark), not training")
    cfg = with_overrides(resolve_config(args.config), epochs=args.epochs, batch_size=args.batch_size,
                         num_workers=args.loader_workers, seed=args.seed, lr=args.lr,
                         channels_last=args.channels_last)
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    cuda = (device or ("cuda" if torch.cuda.is_available() else "cpu")).startswith("cuda")
    init = None
    if args.init_weights:
        from model.pretrained import resolve_checkpoint

        init = resolve_checkpoint(args.init_weights)
        if not Path(init).is_file():
            raise UserError(f"--init-weights {args.init_weights}: no such checkpoint")
    common = dict(max_steps=args.max_steps, resume=args.resume, cache_dir=args.cache, progress=not args.quiet,
                  init_weights=init)
    if "WORLD_SIZE" in os.environ:  # launched by torchrun: this process is one rank
        world = int(os.environ["WORLD_SIZE"])
        torch.set_num_threads(args.threads or max(1, cores // world))
        summary = train(cfg, args.data, args.out, device=device, **common)
    else:
        procs = args.procs or (1 if cuda else max(1, min(cores, 8, cfg.train.batch_size // 2)))
        if procs > 1 and cuda:
            raise UserError("--procs > 1 trains on CPU processes; for several GPUs use torchrun --nproc_per_node")
        threads = args.threads or max(1, cores // procs)
        if procs > 1:
            summary = train_processes(procs, threads, cfg, args.data, args.out, **common)
        else:
            torch.set_num_threads(threads)
            summary = train(cfg, args.data, args.out, device=device, **common)
    if int(os.environ.get("RANK", 0)) == 0:
        best = summary["best_val_l2_m"]
        print(f"trained {summary['variant']} for {summary['steps']} steps in {summary['elapsed_s'] / 60:.1f} min"
              + (f"; best val L2 {best:.3f} m" if best is not None else "") + f" -> {args.out}")
    return 0


def register_export(subparsers) -> None:
    """Add ``parksim export-planner``: a trained checkpoint -> a slim planner file (what ships as pretrained)."""
    p = subparsers.add_parser("export-planner", help="write a checkpoint's planner without its optimiser state "
                                                     "(the form model/pretrained ships)")
    p.add_argument("--checkpoint", required=True, help="a checkpoint written by `parksim train` or `parksim dagger`")
    p.add_argument("--out", required=True, help="the planner file to write (.pt)")
    p.add_argument("--provenance", metavar="JSON",
                   help="a JSON object stored with the planner (data, training and DAgger commands, code version)")
    p.set_defaults(func=run_export)


def run_export(args) -> int:
    from datagen.dataset.schema import code_version
    from model.predict import export_planner
    from parksim.errors import check_out_file, writing

    out = check_out_file(args.out, "--out", formats=(".pt",))
    provenance = {}
    if args.provenance:
        try:
            provenance = json.loads(args.provenance)
        except json.JSONDecodeError as e:
            raise UserError(f"--provenance: not JSON ({e.msg})") from None
        if not isinstance(provenance, dict):
            raise UserError("--provenance must be a JSON object")
    provenance.setdefault("exported_by", code_version())
    provenance.setdefault("source", str(args.checkpoint))
    with writing(out, "--out"):
        meta = export_planner(args.checkpoint, out, provenance)
    print(f"{meta['variant']} planner (step {meta.get('step')}) -> {out} ({out.stat().st_size / 1e6:.1f} MB)")
    return 0
