"""The full-grid check: planner and driver success per target slot, and the shot histogram.

``python -m datagen.generation.grid_eval --seeds 0 1`` (or ``parksim expert-grid``) runs every
valid task of the spawn grid (the lot's target slots, 16 in the default lot, x 33 spawn cells per
seed; ``--lot`` picks the layout, parked its own way: head-in in angled lots; ``--visual`` the look,
whose clutter (``varied``) the expert must drive around; invalid spawns are counted and skipped), plans it with the default expert planner (solve time, collision-free
rate) and, unless ``--planner-only``, drives it with one of the eight drivers (assigned round
robin over the grid) and prints:

* per slot: valid tasks, planner successes (and how many of those were verified collision-free),
  driven successes and the other outcomes;
* the histogram of driven shot counts (1- to 4-shot, and more);
* planner solve-time median / p95 / max on one core, and the mean wall time of one episode.

``--out records.json`` also writes every per-task record.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import time
from collections import Counter
from dataclasses import dataclass

from parksim.cli_args import (
    add_int_list_arg,
    add_lot_arg,
    add_quiet_arg,
    add_seeds_arg,
    add_visual_arg,
    add_workers_arg,
    resolve_workers,
)

DRIVER_ORDER_SALT = 7


def driver_name_for(slot: int, spawn: int, seed: int) -> str:
    """Round-robin driver of a grid task (balanced over each slot's spawns and over seeds)."""
    from datagen.driving.drivers import PROFILES
    from parksim.config import SpawnConfig

    names = list(PROFILES)
    return names[(slot * SpawnConfig().n_cells + spawn + seed * DRIVER_ORDER_SALT) % len(names)]


def _slot_job(args) -> list[dict]:
    slot, seed, spawns, drive, lot, visual = args
    from datagen.driving.episode import run_episode
    from datagen.planning.hybrid_astar import plan, warm_up
    from datagen.planning.scenario import Scenario
    from parksim.tasks import scenario_dict, task_scene

    warm_up()
    out = []
    for sp in spawns:
        scene = task_scene(str(slot), sp, seed, lot, visual=visual)
        rec = {"slot": slot, "spawn": sp, "seed": seed, "valid": scene.spawn_issue is None}
        if lot is not None:
            rec["lot"] = lot
        if visual != "plain":
            rec.update(visual=visual, clutter=len(scene.clutter))
        if scene.spawn_issue:
            rec["issue"] = scene.spawn_issue
            out.append(rec)
            continue
        res = plan(Scenario.from_dict(scenario_dict(scene)))
        rec.update(plan_success=res.success, collision_free=res.collision_free, solve_time_s=res.solve_time_s,
                   plan_shots=res.path.n_shots if res.path is not None else 0, plan_reason=res.reason)
        if drive:
            name = driver_name_for(slot, sp, seed)
            ep = run_episode(scene, name, seed)
            rec.update(driver=name, outcome=ep.outcome, reason=ep.reason, shots=ep.n_shots, replans=len(ep.plans) - 1,
                       episode_wall_s=ep.wall_time_s, episode_sim_s=ep.duration, pos_err=ep.final_pos_err,
                       yaw_err_deg=math.degrees(ep.final_yaw_err), min_clearance=float(ep.clearance.min()))
        out.append(rec)
    return out


@dataclass(frozen=True)
class GridReport:
    """Every per-task record plus the formatted table."""

    records: tuple[dict, ...]

    def table(self) -> str:
        import numpy as np

        recs = self.records
        by_lot = len({r.get("lot") for r in recs}) > 1  # several lots: one row per lot, else per slot
        key = (lambda r: r.get("lot") or "town04_opt") if by_lot else (lambda r: r["slot"])
        w = max([4] + [len(str(key(r))) for r in recs])
        lines = [f"{'lot' if by_lot else 'slot':>{w}}  valid  planned  coll-free  driven-ok  collision  timeout  "
                 "planner-fail"]
        tot = Counter()
        for group in sorted({key(r) for r in recs}, key=_natural):
            rs = [r for r in recs if key(r) == group]
            c = Counter()
            for r in rs:
                c["valid"] += r["valid"]
                if not r["valid"]:
                    continue
                c["planned"] += r["plan_success"]
                c["cf"] += r["plan_success"] and r["collision_free"]
                if "outcome" in r:
                    c[r["outcome"]] += 1
            tot.update(c)
            lines.append(f"{group:>{w}}  {c['valid']:>5}  {c['planned']:>7}  {c['cf']:>9}  {c['success']:>9}  "
                         f"{c['collision']:>9}  {c['timeout']:>7}  {c['planner_failure']:>12}")
        n = max(1, tot["valid"])
        lines.append(f"{'all':>{w}}  {tot['valid']:>5}  {tot['planned']:>7}  {tot['cf']:>9}  {tot['success']:>9}  "
                     f"{tot['collision']:>9}  {tot['timeout']:>7}  {tot['planner_failure']:>12}")
        invalid = sum(not r["valid"] for r in recs)
        lines.append(f"tasks {len(recs)}, invalid spawns skipped {invalid}; planner collision-free "
                     f"{100 * tot['cf'] / n:.2f} %" + (f", drivers parked {100 * tot['success'] / n:.2f} %"
                                                         if any("outcome" in r for r in recs) else ""))
        valid = [r for r in recs if r["valid"]]
        t = np.array([r["solve_time_s"] for r in valid])
        if len(t):
            lines.append(f"planner solve time (one core): median {1e3 * np.median(t):.1f} ms, "
                         f"p95 {1e3 * np.percentile(t, 95):.1f} ms, max {1e3 * t.max():.1f} ms")
        ps = Counter(r["plan_shots"] for r in valid if r["plan_success"])
        lines.append("default-planner shots: " + _hist(ps))
        driven = [r for r in valid if r.get("outcome") == "success"]
        if driven:
            lines.append("driven shots (successful episodes): " + _hist(Counter(r["shots"] for r in driven)))
            by = Counter(r["driver"] for r in driven)
            lines.append("per driver parked: " + ", ".join(
                f"{d} {by[d]}/{sum(1 for r in valid if r.get('driver') == d)}" for d in sorted(by)))
            w = np.array([r["episode_wall_s"] for r in valid if "episode_wall_s" in r])
            s = np.array([r["episode_sim_s"] for r in driven])
            lines.append(f"episode: mean wall time {w.mean():.2f} s, mean driven time {s.mean():.1f} s sim")
        bad = [r for r in valid if r.get("outcome", "success") != "success" or not r["plan_success"]]
        for r in bad[:20]:
            lines.append(f"  failed: {('lot ' + r['lot'] + ' ') if 'lot' in r else ''}slot {r['slot']} spawn {r['spawn']} seed {r['seed']} "
                         f"plan={r['plan_success']} {r.get('plan_reason', '')} {r.get('driver', '')} "
                         f"{r.get('outcome', '')} {r.get('reason', '')}")
        return "\n".join(lines)


def _natural(v) -> tuple:
    """Sort key: ``random:10`` after ``random:9``, slot numbers as numbers."""
    import re

    return tuple((0, int(t), "") if t.isdigit() else (1, 0, t) for t in re.split(r"(\d+)", str(v)) if t)


def _hist(c: Counter) -> str:
    n = max(1, sum(c.values()))
    return ", ".join(f"{k}-shot {v} ({100 * v / n:.1f} %)" for k, v in sorted(c.items()))


def evaluate_grid(slots=None, seeds=(0,), spawns=None, drive: bool = True, workers: int = 1,
                  progress: bool = False, lot: str | None | tuple[str, ...] = None, visual: str = "plain") -> GridReport:
    """Run the grid (see the module docstring) in the lot named by ``lot`` (a ``--lot`` name; None: the
    default lot; a tuple of names: each of them in turn) under the look ``visual`` (a ``--visual`` name);
    ``slots``/``spawns`` default to every target slot of each lot and every spawn cell; ``workers > 1``
    uses that many processes."""
    from parksim.config import SpawnConfig

    lots = lot if isinstance(lot, tuple) else (lot,)
    spawns = range(SpawnConfig().n_cells) if spawns is None else spawns
    jobs = [(int(s), int(seed), list(spawns), drive, name, visual) for name in lots for seed in seeds
            for s in (range(lot_targets(name)) if slots is None else slots)]
    recs: list[dict] = []
    if workers <= 1:
        for j in jobs:
            recs.extend(_slot_job(j))
            if progress:
                print(f"  slot {j[0]} seed {j[1]} done", flush=True)
    else:
        import multiprocessing as mp
        from concurrent.futures import ProcessPoolExecutor

        with ProcessPoolExecutor(workers, mp_context=mp.get_context("forkserver")) as ex:
            for out in ex.map(_slot_job, jobs):
                recs.extend(out)
                if progress:
                    print(f"  slot {out[0]['slot']} seed {out[0]['seed']} done", flush=True)
    return GridReport(tuple(recs))


def grid_lots(args) -> str | None | tuple[str, ...]:
    """``--lot`` (a name or None) or ``--lots`` (a tuple of names); both is a UserError."""
    from parksim.errors import UserError
    from parksim.layouts import lot_specs

    if args.lots is None:
        return args.lot
    if args.lot is not None:
        raise UserError("--lot and --lots both name the layouts: give one of them")
    return tuple(dict.fromkeys(lot_specs(args.lots)))


def lot_targets(lot: str | None) -> int:
    """How many target slots the lot named by ``lot`` has (16 in the default lot)."""
    from parksim.layouts import lot_config
    from parksim.lot import build_lot

    return len(build_lot(lot_config(lot)).target_slots)


def _add_args(p: argparse.ArgumentParser) -> None:
    add_lot_arg(p)
    p.add_argument("--lots", metavar="LIST|random:A-B",
                   help="the grid of several lots, one after the other: a comma list of --lot names, random:A-B "
                        "standing for random:A .. random:B (the table then has a row per lot)")
    add_seeds_arg(p, default=[0, 1])
    add_int_list_arg(p, "--slots", default=None, help="target slots (default: all of the lot's, 0-15 in the "
                                                      "default lot)")
    add_int_list_arg(p, "--spawns", default=None, help="spawn cells (default: all 33, 0-32)")
    p.add_argument("--planner-only", action="store_true", help="plan only, do not drive")
    add_visual_arg(p)
    add_workers_arg(p)
    p.add_argument("--out", metavar="FILE.json", help="write every per-task record to this JSON file")
    add_quiet_arg(p)


def handle(args) -> int:
    from parksim.errors import UserError

    lot = grid_lots(args)
    for name in lot if isinstance(lot, tuple) else (lot,):
        n_targets = lot_targets(name)
        if args.slots is not None and any(not 0 <= s < n_targets for s in args.slots):
            raise UserError(f"--slots must lie in 0-{n_targets - 1} (the target slots of lot {name or 'town04_opt'})")
    if args.spawns is not None and max(args.spawns) >= 33:
        raise UserError("--spawns: the spawn grid has cells 0-32")
    workers = resolve_workers(args.workers)
    if workers < 1 or workers > (os.cpu_count() or 1) * 2:
        raise UserError("--workers must be between 1 and twice the CPU count")
    t0 = time.perf_counter()
    rep = evaluate_grid(args.slots, args.seeds, args.spawns, drive=not args.planner_only, workers=workers,
                        progress=not args.quiet, lot=lot, visual=args.visual)
    if lot is not None:
        print(f"lot {lot}" if isinstance(lot, str) else f"{len(lot)} lots: {args.lots}")
    if args.visual != "plain":
        n = [r["clutter"] for r in rep.records]
        print(f"look {args.visual}: {min(n)}-{max(n)} clutter objects per task, mean {sum(n) / len(n):.1f}")
    print(rep.table())
    print(f"total wall time {time.perf_counter() - t0:.0f} s")
    if args.out:
        with open(args.out, "w") as f:
            json.dump(list(rep.records), f, indent=0)
    return 0


def register(subparsers) -> None:
    """``parksim expert-grid`` (entry point ``expert-grid = "datagen.generation.grid_eval:register"``)."""
    p = subparsers.add_parser("expert-grid", help="plan and drive the whole spawn grid; print success and shot tables")
    _add_args(p)
    p.set_defaults(func=handle)


if __name__ == "__main__":
    ap = argparse.ArgumentParser(prog="python -m datagen.generation.grid_eval", description=__doc__.splitlines()[0])
    _add_args(ap)
    raise SystemExit(handle(ap.parse_args()))
