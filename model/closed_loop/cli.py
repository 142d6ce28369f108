"""``parksim closed-loop``: a trained planner (or the expert) parks the car inside the simulator.

Contributed to the ``parksim`` command line through the ``parksim.commands`` entry point
``closed-loop = "model.closed_loop.cli:register"``.
"""

from __future__ import annotations

import argparse
import json
import sys

from parksim.cli_args import (
    add_device_arg,
    add_int_list_arg,
    add_lot_arg,
    add_quiet_arg,
    add_seeds_arg,
    add_visual_arg,
    add_workers_arg,
    parse_int_list,
    resolve_workers,
)
from parksim.errors import UserError, check_out_dir

SLOT_SET_NAMES = ("train", "heldout", "all")


class SlotsAction(argparse.Action):
    """``--slots``: one of :data:`SLOT_SET_NAMES`, or slot labels as a list and/or comma lists, numeric
    slots also as ranges (``0-3 H12``, ``15,H12``) -> the set name or a list of labels."""

    def __call__(self, parser, namespace, values, option_string=None):
        parts = [p.strip() for tok in values for p in str(tok).split(",") if p.strip()]
        if len(parts) == 1 and parts[0] in SLOT_SET_NAMES:
            setattr(namespace, self.dest, parts[0])
            return
        labels: list[str] = []
        for part in parts:
            if part in SLOT_SET_NAMES:
                raise argparse.ArgumentError(self, f"{part!r} is a slot set: give it alone")
            if part[:1].isdigit():
                try:
                    labels += [str(i) for i in parse_int_list(part)]
                except ValueError as e:
                    raise argparse.ArgumentError(self, str(e)) from None
            else:
                labels.append(part)
        if not labels:
            raise argparse.ArgumentError(self, "no slot given")
        setattr(namespace, self.dest, list(dict.fromkeys(labels)))


def register(subparsers) -> None:
    """Add the ``closed-loop`` sub-command to the ``parksim`` parser."""
    p = subparsers.add_parser(
        "closed-loop",
        help="drive a trained planner (or the expert) in the simulator and report E2E Parking's closed-loop metrics",
        description="For each task, at 5 Hz: render the four cameras, run the planner through the training input "
        "builder, hand its plan to the follower (--follower: plan rules, the path, segment rules, the depth-camera "
        "guard, the tracker at the physics rate); "
        "end on success (stopped, < 0.25 m, < 2.5 deg), collision, leaving the area, or the time limit. Reports "
        "target success / fail, non-target success, collision, outbound and timeout rates, position and "
        "orientation error, parking and inference time, and gear shifts against the expert on the same tasks. "
        'A speed setting left out of the options below, "--batch N": ' + BATCH_HELP + ".",
    )
    p.add_argument("--checkpoint", required=True,
                   help="a checkpoint written by `parksim train` or a shipped planner's name (`sunnyparking-cpu`), `expert` for the datagen expert (reference row), "
                        "or `oracle`: a perfect planner -- the expert's own future from the current state in the "
                        "model's output format (30 waypoints at 5 Hz, motion states, valid mask), followed through "
                        "the same controller as a model; no cameras are rendered. Perturbations: "
                        "`oracle:offset=D` (every waypoint D m sideways, + left, in base_link), `oracle:noise=S` "
                        "(independent N(0, S) m on x and y of every waypoint, redrawn each tick from the task's "
                        "seed), `oracle:horizon=K` (only the first K waypoints valid), `oracle:memoryless=1` (a new "
                        "expert episode from the car's state at every tick -- DAgger's label of that state -- "
                        "instead of one kept while the car stays on it), combinable: "
                        "`oracle:offset=0.15,noise=0.1`")
    p.add_argument("--slots", nargs="+", action=SlotsAction, default="train", metavar="SLOTS",
                   help="train (the lot's target slots: 0-15 in the default lot), heldout (its held-out slots: "
                        "H0-H15), all, or slot labels and ranges, e.g. 15 H12, 0-3 or 15,H12 (default: train)")
    add_lot_arg(p)
    add_visual_arg(p)
    add_int_list_arg(p, "--spawns", default=list(range(33)), help="spawn cells (default: all 33, 0-32)")
    add_seeds_arg(p, default=[100], note=": a seed `parksim generate` does not use for datasets below 52,800 raw "
                                         "tasks")
    add_workers_arg(p, "rollout worker processes", ray="--video must then be storage every node sees; the "
                                                       "checkpoint travels through Ray's object store")
    add_follower_args(p)
    add_loop_args(p, list_batch=False)
    p.add_argument("--json", action="store_true", help="print JSON (summary per slot set and every task's result)")
    p.add_argument("--video", metavar="DIR", help="write an mp4 replay of every failed task here")
    add_quiet_arg(p)
    p.set_defaults(func=handler)


BATCH_HELP = ("a trained planner's tasks one process drives at once, in lockstep, with one batched planner call per "
              "policy tick (default 16; 1: one task at a time). The results do not depend on it. The expert and the "
              "oracle drive one task at a time")


def add_loop_args(p: argparse.ArgumentParser, list_batch: bool = True) -> None:
    """``--no-expert``, ``--batch N`` and ``--device`` (shared by ``closed-loop`` and ``benchmark``). With
    ``list_batch`` False ``--batch`` is accepted but left out of the option list (a speed setting whose
    results do not depend on it; the command's description names it)."""
    p.add_argument("--no-expert", action="store_true", help="do not drive the expert on each task for the "
                                                            "gear-shift comparison")
    p.add_argument("--batch", type=int, default=16, metavar="N", help=BATCH_HELP if list_batch else argparse.SUPPRESS)
    add_device_arg(p)


def _runtime(checkpoint: str, cfg) -> str | None:
    """What ran the planner's forward pass (:func:`model.predict.runtime_name`); None for the expert and the
    oracle, which have none."""
    from model.closed_loop.runner import EXPERT, is_oracle
    from model.predict import runtime_name

    return None if checkpoint == EXPERT or is_oracle(checkpoint) else runtime_name(cfg.device)


def _device(args: argparse.Namespace) -> str:
    """The planner's torch device (``--device auto`` resolved); the expert needs none."""
    from model.closed_loop.runner import EXPERT

    if args.checkpoint == EXPERT:
        return "cpu"
    if args.ray and args.device == "auto":
        return "cpu"  # Ray tasks ask for a CPU; the submitting machine's GPU says nothing about the workers'
    from model.predict import resolve_device

    return str(resolve_device(args.device))


def handler(args: argparse.Namespace) -> int:
    from model.closed_loop.metrics import markdown_table, summarize_by_set
    from model.closed_loop.runner import EXPERT, ClosedLoopConfig, config_dict, run_closed_loop, tasks_for

    slots, spawns, seeds = args.slots, args.spawns, args.seeds
    workers = resolve_workers(args.workers)
    if workers < 1:
        raise UserError("--workers must be at least 1")
    if args.video:
        check_out_dir(args.video, "--video")
    cfg = ClosedLoopConfig(follower=resolve_follower(args), compare_expert=not args.no_expert and args.checkpoint != EXPERT,
                           video_dir=args.video, device=_device(args), batch=args.batch, lot=args.lot,
                           visual=args.visual)
    tasks = tasks_for(slots, spawns, seeds, args.lot)
    from parksim.config import SimConfig

    n_cells = SimConfig.preset(cfg.sim_preset).spawn.n_cells
    if max(spawns) >= n_cells:
        raise UserError(f"--spawns: the spawn grid has cells 0-{n_cells - 1}")
    from parksim.lot import build_lot

    lot = build_lot(cfg.sim.lot)
    for t in {t.slot for t in tasks}:
        lot.slot_by_label(t)  # unknown labels -> UserError
    try:
        results = run_closed_loop(args.checkpoint, tasks, cfg, workers=workers, progress=not args.quiet,
                                  ray=args.ray)
    finally:
        if args.ray:
            from datagen.generation.ray_backend import shutdown

            shutdown()
    summaries = summarize_by_set(results)
    name = next((r["policy"] for r in results if r.get("policy")), args.checkpoint)
    if args.json:
        print(json.dumps({"planner": name, "checkpoint": args.checkpoint, "runtime": _runtime(args.checkpoint, cfg),
                          "config": config_dict(cfg), "summary": summaries, "tasks": results}, indent=1,
                         allow_nan=False, default=float))
    else:
        print(markdown_table([(name, k, v) for k, v in summaries.items()]))
        print(f"\nfollower: {cfg.follower.describe()}", file=sys.stderr)
        skipped = sum(bool(r.get("skipped")) for r in results)
        if skipped:
            print(f"\n{skipped} task(s) skipped: invalid spawn", file=sys.stderr)
        if args.video:
            n = sum(bool(r.get("video")) for r in results)
            print(f"\nwrote {n} replay(s) to {args.video}", file=sys.stderr)
    return 0


FOLLOWER_PRESETS = ("default", "basic", "expert", "dagger")  # model.closed_loop.follower_config.PRESETS (kept light)


def add_follower_args(p: argparse.ArgumentParser, default: str = "default") -> None:
    """``--follower NAME|FILE`` and ``--follower-set KEY=VALUE ...`` (shared by ``closed-loop`` and ``dagger``;
    resolved by :func:`resolve_follower`)."""
    what = {"default": "every layer on", "dagger": "every rule off, the path and the tracker alone"}[default]
    p.add_argument("--follower", default=default, metavar="NAME|FILE",
                   help=f"the follower between the planner and the car: a preset ({', '.join(FOLLOWER_PRESETS)}; "
                        f"{default} unless given: {what}; basic: the planner -> path -> tracker alone) or a .json / "
                        ".toml file of settings (docs/model.md, section The follower)")
    p.add_argument("--follower-set", nargs="+", default=[], metavar="KEY=VALUE",
                   help="follower overrides, applied in order: a layer on / off (guard=off, goal_rest, unstick, "
                        "goal_hold, retrace), one setting (guard.margin=0.15, tracker.profile=precise, "
                        "path.reach_tol=0.05) or policy_hz=2.5 (planner calls per simulated second)")


def resolve_follower(args: argparse.Namespace):
    """The :class:`~model.closed_loop.follower_config.FollowerConfig` the command line asks for."""
    from model.closed_loop.follower_config import FollowerConfig

    return FollowerConfig.resolve(args.follower, args.follower_set)
