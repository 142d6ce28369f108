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
    add_quiet_arg,
    add_ray_arg,
    add_seeds_arg,
    add_workers_arg,
    parse_int_list,
    resolve_workers,
)
from parksim.errors import UserError, check_out_dir, check_out_file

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
        "builder, follow its first direction segment with the expert's tracking controller at the physics rate; "
        "end on success (stopped, < 0.25 m, < 2.5 deg), collision, leaving the area, or the time limit. Reports "
        "target success / fail, non-target success, collision, outbound and timeout rates, position and "
        "orientation error, parking and inference time, and gear shifts against the expert on the same tasks.",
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
                   help="train (target slots 0-15), heldout (H0-H15), all, or slot labels and ranges, e.g. "
                        "15 H12, 0-3 or 15,H12 (default: train)")
    add_int_list_arg(p, "--spawns", default=list(range(33)), help="spawn cells (default: all 33, 0-32)")
    add_seeds_arg(p, default=[100], note=": a seed `parksim generate` does not use for datasets below 52,800 raw "
                                         "tasks")
    add_workers_arg(p, "rollout worker processes (not used with --ray)")
    add_ray_arg(p, "--video must then be storage every node sees; the checkpoint travels through Ray's object "
                   "store")
    p.add_argument("--max-time", type=float, default=60.0, help="time limit per task, simulated s (default 60)")
    p.add_argument("--policy-hz", type=float, default=5.0, metavar="HZ",
                   help="planner calls per simulated second (default 5, the rate the planners' episodes were "
                        "recorded at); the follower keeps following a plan until the next call; must divide the "
                        "50 Hz physics rate (e.g. 2.5: every 20 physics steps)")
    p.add_argument("--stop-commit", action="store_true",
                   help="follower option: a planned stop point holds until the car has stood still, so a stop "
                        "point that recedes as the car approaches it cannot keep the car rolling (off by default; "
                        "report it as its own row)")
    p.add_argument("--direction-hold", type=int, default=0, metavar="N",
                   help="follower option: the car turns to the other direction of travel only once the plan has "
                        "asked for it at N consecutive policy ticks, following the newest plan that went the held "
                        "way until then -- a planner switching between two modes tick by tick cannot rock the car "
                        "(default 0 = off; report it as its own row)")
    p.add_argument("--rest-average", type=int, default=0, metavar="N",
                   help="follower option: the plan's final rest is the mean of the rests planned in the same place "
                        "(within 0.5 m and 15 deg) at the last N policy ticks, and its last run is bent to end there "
                        "-- a planner whose end pose jitters from tick to tick parks at the mean, not at its last "
                        "guess (default 0 = off; report it as its own row)")
    p.add_argument("--goal-rest", type=float, default=0.5, metavar="M",
                   help="the follower moves a planned rest within M metres (and 10 deg) of the goal onto the goal "
                        "the planner was given, its last run bent to end there -- a planner that brings the car to "
                        "the slot a few degrees askew parks (default 0.5; 0 = off, the follower of every figure "
                        "before session 23)")
    p.add_argument("--goal-hold", type=int, default=6, metavar="N",
                   help="once the car's gear has changed between D and R N times, the follower holds a plan that "
                        "runs from the car to its rest on the goal (bent there by --goal-rest) until the car is "
                        "1.5 m from its end, whatever the planner plans meanwhile -- a planner that changes its "
                        "mind in front of the slot cannot rock the car there (default 6; 0 = off, the follower of every "
                        "figure before session 25)")
    p.add_argument("--unstick", action=argparse.BooleanOptionalAction, default=True,
                   help="a standing car whose plan leaves it nothing to drive (a motion label lagging the "
                        "waypoints, which step the other way) drives the way the waypoints step (default on; --no-unstick: the "
                        "follower before session 25)")
    p.add_argument("--retrace", action=argparse.BooleanOptionalAction, default=True,
                   help="a car the guard holds both ways for 0.6 s backs out up to 1.5 m along its own trail, "
                        "then the planner plans afresh (default on; --no-retrace: the follower before session 25)")
    p.add_argument("--cusp-geometry", action=argparse.BooleanOptionalAction, default=True,
                   help="the follower also ends a direction run where its waypoints step back against it along "
                        "the planner's headings (a motion label lagging the geometry at a cusp); on by default "
                        "(--no-cusp-geometry: the follower of every figure before session 22)")
    p.add_argument("--plan-speed", action=argparse.BooleanOptionalAction, default=True,
                   help="the follower reads the plan's timing: a standstill's jittering waypoints end the plan in a "
                        "stop, and on the last run the car drives no faster than the plan moves, so it brakes where "
                        "the model predicts slowing into the goal (on by default; --no-plan-speed: the follower "
                        "before it, session 10's figures)")
    p.add_argument("--guard", action=argparse.BooleanOptionalAction, default=True,
                   help="the follower stops short of obstacles the depth cameras see in the followed path "
                        "(parking sensors / emergency braking beneath the planner; model.closed_loop.guard); on "
                        "by default (--no-guard: the follower of every figure before session 23)")
    p.add_argument("--finish", type=float, default=0.0, metavar="R",
                   help="outside help: once the car stands still within R metres of the goal outside the success "
                        "tolerance, the Hybrid A* expert finishes the task (model.closed_loop.finish; default 0 = "
                        "off; report it as its own row, never as the planner's)")
    p.add_argument("--settle-time", type=float, default=6.0,
                   help="end a task once the car has stood still this long, s (default 6)")
    p.add_argument("--driver", default="steady",
                   help="datagen driver profile of the expert: its routes and its tracking (default steady)")
    p.add_argument("--tracker", default="steady",
                   help="the follower's tracking profile for a planner's plans (the oracle's too): a follower preset "
                        "(gentle: tight tracking at 2.0 / 1.6 m/s) or a datagen driver's name, its human "
                        "imprecision off (default steady)")
    p.add_argument("--no-expert", action="store_true", help="do not drive the expert on each task for the "
                                                            "gear-shift comparison")
    p.add_argument("--batch", type=int, default=16, metavar="N",
                   help="a trained planner's tasks one process drives at once, in lockstep, with one batched "
                        "planner call per policy tick, the next task starting as one ends (default 16; 1: one "
                        "task at a time). The results do not depend on it: a batched forward pass is used only where "
                        "it gives bit for bit the one-frame pass (SunnyParking and ParkingE2E-style: always), "
                        "else the frames run one by one. The expert and the oracle drive one task at a time")
    add_device_arg(p)
    p.add_argument("--json", action="store_true", help="print JSON (summary per slot set and every task's result)")
    p.add_argument("--video", metavar="DIR", help="write an mp4 replay of every failed task here")
    p.add_argument("--report", metavar="FILE.md",
                   help="add this run's rows to a Markdown table (rows kept in FILE.md.json beside it)")
    p.add_argument("--name", help="the planner's name in the table (default: the checkpoint's variant)")
    add_quiet_arg(p)
    p.set_defaults(func=handler)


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
    from model.closed_loop.metrics import markdown_table, summarize_by_set, update_report
    from model.closed_loop.runner import EXPERT, ClosedLoopConfig, config_dict, run_closed_loop, tasks_for

    slots, spawns, seeds = args.slots, args.spawns, args.seeds
    workers = resolve_workers(args.workers)
    if workers < 1:
        raise UserError("--workers must be at least 1")
    if args.video:
        check_out_dir(args.video, "--video")
    if args.report:
        check_out_file(args.report, "--report", make_parent=True)
    from model.closed_loop.goal_rest import check_goal_hold

    check_goal_hold(args.goal_hold, "--goal-hold")
    cfg = ClosedLoopConfig(max_time=args.max_time, settle_time=args.settle_time, driver=args.driver,
                           tracker=args.tracker,
                           compare_expert=not args.no_expert and args.checkpoint != EXPERT,
                           video_dir=args.video, device=_device(args), batch=args.batch,
                           stop_commit=args.stop_commit, cusp_geometry=args.cusp_geometry,
                           guard=args.guard, finish=args.finish, plan_speed=args.plan_speed,
                           policy_hz=args.policy_hz, direction_hold=args.direction_hold,
                           rest_average=args.rest_average, goal_rest=args.goal_rest,
                           goal_hold=args.goal_hold, unstick=args.unstick, retrace=args.retrace)
    tasks = tasks_for(slots, spawns, seeds)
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
