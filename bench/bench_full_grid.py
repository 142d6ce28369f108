"""The full closed-loop grid, timed as a user runs it (against its 30-minute goal, measured, not projected).

    python bench/bench_full_grid.py [--checkpoint sunnyparking-cpu] [--slots all] [--spawns 0-32] [--seeds 100]
                                    [--workers 2] [--batch 16] [--json OUT.json] [-- EXTRA CLOSED-LOOP FLAGS]

Runs ``parksim closed-loop --checkpoint C --slots S --spawns J --seeds SEED --workers W --batch B --no-expert
--json --quiet`` in a child process (imports, checkpoint loading, scene building and worker start-up
included: the wall time a user waits) and prints its wall time in minutes against the 30-minute goal
(the full grid: 32 slots x 33 spawns = 1,056 tasks on 2 cores), the tasks, the mean 5 Hz ticks a task and
the seconds per tick and task, the outcome rates of each slot set, and a machine yardstick (a fixed
pure-Python loop, timed before and after) with the wall time in yardsticks and scaled to a 1.0 s yardstick,
so a figure from another machine can be put on this one's scale; then the **floor**: the render and the
planner call of the same ticks, as the run timed them (:func:`floor_parts`), over the workers, and the
whole against it (the closed loop at the speed of its parts: whole / floor near 1). The grid's wall time depends on the planner: its tasks end at a
park, a collision or 6 s standing, so a planner that parks sooner drives fewer ticks.

``bench/bench_closed_loop.py --grid`` projects the same figure from a few tasks; this runs it. The command
needs the machine to itself: two workers already take both cores of a 2-core machine.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time

sys.path.insert(0, os.path.dirname(__file__))
from bench_closed_loop import GOAL_MIN, yardstick  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--checkpoint", default="sunnyparking-cpu")
    ap.add_argument("--slots", default="all")
    ap.add_argument("--spawns", default="0-32")
    ap.add_argument("--seeds", default="100")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--batch", type=int, default=16)
    ap.add_argument("--json", default=None, help="keep the run's JSON here (default: a temporary file)")
    ap.add_argument("extra", nargs="*", help="further `parksim closed-loop` flags, after --")
    a = ap.parse_args()
    out = a.json or os.path.join(tempfile.mkdtemp(prefix="bench_grid_"), "grid.json")
    cmd = [sys.executable, "-c", "import sys; from parksim.cli import main; sys.exit(main())", "closed-loop",
           "--checkpoint", a.checkpoint, "--slots", a.slots, "--spawns", a.spawns, "--seeds", a.seeds, "--workers", str(a.workers), "--batch", str(a.batch),
           "--no-expert", "--json", "--quiet", *a.extra]
    y0 = yardstick()
    t0 = time.perf_counter()
    with open(out, "w") as f:
        rc = subprocess.run(cmd, stdout=f).returncode
    wall = time.perf_counter() - t0
    y1 = yardstick()
    if rc != 0:
        sys.exit(f"bench_full_grid: the closed-loop run failed (exit {rc}): {' '.join(cmd)}")
    with open(out) as f:
        run = json.load(f)
    tasks = run["tasks"]
    ticks = [t["policy_calls"] for t in tasks if t.get("policy_calls")]
    minutes = wall / 60
    print(f"command: parksim {' '.join(cmd[3:])}")
    print(f"cores: {os.cpu_count()} on this machine; yardstick (pure-Python loop): {y0:.3f} s before, {y1:.3f} s after")
    print(f"tasks {len(tasks)}, {sum(ticks) / max(1, len(ticks)):.1f} ticks a task on average, "
          f"{wall / max(1, sum(ticks)) * 1000 * a.workers:.1f} ms a tick per worker, {wall / len(tasks):.2f} s a task")
    for name, s in run["summary"].items():
        print(f"  {name}: {s['tasks']} tasks, TSR {100 * s['target_success_rate']:.1f} %, "
              f"CR {100 * s['collision_rate']:.1f} %, TR {100 * s['timeout_rate']:.1f} %, "
              f"TFR {100 * s['target_fail_rate']:.1f} %")
    print(f"wall time: {minutes:.1f} min ({'<=' if minutes <= GOAL_MIN else '>'} the {GOAL_MIN:g}-minute goal), "
          f"{wall / y0:.0f} yardsticks, {minutes / y0:.1f} min scaled to a 1.0 s yardstick; results in {out}")
    render_s, planner_s = floor_parts(tasks)
    floor = (render_s + planner_s) / a.workers
    print(f"floor (the render and the planner call of the same ticks, as timed in the run, over {a.workers} "
          f"workers): {floor / 60:.1f} min -- render {render_s / a.workers / 60:.1f} min, planner "
          f"{planner_s / a.workers / 60:.1f} min; whole / floor = {wall / max(floor, 1e-9):.2f} (target <= 1.3)")


def floor_parts(tasks: list[dict]) -> tuple[float, float]:
    """The seconds of rendering and of planner calls summed over the tasks of a ``closed-loop --json`` run:
    each task's ticks x its mean render time, and its planner calls (a standing car's repeated frame reuses
    the last prediction and calls nothing) x its mean share of the (batched) planner call."""
    render = sum(t["policy_calls"] * t["render_ms_mean"] for t in tasks if t.get("render_ms_mean")) / 1000
    planner = sum(t.get("planner_calls", t["policy_calls"]) * t["infer_ms_mean"] for t in tasks
                  if t.get("infer_ms_mean")) / 1000
    return render, planner


if __name__ == "__main__":
    main()
