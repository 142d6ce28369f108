"""``parksim benchmark``: a planner on a frozen task suite, alone and through its follower.

    parksim benchmark --checkpoint C [--suite dev|test|FILE] [--follower NAME] [--follower-set K=V ...]
                      [--visual NAME] [--workers W] [--batch B] [--no-expert] [--json] [--report FILE.md] [--quiet]

Runs the closed loop (:func:`model.closed_loop.runner.run_closed_loop`) on every task of the suite
(:mod:`model.benchmark.suites`) twice: through the ``basic`` follower (the planner alone: path and tracker)
and through ``--follower`` (default: ``default``). Reports, for each row, every closed-loop metric of
:func:`model.closed_loop.metrics.summarize` and the 95 % Wilson interval of every rate; the JSON (``--json``)
holds the suite's name, version and digest, each row's resolved config, summary and intervals, and every
task's result. ``--visual NAME`` draws every task's cameras under that look (:mod:`parksim.visual`; each row's
config records it). ``--report FILE.md`` writes the table. Registered through the ``parksim.commands`` entry
point ``benchmark = "model.benchmark.cli:register"``.

Tune on ``dev``; report on ``test`` and never tune on it.
"""

from __future__ import annotations

import argparse
import json
import sys

from model.closed_loop.cli import add_follower_args, add_loop_args, resolve_follower
from parksim.cli_args import add_quiet_arg, add_visual_arg, add_workers_arg, resolve_workers
from parksim.errors import UserError, check_out_file

SCHEMA = "parksim.benchmark/1"
RATES = ("target_success_rate", "target_fail_rate", "non_target_success_rate", "collision_rate", "outbound_rate",
         "timeout_rate", "planner_failure_rate", "crash_rate")


def register(subparsers) -> None:
    """Add the ``benchmark`` sub-command to the ``parksim`` parser."""
    p = subparsers.add_parser("benchmark", help="a planner on a frozen task suite: alone (basic follower) and "
                                                "through its follower, every closed-loop metric with 95 %% intervals",
                              description="Runs the closed loop on every task of a frozen suite twice: through the "
                              "basic follower (the planner alone: path and tracker) and through --follower (default: "
                              "default); reports every closed-loop metric with the 95 % Wilson interval of every "
                              "rate, the suite's name, version and digest, and each row's resolved follower. Tune "
                              "on dev; report on test, and never tune on it.")
    p.add_argument("--checkpoint", required=True, help="a checkpoint or a shipped planner's name (sunnyparking-cpu)")
    p.add_argument("--suite", default="dev", metavar="NAME|FILE",
                   help="the task suite: dev (for tuning; default), test (for reporting only) or a suite .json file")
    add_follower_args(p)
    add_visual_arg(p)
    add_workers_arg(p, "rollout worker processes", ray="the checkpoint travels through Ray's object store")
    add_loop_args(p)
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    p.add_argument("--report", metavar="FILE.md", help="write the table as Markdown here")
    add_quiet_arg(p)
    p.set_defaults(func=handler)


def rates_ci(summary: dict) -> dict:
    """The 95 % Wilson interval ``[low, high]`` of every rate of a summary (None where undefined)."""
    from model.closed_loop.metrics import wilson

    n = summary["tasks"]
    return {k: (list(wilson(round(summary[k] * n), n)) if n and summary.get(k) is not None else None) for k in RATES}


def run_benchmark(checkpoint: str, suite, follower, workers: int = 1, batch: int = 16, compare_expert: bool = True,
                  device: str = "cpu", progress: bool = False, ray: str | None = None, visual: str = "plain") -> dict:
    """The benchmark's result (the ``--json`` document) of ``checkpoint`` on ``suite`` (a
    :class:`~model.benchmark.suites.Suite`): a row for the ``basic`` follower and one for ``follower`` (a
    :class:`~model.closed_loop.follower_config.FollowerConfig`), the cameras drawn under the look ``visual``."""
    from model.closed_loop.follower_config import PRESETS
    from model.closed_loop.metrics import summarize
    from model.closed_loop.runner import ClosedLoopConfig, config_dict, run_closed_loop
    from model.predict import runtime_name
    from parksim.tasks import Task

    tasks = [Task(s, j, k) for s, j, k in suite.tasks]
    followers = {"basic": PRESETS["basic"]}
    followers.setdefault(follower.name if not follower.overrides else follower.describe(), follower)
    rows, every, name = [], {}, checkpoint
    for label, fcfg in followers.items():
        cfg = ClosedLoopConfig(follower=fcfg, compare_expert=compare_expert, device=device, batch=batch, visual=visual)
        results = run_closed_loop(checkpoint, tasks, cfg, workers=workers, progress=progress, ray=ray)
        name = next((r["policy"] for r in results if r.get("policy")), checkpoint)
        summary = summarize(results)
        rows.append({"follower": label, "config": config_dict(cfg), "summary": summary, "ci95": rates_ci(summary)})
        every[label] = results
    return {"schema": SCHEMA, "suite": {"name": suite.name, "version": suite.version, "digest": suite.digest,
                                        "tasks": len(suite.tasks), "description": suite.description},
            "checkpoint": checkpoint, "planner": name, "runtime": runtime_name(device), "rows": rows, "tasks": every}


def markdown(result: dict) -> str:
    """The result as a Markdown table (rates in % with their 95 % Wilson intervals)."""

    def rate(row: dict, k: str) -> str:
        v, ci = row["summary"].get(k), row["ci95"].get(k)
        return "-" if v is None else f"{100 * v:.1f} ({100 * ci[0]:.1f}-{100 * ci[1]:.1f})"

    def num(v, nd: int) -> str:
        return "-" if v is None else f"{v:.{nd}f}"

    s = result["suite"]
    lines = [f"`{result['planner']}` on suite `{s['name']}` v{s['version']} ({s['tasks']} tasks, digest "
             f"`{s['digest'][:12]}`): rates in % with 95 % Wilson intervals", "",
             "| follower | TSR | CR | TR | TFR | APE m | AOE deg | APT s | shifts |",
             "|---|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for row in result["rows"]:
        sm = row["summary"]
        lines.append(f"| {row['follower']} | {rate(row, 'target_success_rate')} | {rate(row, 'collision_rate')} | "
                     f"{rate(row, 'timeout_rate')} | {rate(row, 'target_fail_rate')} | "
                     f"{num(sm.get('avg_position_error_m'), 3)} | {num(sm.get('avg_orientation_error_deg'), 2)} | "
                     f"{num(sm.get('avg_parking_time_s'), 1)} | {num(sm.get('gear_shifts_mean'), 2)} |")
    return "\n".join(lines)


def handler(args: argparse.Namespace) -> int:
    from model.benchmark.suites import load_suite
    from model.closed_loop.cli import _device

    suite = load_suite(args.suite)
    follower = resolve_follower(args)
    workers = resolve_workers(args.workers)
    if workers < 1:
        raise UserError("--workers must be at least 1")
    if isinstance(args.batch, bool) or args.batch < 1:
        raise UserError(f"--batch must be at least 1, got {args.batch}")
    if args.report:
        check_out_file(args.report, "--report", make_parent=True)
    try:
        result = run_benchmark(args.checkpoint, suite, follower, workers, args.batch, not args.no_expert,
                               _device(args), progress=not args.quiet, ray=args.ray, visual=args.visual)
    finally:
        if args.ray:
            from datagen.generation.ray_backend import shutdown

            shutdown()
    table = markdown(result)
    if args.report:
        import os
        from pathlib import Path

        from parksim.errors import writing

        out = Path(args.report)
        tmp = out.with_name(out.name + ".tmp")
        with writing(out, "--report"):
            tmp.write_text(table + "\n")
            os.replace(tmp, out)
    if args.json:
        print(json.dumps(result, indent=1, allow_nan=False, default=float))
    else:
        print(table)
        print(f"\nfollower: {follower.describe()}", file=sys.stderr)
    return 0
