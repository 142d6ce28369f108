"""The expert's re-plan rule: when a stop makes the driver plan again from where the car stands.

One rule for the expert's episodes (:mod:`datagen.driving.phases`) and the closed-loop expert
(:mod:`model.closed_loop.expert`): at a gear-change stop farther than ``pos_dev`` [m] (plus the
distance the driver meant to stop early) or ``yaw_dev`` [rad] from the planned turning point, or at
the path's end outside the success tolerance, the driver re-plans (a correction shot), at most
``max_replans`` times.
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class ReplanRule:
    """See the module docstring."""

    max_replans: int = 8
    pos_dev: float = 0.25
    yaw_dev: float = math.radians(5.0)

    def __post_init__(self) -> None:
        if self.max_replans < 0 or self.pos_dev < 0 or self.yaw_dev < 0:
            raise ValueError("re-plan limits must be non-negative")

    @staticmethod
    def deviation(pose, point) -> tuple[float, float]:
        """``(distance [m], |heading difference| [rad])`` of rear-axle ``pose`` from ``point`` (x, y, yaw)."""
        dev = math.hypot(pose[0] - point[0], pose[1] - point[1])
        dyaw = abs((pose[2] - point[2] + math.pi) % (2 * math.pi) - math.pi)
        return dev, dyaw

    def off_point(self, dev: float, dyaw: float, slack: float = 0.0) -> bool:
        """A stop ``dev`` / ``dyaw`` away from the turning point needs a correction (``slack`` [m]: the
        distance the driver meant to stop short)."""
        return dev > self.pos_dev + slack or dyaw > self.yaw_dev

    def exhausted(self, replans: int) -> bool:
        """No correction is left after ``replans`` of them."""
        return replans >= self.max_replans


DEFAULT_REPLAN = ReplanRule()
