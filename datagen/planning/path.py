"""A dense planned path with its direction segments and cusps (gear-switch points).

Row convention: row ``i`` holds the rear-axle pose ``x, y, yaw`` (``map``, metres, radians) and
the ``direction`` (+1 forward, -1 reverse) and signed ``curvature`` [1/m] *of the motion that
reaches row i from row i-1*; row 0 carries the first motion's values. A cusp is a row where the
car stops and changes gear: ``direction[i] != direction[i + 1]``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from parksim.geometry import wrap_angle


@dataclass(frozen=True)
class Path:
    """``poses`` (N, 3) [m, m, rad], ``direction`` (N,) int8 in {-1, +1}, ``curvature`` (N,) [1/m],
    ``s`` (N,) cumulative arc length [m], ``cusps`` (K,) row indices of the gear switches."""

    poses: np.ndarray
    direction: np.ndarray
    curvature: np.ndarray
    s: np.ndarray
    cusps: np.ndarray

    @classmethod
    def from_rows(cls, rows: np.ndarray) -> Path:
        """Build from (N, 5) rows ``x, y, yaw, direction, curvature``; drops repeated points."""
        rows = np.asarray(rows, dtype=float)
        if rows.ndim != 2 or rows.shape[1] != 5 or len(rows) == 0:
            raise ValueError("path rows must be (N, 5) with N >= 1")
        step = np.hypot(np.diff(rows[:, 0]), np.diff(rows[:, 1]))
        dyaw = np.abs(np.diff(np.unwrap(rows[:, 2])))
        keep = np.concatenate([[True], (step > 1e-9) | (dyaw > 1e-9)])
        rows = rows[keep]
        poses = rows[:, :3].copy()
        poses[:, 2] = np.unwrap(poses[:, 2])
        direction = np.where(rows[:, 3] >= 0, 1, -1).astype(np.int8)
        s = np.concatenate([[0.0], np.cumsum(np.hypot(np.diff(poses[:, 0]), np.diff(poses[:, 1])))])
        cusps = np.nonzero(direction[:-1] != direction[1:])[0].astype(np.int64)
        curvature = rows[:, 4].copy()
        for a in (poses, direction, curvature, s, cusps):
            a.flags.writeable = False
        return cls(poses, direction, curvature, s, cusps)

    def __len__(self) -> int:
        return len(self.poses)

    @property
    def length(self) -> float:
        """Total arc length [m] (rear axle)."""
        return float(self.s[-1])

    @property
    def gear_switches(self) -> int:
        return int(len(self.cusps))

    @property
    def n_shots(self) -> int:
        """Number of direction segments (a k-shot manoeuvre has k - 1 gear switches)."""
        return self.gear_switches + 1

    @property
    def max_spacing(self) -> float:
        """Largest distance between consecutive rows [m]."""
        return float(np.diff(self.s).max()) if len(self) > 1 else 0.0

    def segments(self) -> list[tuple[int, int, int]]:
        """Direction segments as ``(first_row, last_row, direction)`` (inclusive; consecutive
        segments share their cusp row)."""
        bounds = [0, *(int(c) for c in self.cusps), len(self) - 1]
        out = []
        for a, b in zip(bounds[:-1], bounds[1:]):
            out.append((a, b, int(self.direction[min(a + 1, b)])))
        return out

    def rows(self) -> np.ndarray:
        """(N, 5) ``x, y, yaw (wrapped), direction, curvature``."""
        yaw = wrap_angle(self.poses[:, 2])
        return np.column_stack([self.poses[:, 0], self.poses[:, 1], yaw, self.direction, self.curvature])

    def to_json_list(self) -> list[list[float]]:
        """``[[x, y, yaw, direction], ...]`` with yaw wrapped to [-pi, pi)."""
        r = self.rows()
        return [[float(a), float(b), float(c), int(d)] for a, b, c, d in r[:, :4]]

    def direction_lengths(self) -> dict[str, float]:
        """Lengths driven forward and in reverse [m]."""
        ds = np.diff(self.s)
        d = self.direction[1:]
        return {"forward_m": float(ds[d > 0].sum()), "reverse_m": float(ds[d < 0].sum())}
