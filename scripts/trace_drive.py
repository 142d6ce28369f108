"""A per-tick trace of one closed-loop drive, in the goal's frame:
``python scripts/trace_drive.py CHECKPOINT SLOT SPAWN SEED [--max-time S]``.

One line per policy tick (5 Hz): time [s]; the rear axle in the goal's frame (``lon`` along the slot's axis,
``lat`` across it [m], heading error [deg]); speed [m/s] and gear; the tick's plan: the direction of its first
moving waypoint (+1 forward, -1 reverse; ``*`` where it differs from the last tick's), how many of its
waypoints go forward and backward, and where its last waypoint lies in the goal's frame. The closing line is
the drive's outcome. It shows a planner rocking in front of the slot tick by tick (docs/results.md).
CHECKPOINT is a checkpoint file or a shipped planner's name (``sunnyparking-cpu``).
"""

from __future__ import annotations

import argparse
import sys

import numpy as np

from model.closed_loop.drive import Trace, drive
from model.closed_loop.policies import ModelPolicy
from model.closed_loop.runner import ClosedLoopConfig, task_scene
from model.predict import Planner
from parksim.errors import UserError
from parksim.geometry import pose_to_frame


def trace_lines(trace: Trace, goal: np.ndarray) -> list[str]:
    """The per-tick lines of ``trace``; ``goal`` (3,) the goal pose in ``map``."""
    out, last = [], 0
    for k in range(len(trace.t)):
        p = pose_to_frame(np.asarray(trace.pose[k], dtype=float), goal)
        m = np.asarray(trace.plan_motion[k])
        first = int(m[m != 0][0]) if (m != 0).any() else 0
        flip = "*" if first and last and first != last else " "
        last = first or last
        xy = np.asarray(trace.plan_xy[k])
        end = pose_to_frame(np.r_[xy[-1], 0.0], goal)[:2] if len(xy) else np.full(2, np.nan)
        out.append(f"{trace.t[k]:6.1f}  lon {p[0]:+6.2f}  lat {p[1]:+5.2f}  yaw {np.degrees(p[2]):+6.1f}  "
                   f"v {trace.v[k]:+5.2f}  gear {trace.gear[k]}  plan {first:+d}{flip} fwd {(m > 0).sum():2d} "
                   f"rev {(m < 0).sum():2d}  end ({end[0]:+.2f}, {end[1]:+.2f})")
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("checkpoint")
    ap.add_argument("slot", help="slot label, e.g. 5 or H10")
    ap.add_argument("spawn", type=int)
    ap.add_argument("seed", type=int)
    ap.add_argument("--max-time", type=float, default=60.0, help="time limit [s] (default 60)")
    a = ap.parse_args(argv)
    try:
        cfg = ClosedLoopConfig(max_time=a.max_time)
        scene, _ = task_scene((a.slot, a.spawn, a.seed), cfg)
        if scene.spawn_issue:
            raise UserError(f"spawn {a.spawn} of slot {a.slot} is not drivable: {scene.spawn_issue}")
        planner = Planner.from_checkpoint(a.checkpoint)
        trace = Trace()
        d = drive(scene, ModelPolicy(planner, scene, depth=cfg.follower.guard.enabled), cfg, a.seed, trace)
    except (UserError, ValueError, FileNotFoundError) as e:
        print(f"trace_drive: {e}", file=sys.stderr)
        return 2
    print("\n".join(trace_lines(trace, scene.goal.as_array())))
    print(f"outcome: {d.outcome} {d.reason}".rstrip())
    return 0


if __name__ == "__main__":
    sys.exit(main())
