"""``parksim evaluate``: open-loop metrics of a trained planner on one split of a generated dataset.

Contributed to the ``parksim`` command line through the ``parksim.commands`` entry point
``evaluate = "model.evaluation.cli:register"``.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from parksim.cli_args import add_device_arg, add_loader_workers_arg, add_quiet_arg
from parksim.errors import UserError, check_out_dir, check_out_file, writing


def register(subparsers) -> None:
    """Add the ``evaluate`` sub-command to the ``parksim`` parser."""
    p = subparsers.add_parser(
        "evaluate",
        help="open-loop metrics (L2, Fourier, Hausdorff, AHE, motion accuracy, gear-shift points) on a split",
        description="Run a trained planner over every sample of one split of a generated dataset and report "
        "the SunnyParking paper's open-loop metrics, overall and per shot category.",
    )
    p.add_argument("--checkpoint", required=True, type=Path,
                   help="a checkpoint written by `parksim train`, or a shipped planner's name (sunnyparking-cpu)")
    p.add_argument("--data", required=True, type=Path, help="dataset directory (the output of `parksim generate`)")
    p.add_argument("--split", default="test", choices=("train", "val", "test", "all"),
                   help="episodes whose metadata `split` is this, or all of them (default: test)")
    p.add_argument("--json", action="store_true", help="print the metrics as JSON (default: a short table)")
    p.add_argument("--dump-predictions", type=Path, metavar="NPZ",
                   help="write pred_xy, gt_xy, pred_yaw, gt_yaw, pred_motion, gt_motion, valid, shots here")
    p.add_argument("--report", type=Path, metavar="DIR",
                   help="add this run to a report directory and rebuild its Markdown tables and PNGs")
    p.add_argument("--name", help="the run's name in the report (default: the checkpoint's config name)")
    p.add_argument("--batch-size", type=int, default=32, help="samples per forward pass (default 32)")
    add_device_arg(p)
    add_loader_workers_arg(p)
    p.add_argument("--cache", type=Path, help="preprocessed-shard cache directory (default: DATA/.model_cache)")
    p.add_argument("--threads", type=int, help="torch CPU threads (default: torch's choice)")
    p.add_argument("--max-samples", type=int, help="evaluate only the first N samples (for quick checks)")
    add_quiet_arg(p)
    p.set_defaults(func=handler)


def _table(result: dict) -> str:
    def f(x, nd=3):
        return "/" if x is None else f"{x:.{nd}f}"

    rows = [("all", result)] + [(f"{k}-shot", b) for k, b in sorted(result.get("by_shots", {}).items(),
                                                                         key=lambda kv: int(kv[0]))]
    out = [f"{'':8} {'samples':>8} {'L2 m':>7} {'Fourier':>8} {'Haus m':>7} {'AHE deg':>8} {'motion':>7} "
           f"{'shift m':>8} {'#shift':>7}"]
    for name, b in rows:
        out.append(f"{name:8} {b['samples']:8d} {f(b['l2_m']):>7} {f(b['fourier_diff'], 2):>8} {f(b['hausdorff_m']):>7} "
                   f"{f(b['ahe_deg'], 2):>8} {f(b['motion_accuracy']):>7} {f(b['shift_error_m']):>8} "
                   f"{f(b['shift_count_accuracy']):>7}")
    return "\n".join(out)


def handler(args: argparse.Namespace) -> int:
    from model.evaluation.evaluate import EvalOptions, evaluate, write_outputs
    from model.pretrained import resolve_checkpoint

    args.checkpoint = resolve_checkpoint(args.checkpoint)
    if not args.checkpoint.is_file():
        raise UserError(f"checkpoint not found: {args.checkpoint}")
    if not args.data.is_dir():
        raise UserError(f"dataset directory not found: {args.data}")
    if args.batch_size < 1 or args.loader_workers < 0 or (args.max_samples is not None and args.max_samples < 1):
        raise UserError("--batch-size and --max-samples must be >= 1 and --loader-workers >= 0")
    if args.dump_predictions is not None:
        check_out_file(args.dump_predictions, "--dump-predictions", make_parent=True)
    if args.report is not None:
        check_out_dir(args.report, "--report")
    if args.threads is not None:
        if args.threads < 1:
            raise UserError("--threads must be >= 1")
        import torch

        torch.set_num_threads(args.threads)
    opts = EvalOptions(batch_size=args.batch_size, device=args.device, workers=args.loader_workers,
                       max_samples=args.max_samples, progress=not args.quiet)
    result, arrays = evaluate(args.checkpoint, args.data, args.split, opts, cache_dir=args.cache)
    with writing(args.dump_predictions or args.report, "the predictions or report"):
        write_outputs(result, arrays, dump=args.dump_predictions, report=args.report, name=args.name)
    print(json.dumps(result, indent=1, allow_nan=False) if args.json else _table(result))
    return 0
