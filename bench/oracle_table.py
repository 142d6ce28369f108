"""The oracle's perturbation table: how good must a planner's output be for the loop to park?

    PYTHONPATH=. python bench/oracle_table.py [--slots 0,5,10,15,H0,H5,H10,H15] [--spawns 16] [--seeds 100]
                                              [--path-fit polyline] [--out table.md] [--json results.json]

Runs ``--checkpoint oracle`` (the expert's future in the model's output format, through the unmodified
loop; :mod:`model.closed_loop.oracle`) unperturbed and with each perturbation alone -- a sideways
offset of the whole path (0.15 / 0.3 / 0.5 m), independent noise per waypoint redrawn every tick
(0.1 / 0.2 / 0.5 m), a shortened horizon (10 / 5 waypoints) -- plus the combined
``offset=0.15,noise=0.1``, on the same tasks (slots x spawns x seeds), in this process on
one thread, without the expert's comparison run. Prints a markdown table: per row the target success,
collision and timeout rates (timeout: every end by the time limit or standing still that is not a
success, i.e. timeout + target_fail + non_target_success), other ends (outbound, planner_failure),
the mean gear shifts of the parked tasks and the wall time. Everything is a function of the tasks'
seeds: the table is the same on any machine.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

ROWS = ("oracle", "oracle:offset=0.15", "oracle:offset=0.3", "oracle:offset=0.5",
        "oracle:noise=0.1", "oracle:noise=0.2", "oracle:noise=0.5",
        "oracle:horizon=10", "oracle:horizon=5", "oracle:offset=0.15,noise=0.1", "oracle:memoryless=1")
TIMEOUTS = ("timeout", "target_fail", "non_target_success")


def _commit() -> str:
    try:
        return subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True,
                              cwd=Path(__file__).resolve().parent, check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def row_stats(results: list[dict]) -> dict:
    """Rates [0, 1] of one row's task results (skipped spawns left out)."""
    rs = [r for r in results if not r.get("skipped")]
    n = max(1, len(rs))
    out = [r["outcome"] for r in rs]
    parked = [r for r in rs if r["outcome"] == "success"]
    return dict(n=len(rs), success=out.count("success") / n, collision=out.count("collision") / n,
                timeout=sum(o in TIMEOUTS for o in out) / n,
                other=sum(o not in TIMEOUTS + ("success", "collision") for o in out) / n,
                shifts=(sum(r["gear_shifts"] for r in parked) / len(parked)) if parked else None,
                failed=[f"{r['slot']}/{r['spawn']}:{r['outcome']}" for r in rs if r["outcome"] != "success"])


def markdown(stats: dict[str, dict], walls: dict[str, float]) -> str:
    lines = ["| oracle spec | tasks | target success | collision | timeout | other | gear shifts (parked) | not parked |",
             "|---|---|---|---|---|---|---|---|"]
    for name, s in stats.items():
        sh = f"{s['shifts']:.1f}" if s["shifts"] is not None else "-"
        lines.append(f"| `{name}` | {s['n']} | {100 * s['success']:.0f} % | {100 * s['collision']:.0f} % | "
                     f"{100 * s['timeout']:.0f} % | {100 * s['other']:.0f} % | {sh} | {', '.join(s['failed']) or '-'} |")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--slots", default="0,5,10,15,H0,H5,H10,H15")
    ap.add_argument("--spawns", default="16")
    ap.add_argument("--seeds", default="100")
    ap.add_argument("--follower", default="default", help="the follower preset (default: default)")
    ap.add_argument("--rows", default=";".join(ROWS),
                    help="';'-separated oracle specs (default: the unperturbed oracle, each perturbation alone, "
                         "the combined one and memoryless=1)")
    ap.add_argument("--out", help="also write the markdown here")
    ap.add_argument("--json", help="write every task's result here")
    a = ap.parse_args(argv)

    import torch

    from model.closed_loop.follower_config import FollowerConfig
    from model.closed_loop.runner import ClosedLoopConfig, run_closed_loop, tasks_for

    torch.set_num_threads(1)
    cfg = ClosedLoopConfig(follower=FollowerConfig.preset(a.follower), compare_expert=False)
    tasks = tasks_for(a.slots.split(","), [int(v) for v in a.spawns.split(",")], [int(v) for v in a.seeds.split(",")])
    stats, walls, every = {}, {}, {}
    for spec in a.rows.split(";"):
        t0 = time.perf_counter()
        res = run_closed_loop(spec, tasks, cfg, workers=1, progress=False)
        walls[spec] = time.perf_counter() - t0
        stats[spec], every[spec] = row_stats(res), res
        print(f"{spec}: {100 * stats[spec]['success']:.0f} % parked ({walls[spec]:.0f} s)", file=sys.stderr, flush=True)
    head = (f"Tasks: slots {a.slots} x spawns {a.spawns} x seeds {a.seeds}; follower `{cfg.follower.name}`; "
            f"commit {_commit()}.\n\n")
    md = head + markdown(stats, walls)
    print(md)
    if a.out:
        Path(a.out).write_text(md + "\n")
    if a.json:
        Path(a.json).write_text(json.dumps(every, indent=1, default=str))
    return 0


if __name__ == "__main__":
    sys.exit(main())
