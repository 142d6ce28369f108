"""Sample building (ground truth only): frame j of an episode -> the next Q waypoints and motion states.

The paper's problem definition: for frame j of episode i the inputs are the four images and the target
slot pose S_i; the targets are T'_{i,j} = {P_{i, j+b}}_{b=1..Q} and M'_{i,j} = {M_{i, j+b}}_{b=1..Q}.
Here every pose is expressed in ``base_link`` of frame j (rear axle on the ground, x forward, y left),
and only the episode's valid slice counts: waypoints past its last frame are padding, marked by
``valid = False`` and filled with the last valid waypoint (the paper's ``min(j + b, N_i)``), so the
arrays stay finite while losses and metrics ignore them. With the closed-loop option
``DataConfig.standstill_samples`` those final-pose waypoints count as valid targets (stopping there is
what the planner should learn) and frames of the final standstill become samples; with
``DataConfig.drop_pauses`` the standing waypoints inside the future are dropped (:func:`without_pauses`).

All functions are pure numpy; randomness comes from a ``numpy.random.Generator`` passed in.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from parksim.geometry import pose_to_frame, wrap_angle


@dataclass(frozen=True)
class FutureTargets:
    """Ground truth of one sample. waypoints (Q, 3) x, y [m], yaw [rad] in base_link of frame j;
    motion (Q,) int8 +1 forward / -1 reverse / 0 stationary; valid (Q,) bool prefix mask."""

    waypoints: np.ndarray
    motion: np.ndarray
    valid: np.ndarray


def valid_slice(valid: np.ndarray) -> tuple[int, int]:
    """(first, last) frame index of the valid slice; ValueError when it is empty or not contiguous."""
    idx = np.flatnonzero(np.asarray(valid, dtype=bool))
    if idx.size == 0:
        raise ValueError("episode has no valid frames")
    if idx[-1] - idx[0] + 1 != idx.size:
        raise ValueError("episode's valid frames are not one contiguous slice")
    return int(idx[0]), int(idx[-1])


def sample_frames(valid: np.ndarray, frame_stride: int = 1, standstill: int = 0) -> np.ndarray:
    """Frames that make samples: every ``frame_stride``-th frame of the valid slice that has at least one
    future frame inside it (the slice's last frame has nothing left to predict), then, when ``standstill``
    K > 0, the slice's last frame (the first of the final standstill) and up to K - 1 recorded frames after
    it (``valid`` (N,) covers every recorded frame). Returns int64 (S,), increasing."""
    first, last = valid_slice(valid)
    frames = np.arange(first, last, frame_stride, dtype=np.int64)
    if standstill > 0:
        tail = np.arange(last, min(last + standstill, len(valid)), dtype=np.int64)
        frames = np.concatenate([frames, tail])
    return frames


def future_targets(poses: np.ndarray, motion: np.ndarray, valid: np.ndarray, j: int, horizon: int,
                   standstill: bool = False) -> FutureTargets:
    """Waypoints and motion states of frames j+1 .. j+Q, in the ego frame of frame j.

    poses (N, 3) rear-axle x, y, yaw in map; motion (N,) int (+1, -1, 0); valid (N,) the episode's valid
    slice (j must lie inside it). ``standstill``: waypoints past the slice's end are valid (the final pose,
    motion 0) and j may also be a frame after the slice (the final standstill: every waypoint is the
    final pose).
    """
    first, last = valid_slice(valid)
    end = len(valid) - 1 if standstill else last
    if not first <= j <= end:
        raise ValueError(f"frame {j} is outside the valid slice [{first}, {last}]"
                         + (f" and its standstill (to {end})" if standstill else ""))
    idx = j + 1 + np.arange(horizon)
    in_slice = idx <= last
    src = np.minimum(idx, last)
    wp = pose_to_frame(np.asarray(poses, dtype=np.float64)[src], np.asarray(poses, dtype=np.float64)[j])
    m = np.asarray(motion)[src].astype(np.int8)
    m = np.where(in_slice, m, 0).astype(np.int8)
    ok = np.ones(horizon, bool) if standstill else in_slice
    return FutureTargets(wp.astype(np.float32), m, ok)


PAUSE_EPS = 0.01  # m, a waypoint this close to the one before it (the car standing) is a pause
PAUSE_LOOKAHEAD = 4  # the future is read this many horizons ahead before the pauses are dropped


def without_pauses(fut: FutureTargets, horizon: int, eps: float = PAUSE_EPS) -> FutureTargets:
    """The closed-loop option ``DataConfig.drop_pauses``: the future with its pauses dropped -- every valid
    waypoint that lies within ``eps`` [m] of the waypoint kept before it (the first: of the car, the origin
    of ``base_link``) while the car moves on later (a shift pause, a hesitation at a standing start) -- and
    the rest moved up, so the Q waypoints trace the path at the 5 Hz spacing of motion instead of the time.
    A trailing standstill (the final stop: ``standstill_samples`` copies of the final pose) and the invalid
    padding stay as they are. ``fut`` may be longer than ``horizon`` (read ``PAUSE_LOOKAHEAD`` horizons ahead
    to fill the Q after the drop); when fewer than ``horizon`` waypoints remain, the rest are invalid copies
    of the last one. Returns (horizon,)-long arrays."""
    wp, m, v = np.asarray(fut.waypoints), np.asarray(fut.motion), np.asarray(fut.valid, bool)
    keep = ~v  # padding stays
    last_xy, moved = np.zeros(2), []
    for b in np.flatnonzero(v):
        if float(np.hypot(*(wp[b, :2] - last_xy))) > eps:
            keep[b], last_xy = True, wp[b, :2]
            moved.append(b)
    tail = (moved[-1] + 1) if moved else 0
    keep[tail:] |= v[tail:]  # the trailing standstill
    idx = np.flatnonzero(keep)[:horizon]
    out_wp, out_m, out_v = wp[idx], m[idx], v[idx]
    if len(idx) < horizon:
        k = horizon - len(idx)
        fill = out_wp[-1:] if len(idx) else np.zeros((1, wp.shape[1]), wp.dtype)
        out_wp = np.concatenate([out_wp, np.repeat(fill, k, 0)])
        out_m = np.concatenate([out_m, np.zeros(k, m.dtype)])
        out_v = np.concatenate([out_v, np.zeros(k, bool)])
    return FutureTargets(out_wp.astype(np.float32), out_m.astype(np.int8), out_v)


def target_in_ego(goal: np.ndarray, pose: np.ndarray) -> np.ndarray:
    """The target slot pose (goal rear-axle pose in map, (3,)) in base_link of ``pose`` (3,). (3,) float32."""
    return pose_to_frame(np.asarray(goal, dtype=np.float64), np.asarray(pose, dtype=np.float64)).astype(np.float32)


def noise_widths(target: np.ndarray, noise_xy: float, noise_yaw: float, goal_radius: float = 0.0,
                 goal_xy: float = 0.0, goal_yaw: float = 0.0) -> tuple[float, float]:
    """The target noise half-widths (xy [m], yaw [rad]) for a target (3,) in the ego frame: ``goal_xy`` /
    ``goal_yaw`` when ``goal_radius`` > 0 and the target lies closer than it to the ego rear axle (the
    closed-loop option ``DataConfig.goal_noise_radius``), else ``noise_xy`` / ``noise_yaw``."""
    t = np.asarray(target, dtype=np.float64)
    if goal_radius > 0 and float(np.hypot(t[0], t[1])) < goal_radius:
        return goal_xy, goal_yaw
    return noise_xy, noise_yaw


def noisy_target(target: np.ndarray, rng: np.random.Generator, noise_xy: float, noise_yaw: float,
                 goal_radius: float = 0.0, goal_xy: float = 0.0, goal_yaw: float = 0.0) -> np.ndarray:
    """Training augmentation: uniform noise of +-noise_xy [m] on x, y and +-noise_yaw [rad] on yaw (the
    near-goal half-widths of :func:`noise_widths` within ``goal_radius``; one draw of 3 uniforms either way)."""
    nxy, nyaw = noise_widths(target, noise_xy, noise_yaw, goal_radius, goal_xy, goal_yaw)
    d = rng.uniform(-1.0, 1.0, size=3) * np.array([nxy, nxy, nyaw])
    out = np.asarray(target, dtype=np.float64) + d
    out[2] = wrap_angle(out[2])
    return out.astype(np.float32)


def shift_points(motion: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """Gear-shift mask of one or many motion rows (..., Q): True at the first directional waypoint whose
    direction differs from the previous directional valid waypoint (stationary waypoints skipped), the
    same rule as ``model.data.motion.shift_mask``."""
    from model.data.motion import shift_mask

    m = np.asarray(motion)
    v = np.asarray(valid, dtype=bool)
    return shift_mask(m.reshape(-1, m.shape[-1]), v.reshape(-1, v.shape[-1])).reshape(m.shape)


def episode_shots(motion: np.ndarray, valid: np.ndarray) -> int:
    """1 + the number of gear shifts of an episode's valid slice (motion (N,), valid (N,))."""
    return 1 + int(shift_points(np.asarray(motion)[None], np.asarray(valid, dtype=bool)[None]).sum())
