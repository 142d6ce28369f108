"""``parksim plan``: solve a ``parksim.scenario/1`` file with the Hybrid A* expert.

Entry point (``pyproject.toml``, group ``parksim.commands``)::

    plan = "datagen.planning.cli:register"

``parksim plan --scenario scenario.json --json`` (or, without a scenario file, one task of the spawn grid:
``parksim plan --lot L --slot K [--spawn J] [--seed S]``) prints one JSON object
``{"success", "solve_time_s", "length_m", "gear_switches", "collision_free", "path": [[x, y, yaw,
direction], ...], "reason", "expansions"}`` (path rows at most 0.1 m apart, the last one exactly at
the goal). ``--png out.png`` draws the path over the lot.

Exit status (the project's contract, see the README): 0 solved; 1 a valid scenario without a
solution (``success: false`` with ``--json``, else the line ``parksim: no path: <reason> ...``);
2 bad input (a missing, binary or malformed file, non-finite numbers, an unwritable ``--png``),
one line ``parksim: error: ...``.
"""

from __future__ import annotations

import argparse
import json
import math
from typing import TYPE_CHECKING

from parksim.cli_args import add_task_args
from parksim.errors import UserError, check_out_file, writing

PNG_FORMATS = (".png", ".jpg", ".jpeg", ".pdf", ".svg")

if TYPE_CHECKING:  # imported by the handler: building the parser stays cheap
    from datagen.planning.hybrid_astar import PlanResult
    from datagen.planning.scenario import Scenario

# the names of ``PlannerConfig.PRESETS``, for the help text only (tests/test_cli.py checks them)
PRESET_NAMES = ("default", "fine")


def register(subparsers) -> None:
    """Add the ``plan`` sub-command to ``parksim``'s parser."""
    p = subparsers.add_parser("plan", help="plan a collision-free multi-shot path for a scenario JSON (Hybrid A*)")
    p.add_argument("--scenario", help="parksim.scenario/1 JSON (from `parksim task --export`; it carries its lot); "
                                      "without it, --slot (with --lot, --spawn, --seed) names the task")
    add_task_args(p, slot_required=False)
    p.add_argument("--json", action="store_true", help="print the result as one JSON object")
    p.add_argument("--png", help="draw the path over the lot into this PNG")
    p.add_argument("--timeout", type=float, default=30.0,
                   help="wall-clock safety net in seconds: a solve past it fails (default 30; the search is "
                        "bounded by expansions)")
    p.add_argument("--preset", default="default", help=f"planner preset: {', '.join(PRESET_NAMES)} (default: default)")
    p.set_defaults(func=handle)


def handle(args: argparse.Namespace) -> int:
    """Run the command; returns the exit code (0 solved, 1 no path; bad input raises UserError: 2)."""
    from datagen.planning.hybrid_astar import PlannerConfig, plan, warm_up

    if not (args.timeout > 0 and math.isfinite(args.timeout)):
        raise UserError(f"--timeout must be a positive number of seconds, got {args.timeout}")
    scn = _scenario(args)
    if args.png:
        check_out_file(args.png, "--png", PNG_FORMATS)
    warm_up()  # JIT loading is not part of the solve time
    res = plan(scn, PlannerConfig.preset(args.preset), timeout_s=args.timeout)
    if args.png:
        with writing(args.png, "--png"):
            draw_plan(scn, res, args.png)
    if args.json:
        print(json.dumps(res.to_json()))
    else:
        if res.success:
            print(f"solved in {res.solve_time_s * 1e3:.1f} ms: {res.length_m:.2f} m, {res.path.n_shots} shots "
                  f"({res.gear_switches} gear switches), collision-free: {res.collision_free}")
        else:
            print(f"parksim: no path: {res.reason} ({res.solve_time_s:.2f} s, {res.expansions} expansions)")
        if args.png:
            print(f"wrote {args.png}")
    return 0 if res.success else 1


def _scenario(args: argparse.Namespace) -> Scenario:
    """The planning problem: ``--scenario`` FILE, or the task ``--lot/--slot/--spawn/--seed/--head-in`` names."""
    from datagen.planning.scenario import Scenario

    if args.scenario is not None:
        given = [f for f, v in (("--lot", args.lot), ("--slot", args.slot), ("--head-in/--reverse-in", args.head_in))
                 if v is not None]
        if given:
            raise UserError(f"{given[0]} names a task: give it or --scenario (which carries its own lot), not both")
        return Scenario.load(args.scenario)
    if args.slot is None:
        raise UserError("give --scenario FILE or --slot K (with --lot NAME|random:SEED, --spawn, --seed)")
    from parksim.tasks import require_valid, scenario_dict, task_scene

    scene = require_valid(task_scene(args.slot, args.spawn, args.seed, args.lot, args.head_in))
    return Scenario.from_dict(scenario_dict(scene))


def draw_plan(scn: Scenario, res: PlanResult, out: str) -> None:
    """Top-down PNG: obstacles, start (green) and goal (red) footprints, the path coloured by
    direction (blue forward, orange reverse), footprints every ~1 m and the cusps."""
    import matplotlib
    import numpy as np

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Polygon

    from parksim.footprint import footprint_corners
    from parksim.geometry import box_corners

    v = scn.vehicle
    kind_color = {"car": "#8a8f99", "curb": "#9e9e96", "wall": "#5a5a5a", "pillar": "#404040", "clutter": "#e0701a"}

    def fp(pose):
        x, y, t = pose[:3]
        return footprint_corners(float(x), float(y), float(t), v.length, v.width, v.center_offset)

    fig, ax = plt.subplots(figsize=(11, 7), dpi=120)
    b = scn.bounds
    ax.add_patch(Polygon([(b[0], b[1]), (b[2], b[1]), (b[2], b[3]), (b[0], b[3])], fc="#d7d7d3", ec="k", zorder=0))
    for o in scn.raw_obstacles:
        ax.add_patch(Polygon(box_corners(o["x"], o["y"], o["yaw"], o["length"], o["width"]),
                             fc=kind_color.get(o.get("kind"), "#777"), ec="k", lw=0.4, zorder=1))
    if scn.lot is not None:  # the painted lines of the scenario's lot
        from parksim.lot import build_lot

        for seg in build_lot(scn.lot).line_segments:
            ax.plot(seg[:, 0], seg[:, 1], color="w", lw=0.8, zorder=0.5)
    ax.add_patch(Polygon(fp(scn.start), fc="#2ca02c", ec="k", alpha=0.6, zorder=3, label="start"))
    ax.add_patch(Polygon(fp(scn.goal), fc="none", ec="#d62728", lw=1.5, zorder=4, label="goal"))
    pts = [scn.start[:2], scn.goal[:2]]
    if res.path is not None:
        rows = res.path.rows()
        pts.append(rows[:, :2])
        for a, bb, d in res.path.segments():
            col = "#1f77b4" if d > 0 else "#ff7f0e"
            ax.plot(rows[a:bb + 1, 0], rows[a:bb + 1, 1], color=col, lw=1.6, zorder=5)
        for i in range(0, len(rows), 10):
            ax.add_patch(Polygon(fp(rows[i]), fc="none", ec="#1f77b4" if rows[i, 3] > 0 else "#ff7f0e",
                                 lw=0.4, alpha=0.6, zorder=4))
        c = res.path.cusps
        ax.scatter(rows[c, 0], rows[c, 1], c="k", s=18, zorder=6, label="gear switch")
        title = (f"{res.path.n_shots}-shot, {res.length_m:.1f} m, {res.solve_time_s * 1e3:.1f} ms, "
                 f"collision-free: {res.collision_free}")
    else:
        title = f"no path: {res.reason}"
    if scn.lot is not None:
        title = f"lot {scn.lot.name} ({scn.lot.kind}): {title}"
    allp = np.vstack(pts)
    lo, hi = allp.min(0) - 8, allp.max(0) + 8
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_aspect("equal")
    ax.set_title(title)
    ax.legend(loc="upper right", fontsize=7)
    fig.tight_layout()
    fig.savefig(out)
    plt.close(fig)
