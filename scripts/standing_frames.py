"""What a car standing in the expert's episodes does next: ``python scripts/standing_frames.py DATA [--goal-radius R]``.

Every frame of an episode's valid slice where the car stands (timeline ``motion`` 0) is counted by where it
stands (within ``R`` metres of the goal's rear-axle position, or elsewhere) and by what the car does next: it
``turns`` (the next motion is the other way from the last one), ``continues`` (the same way), ``stays`` (no
motion follows inside the slice) or it is the episode's ``start`` (no motion before). A planner fed its speed
learns from these frames what standing means (docs/results.md, session 19). Reads episodes through the schema's
reader only; prints one line per class and the share of standing frames away from the goal that turn.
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
    for p in paths:
        with EpisodeReader(p) as r:
            tl, goal = r.timeline(), np.asarray(r.task["goal"], dtype=float)[:2]
        for j, kind in classify(tl.motion, tl.valid):
            where = "goal" if np.hypot(*(tl.pose[j, :2] - goal)) < a.goal_radius else "elsewhere"
            counts[where, kind] += 1
    print(f"{len(paths)} episodes; standing frames of the valid slices by place and what follows:")
    for (where, kind), n in sorted(counts.items()):
        print(f"  {where:9s} {kind:9s} {n:6d}")
    away = sum(n for (w, k), n in counts.items() if w == "elsewhere" and k in ("turns", "continues"))
    if away:
        print(f"away from the goal, between shots: {counts['elsewhere', 'turns'] / away:.1%} turn around next")
    return 0


if __name__ == "__main__":
    sys.exit(main())
