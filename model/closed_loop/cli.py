"""``parksim closed-loop``: a trained planner (or the expert) parks the car inside the simulator.

Contributed to the ``parksim`` command line through the ``parksim.commands`` entry point
``closed-loop = "model.closed_loop.cli:register"``.
"""

from __future__ import annotations

import argparse
import json
import re
import sys

from parksim.errors import UserError


def int_list(text: str, what: str) -> list[int]:
    """``"0-32"``, ``"0,5,10"`` or ``"3"`` (ranges inclusive, mixed freely) -> sorted unique non-negative ints."""
    out: set[int] = set()
    for part in str(text).split(","):
        part = part.strip()
        m = re.fullmatch(r"(\d+)(?:-(\d+))?", part)
        if not m or (m.group(2) is not None and int(m.group(2)) < int(m.group(1))):
            raise UserError(f"--{what}: {part!r} is not a non-negative number or a range A-B")
        lo = int(m.group(1))
        out.update(range(lo, int(m.group(2) or lo) + 1))
    return sorted(out)


def register(subparsers) -> None:
    """Add the ``closed-loop`` sub-command to the ``parksim`` parser."""
    p = subparsers.add_parser(
        "closed-loop",
        help="drive a trained planner (or the expert) in the simulator and report E2E Parking's closed-loop metrics",
        description="For each task, at 5 Hz: render the four cameras, run the planner through the training input "
        "builder, follow its first direction segment with the expert's tracking controller at the physics rate; "
        "end on success (stopped, < 0.25 m, < 2.5 deg), collision, leaving the area, or the time limit. Reports "
        "target success / fail, non-target success, collision, outbound and timeout rates, position and "
        "orientation error, parking and inference time, and gear shifts against the expert on the same tasks.",
    )
    p.add_argument("--checkpoint", required=True,
                   help="a checkpoint written by `parksim train`, `expert` for the datagen expert (reference row), "
                        "or `oracle`: a perfect planner -- the expert's own future from the current state in the "
                        "model's output format (30 waypoints at 5 Hz, motion states, valid mask), followed through "
                        "the same controller as a model; no cameras are rendered. Perturbations: "
                        "`oracle:offset=D` (every waypoint D m sideways, + left, in base_link), `oracle:noise=S` "
                        "(independent N(0, S) m on x and y of every waypoint, redrawn each tick from the task's "
                        "seed), `oracle:horizon=K` (only the first K waypoints valid), combinable: "
                        "`oracle:offset=0.15,noise=0.1`")
    p.add_argument("--slots", default="train",
                   help="train (target slots 0-15), heldout (H0-H15), all, or a comma list of slot labels "
                        "(default: train)")
    p.add_argument("--spawns", default="0-32", help="spawn cells, e.g. 0-32 or 0,16,32 (default: all 33)")
    p.add_argument("--seeds", default="100",
                   help="scene seeds, e.g. 100 or 100-102 (default 100: a seed `parksim generate` does not use "
                        "for datasets below 52,800 raw tasks)")
    p.add_argument("--workers", type=int, default=None, help="worker processes (default: all cores)")
    p.add_argument("--max-time", type=float, default=60.0, help="time limit per task, simulated s (default 60)")
    p.add_argument("--settle-time", type=float, default=6.0,
                   help="end a task once the car has stood still this long, s (default 6)")
    p.add_argument("--driver", default="steady",
                   help="datagen driver profile for the tracking controller and the expert's routes (default steady)")
    p.add_argument("--no-expert", action="store_true", help="do not drive the expert on each task for the "
                                                            "gear-shift comparison")
    p.add_argument("--device", default="cpu", help="torch device of the planner (default cpu)")
    p.add_argument("--json", action="store_true", help="print JSON (summary per slot set and every task's result)")
    p.add_argument("--video", metavar="DIR", help="write an mp4 replay of every failed task here")
    p.add_argument("--report", metavar="FILE.md",
                   help="add this run's rows to a Markdown table (rows kept in FILE.md.json beside it)")
    p.add_argument("--name", help="the planner's name in the table (default: the checkpoint's variant)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=handler)


def handler(args: argparse.Namespace) -> int:
    from datagen.generation.workers import default_workers
    from model.closed_loop.runner import EXPERT, ClosedLoopConfig, config_dict, run_closed_loop, tasks_for
    from model.closed_loop.metrics import markdown_table, summarize_by_set, update_report

    slots = args.slots if args.slots in ("train", "heldout", "all") else [s.strip() for s in args.slots.split(",")
                                                                        if s.strip()]
    spawns = int_list(args.spawns, "spawns")
    seeds = int_list(args.seeds, "seeds")
    workers = default_workers() if args.workers is None else args.workers
    if workers < 1:
        raise UserError("--workers must be at least 1")
    cfg = ClosedLoopConfig(max_time=args.max_time, settle_time=args.settle_time, driver=args.driver,
                           compare_expert=not args.no_expert and args.checkpoint != EXPERT,
                           video_dir=args.video, device=args.device)
    tasks = tasks_for(slots, spawns, seeds)
    from parksim.config import SimConfig

    n_cells = SimConfig.preset(cfg.sim_preset).spawn.n_cells
    if max(spawns) >= n_cells:
        raise UserError(f"--spawns: the spawn grid has cells 0-{n_cells - 1}")
    from parksim.lot import build_lot

    lot = build_lot(cfg.sim.lot)
    for t in {t.slot for t in tasks}:
        lot.slot_by_label(t)  # unknown labels -> UserError
    results = run_closed_loop(args.checkpoint, tasks, cfg, workers=workers, progress=not args.no_progress)
    summaries = summarize_by_set(results)
    name = args.name or next((r["policy"] for r in results if r.get("policy")), args.checkpoint)
    if args.report:
        update_report(args.report, name, summaries)
    if args.json:
        print(json.dumps({"planner": name, "checkpoint": args.checkpoint, "config": config_dict(cfg),
                          "summary": summaries, "tasks": results}, indent=1, allow_nan=False, default=float))
    else:
        print(markdown_table([(name, k, v) for k, v in summaries.items()]))
        skipped = sum(bool(r.get("skipped")) for r in results)
        if skipped:
            print(f"\n{skipped} task(s) skipped: invalid spawn", file=sys.stderr)
        if args.video:
            n = sum(bool(r.get("video")) for r in results)
            print(f"\nwrote {n} replay(s) to {args.video}", file=sys.stderr)
    return 0
