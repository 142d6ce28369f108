"""The safety layer's recovery: a car the guard holds on both ways backs out along its own trail.

The guard (:mod:`model.closed_loop.guard`) stops the car short of what its cameras see in the followed
path; where the planner's plan runs into the obstacle both ways -- the car's front corner a hand's width
from a parked car, the plan's forward run and its reverse both swinging into it -- the car would stand
until the time runs out, the planner planning the same blocked plan from the same view. Once the guard
has held the standing car for ``after`` ticks with neither of the plan's next two runs drivable, the car
drives back along the trail it came by (up to ``dist`` metres of its last run, the other way: ground it
has just covered, so clear of the lot's static obstacles, and guarded all the same), then the planner
plans afresh from there. Its settings are :class:`RetraceParams` (``FollowerConfig.retrace``); it needs
the guard.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from model.closed_loop.control import LocalPlan, Segment
from parksim.geometry import pose_to_frame


@dataclass(frozen=True)
class RetraceParams:
    """The retrace's settings. ``enabled``; ``after``: policy ticks the guard has held the standing car,
    both ways, before it backs out; ``dist`` [m]: how much of its own trail the car drives back;
    ``trail``: policy ticks of trail kept; ``done`` [m]: a retrace is done once the car stands this close
    to its end; ``stand`` [s]: or once the car has stood this long on it (the guard stopped it)."""

    enabled: bool = True
    after: int = 3
    dist: float = 1.5
    trail: int = 60
    done: float = 0.3
    stand: float = 2.0


DEFAULT_RETRACE = RetraceParams()


class Retrace:
    """The ``retrace`` option's memory: the car's trail (its rear-axle pose at each policy tick it moved,
    with the direction it moved), the count of ticks the guard has held it, and the retrace under way."""

    def __init__(self, p: RetraceParams = DEFAULT_RETRACE, min_path: float = 0.05):
        self.p, self.min_path = p, float(min_path)  # min_path [m]: the path layer's shortest drivable segment
        self.trail: list[tuple[np.ndarray, int]] = []
        self.held = 0
        self.active: Segment | None = None

    def record(self, vs) -> None:
        """Note the car's pose at this tick (``vs``: its :class:`~parksim.vehicle.VehicleState`) if it moves."""
        if vs.v != 0.0:
            self.trail = (self.trail + [(np.asarray(vs.pose, dtype=np.float64), 1 if vs.v > 0 else -1)])[-self.p.trail:]

    def follow(self, seg, vs, ts):
        """The segment to follow: the retrace under way, until the car stands at its end (or has stood on it
        ``p.stand`` seconds); else ``seg``. ``ts``: the tracker's state (its projection row, time stood)."""
        r = self.active
        if r is None:
            return seg
        s = r.ref.project(vs.x, vs.y, ts.row)[0]
        if vs.v == 0.0 and (r.stop_s - s < self.p.done or ts.stand_t > self.p.stand):
            self.active = None
            return seg
        return r

    def moving(self) -> None:
        """The guard let the car go (or it moves): the count of held ticks starts again."""
        self.held = 0

    def blocked(self, vs, guard: Callable, make: Callable) -> Segment | None:
        """The guard holds the standing car both ways at this tick: after ``p.after`` such ticks the
        retrace (``make(plan, vs)`` turns its :class:`LocalPlan` into a segment, ``guard(seg)`` guards it), or
        None while waiting or when the trail gives no way back."""
        if self.active is not None:
            return None
        self.held += 1
        if self.held < self.p.after:
            return None
        plan = self.plan(vs)
        back = guard(make(plan, vs)) if plan is not None else None
        if back is None or back.stop_s < self.min_path:
            return None
        self.active, self.held, self.trail = back, 0, []
        return back

    def plan(self, vs) -> LocalPlan | None:
        """The way back (in ``base_link`` of the car's pose): the trail's last run, newest pose first, up to
        ``p.dist`` long, driven the other way; None when it is shorter than ``2 * min_path``."""
        if not self.trail:
            return None
        here = np.asarray(vs.pose, dtype=np.float64)
        d = self.trail[-1][1]
        poses, dist, last = [], 0.0, here
        for pose, dd in reversed(self.trail):
            if dd != d:
                break
            dist += math.hypot(pose[0] - last[0], pose[1] - last[1])
            if dist > self.p.dist:
                break
            poses.append(pose)
            last = pose
        if dist < 2 * self.min_path or not poses:
            return None
        local = np.array([pose_to_frame(p, here) for p in poses])
        return LocalPlan(local, np.full(len(local), -d, dtype=np.int8), False, 0.0)
