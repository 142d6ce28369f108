"""Motion states of trajectories: the dominant state of a motion head's scores, the states a path's
geometry implies, and gear-shift points. Pure numpy on batches of ``N`` samples of ``Q`` waypoints in
the ``base_link`` frame of the sample's current frame (metres, radians); motion states are int
+1 forward, -1 reverse, 0 stationary (ground truth only).

Shared by the sample builder (:mod:`model.data.samples`), inference (:mod:`model.predict`), the losses
and the metrics (:mod:`model.evaluation.metrics`, which re-exports them).
"""

from __future__ import annotations

import numpy as np


def motion_from_probs(probs) -> np.ndarray:
    """Dominant motion state from per-waypoint scores (..., 2): column 0 forward, column 1 backward.

    Returns int8 (...,): +1 where forward scores at least as high as backward, else -1.
    """
    probs = np.asarray(probs)
    if probs.shape[-1] != 2:
        raise ValueError(f"motion scores must end in 2 (forward, backward), got {probs.shape}")
    return np.where(probs[..., 0] >= probs[..., 1], 1, -1).astype(np.int8)


def motion_from_path(xy, valid, yaw=None, min_step_m: float = 0.02) -> np.ndarray:
    """Motion states implied by a trajectory, for planners without a motion head (+1 / -1, int8 (N, Q)).

    xy (N, Q, 2) in the ego frame of the current frame (the ego sits at the origin facing +x); step k
    is ``xy[k] - xy[k-1]`` (``xy[-1]`` = origin). With headings ``yaw`` (N, Q) the state of a step is the
    sign of its projection on the heading; without them the first step's state is the sign of its
    projection on +x and the state flips whenever a step points against the previous moving step
    (a cusp). Steps shorter than ``min_step_m`` carry the previous state (the first moving step's state
    before any). Rows without any moving step are all +1.
    """
    xy = np.asarray(xy, dtype=np.float64)
    valid = np.asarray(valid, dtype=bool)
    n, q = valid.shape
    steps = np.diff(np.concatenate([np.zeros((n, 1, 2)), xy], axis=1), axis=1)  # (N, Q, 2)
    moving = valid & (np.linalg.norm(steps, axis=-1) > min_step_m)
    out = np.zeros((n, q), dtype=np.int8)
    if yaw is not None:
        yaw = np.asarray(yaw, dtype=np.float64)
        proj = steps[..., 0] * np.cos(yaw) + steps[..., 1] * np.sin(yaw)
        out[moving] = np.where(proj[moving] >= 0, 1, -1)
    else:
        for i in range(n):  # short rows (Q ~ 30): a plain loop keeps the cusp rule readable
            prev, state = None, 0
            for k in np.nonzero(moving[i])[0]:
                s = steps[i, k]
                state = (1 if s[0] >= 0 else -1) if prev is None else (state if s @ prev >= 0 else -state)
                out[i, k], prev = state, s
    # fill non-moving waypoints: carry the last state forward, then back-fill the leading ones
    idx = np.where(out != 0, np.arange(q)[None, :], -1)
    last = np.maximum.accumulate(idx, axis=1)
    first = np.where(out != 0, np.arange(q)[None, :], q).min(axis=1)
    src = np.where(last >= 0, last, np.minimum(first, q - 1)[:, None])
    filled = np.take_along_axis(out, src, axis=1)
    return np.where(filled == 0, 1, filled).astype(np.int8)


def shift_mask(motion, valid) -> np.ndarray:
    """Gear-shift points of motion sequences. motion (N, Q) int (+1, -1, 0), valid (N, Q) bool.

    Returns (N, Q) bool, True at waypoint k when k is valid and directional and the last directional
    valid waypoint before k has the opposite state. Stationary (0) waypoints are skipped, so
    ``+1 0 0 -1`` is one shift (at the -1) and ``+1 0 +1`` none.
    """
    m = np.asarray(motion)
    valid = np.asarray(valid, dtype=bool)
    if m.shape != valid.shape or m.ndim != 2:
        raise ValueError(f"motion and valid must both be (N, Q), got {m.shape} and {valid.shape}")
    directional = valid & (m != 0)
    idx = np.where(directional, np.arange(m.shape[1])[None, :], -1)
    last = np.maximum.accumulate(idx, axis=1)
    prev = np.concatenate([np.full((m.shape[0], 1), -1), last[:, :-1]], axis=1)
    prev_state = np.take_along_axis(m, np.clip(prev, 0, None), axis=1)
    return directional & (prev >= 0) & (prev_state != m)
