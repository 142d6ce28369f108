"""What a car standing in the expert's episodes does next: ``python scripts/standing_frames.py DATA [--goal-radius R]``.

Every frame of an episode's valid slice where the car stands (timeline ``motion`` 0) is counted by where it
stands (within ``R`` metres of the goal's rear-axle position, or elsewhere) and by what the car does next: it
``turns`` (the next motion is the other way from the last one), ``continues`` (the same way), ``stays`` (no
motion follows inside the slice) or it is the episode's ``start`` (no motion before). A planner fed its speed
learns from these frames what standing means (docs/results.md). Reads episodes through the schema's
reader only; prints one line per class and the share of standing frames away from the goal that turn.

Then the **wait** of the same frames away from the goal (between shots): how many of the frame's target
waypoints (5 Hz, 0.2 s apart) still stand before the first that has moved ``MOVE_STEP`` from the car -- from
the episode's own future frames in an expert episode (its training target), from the label
(``/label/expert_future``) in an on-policy one (``parksim dagger``). A planner's target at a standing car that
always waits the same time, whatever how long the car has stood, is a wait it never ends at 5 Hz.
"""

from __future__ import annotations

import argparse
import collections
import sys
from pathlib import Path

import numpy as np

from datagen.dataset.reader import EpisodeReader


def classify(motion: np.ndarray, valid: np.ndarray) -> list[tuple[int, str]]:
    """(frame, class) of every standing frame inside the valid slice; ``motion`` (N,) int8 +1 / -1 / 0,
    ``valid`` (N,) bool."""
    out = []
    for j in np.flatnonzero(valid & (motion == 0)):
        before = motion[:j][motion[:j] != 0]
        after = motion[j + 1:][(motion[j + 1:] != 0) & valid[j + 1:]]
        kind = ("start" if len(before) == 0 else "stays" if len(after) == 0
                else "continues" if after[0] == before[-1] else "turns")
        out.append((int(j), kind))
    return out


MOVE_STEP = 0.05  # m from the car that counts as moved
WAIT_BINS = 6  # waits 0 .. 4 waypoints and "5+"


def first_move(xy: np.ndarray, car_xy) -> int | None:
    """Index of the first of the target's positions ``xy`` (K, 2) more than ``MOVE_STEP`` from ``car_xy`` (2,)
    (same frame), or None when none is."""
    far = np.flatnonzero(np.hypot(*(np.asarray(xy, dtype=float)[:, :2] - np.asarray(car_xy, dtype=float)).T)
                         > MOVE_STEP)
    return int(far[0]) if len(far) else None


def waits(tl, future, goal, goal_radius: float) -> list:
    """The wait (:func:`first_move`, None: no move in the target) of every standing frame of the timeline
    ``tl`` away from the goal between shots; ``future``: the episode's ``ExpertFuture`` (on-policy) or None
    (its own next 30 frames are the target)."""
    out = []
    for j, kind in classify(tl.motion, tl.valid):
        if kind not in ("turns", "continues") or np.hypot(*(tl.pose[j, :2] - goal)) < goal_radius:
            continue
        if future is None:
            out.append(first_move(tl.pose[j + 1:j + 31, :2], tl.pose[j, :2]))
        elif future.valid[j].any():
            out.append(first_move(future.waypoints[j][future.valid[j], :2], (0.0, 0.0)))  # base_link
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("data", help="directory of generated episodes (episodes/*.mcap or *.mcap)")
    ap.add_argument("--goal-radius", type=float, default=0.3, help="metres from the goal that count as in it")
    a = ap.parse_args(argv)
    root = Path(a.data)
    paths = sorted((root / "episodes").glob("*.mcap")) or sorted(root.glob("*.mcap"))
    if not paths:
        print(f"standing_frames: no episodes (*.mcap) in {root}", file=sys.stderr)
        return 2
    counts = collections.Counter()
    wait = collections.Counter()
    for p in paths:
        with EpisodeReader(p) as r:
            tl, goal, future = r.timeline(), np.asarray(r.task["goal"], dtype=float)[:2], r.expert_future()
        for w in waits(tl, future, goal, a.goal_radius):
            wait["none" if w is None else min(w, WAIT_BINS - 1)] += 1
        for j, kind in classify(tl.motion, tl.valid):
            where = "goal" if np.hypot(*(tl.pose[j, :2] - goal)) < a.goal_radius else "elsewhere"
            counts[where, kind] += 1
    print(f"{len(paths)} episodes; standing frames of the valid slices by place and what follows:")
    for (where, kind), n in sorted(counts.items()):
        print(f"  {where:9s} {kind:9s} {n:6d}")
    away = sum(n for (w, k), n in counts.items() if w == "elsewhere" and k in ("turns", "continues"))
    if away:
        print(f"away from the goal, between shots: {counts['elsewhere', 'turns'] / away:.1%} turn around next")
    n = sum(wait.values())
    if n:
        cells = [f"{k}{'+' if k == WAIT_BINS - 1 else ''}: {wait[k]} ({wait[k] / n:.1%})" for k in range(WAIT_BINS)]
        cells += [f"no move: {wait['none']}"] if wait["none"] else []
        print(f"their targets' wait (standing waypoints before the first that moves {MOVE_STEP:g} m), {n} frames: "
              + ", ".join(cells))
    return 0


if __name__ == "__main__":
    sys.exit(main())
