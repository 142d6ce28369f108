"""Planar geometry helpers: angles, oriented boxes and frame transforms.

All angles are radians, all lengths metres. Poses are ``(x, y, yaw)`` with yaw measured
counter-clockwise from the frame's x axis.
"""

from __future__ import annotations

import math

import numpy as np


def wrap_angle(a):
    """Wrap an angle (scalar or array, radians) to [-pi, pi)."""
    return (np.asarray(a) + np.pi) % (2.0 * np.pi) - np.pi


def wrap_angle_f(a: float) -> float:
    """:func:`wrap_angle` for one Python float (no numpy overhead; for per-step code)."""
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def clamp(x: float, lo: float, hi: float) -> float:
    """``np.clip`` for one float: ``min(max(x, lo), hi)`` (so ``hi`` wins when ``lo > hi``)."""
    return float(min(max(x, lo), hi))


def rot2(yaw: float) -> np.ndarray:
    """(2, 2) rotation matrix for ``yaw`` radians."""
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s], [s, c]])


def box_corners(x, y, yaw, length, width) -> np.ndarray:
    """Corners of oriented boxes given by centre, yaw and size.

    All arguments broadcast against each other. Returns an array of shape ``(..., 4, 2)``:
    front-left, rear-left, rear-right, front-right (counter-clockwise), in the frame of (x, y).
    """
    x, y, yaw, length, width = np.broadcast_arrays(*(np.asarray(v, dtype=float) for v in (x, y, yaw, length, width)))
    c, s = np.cos(yaw), np.sin(yaw)
    hl, hw = length / 2.0, width / 2.0
    local = np.stack(
        [np.stack([hl, hw], -1), np.stack([-hl, hw], -1), np.stack([-hl, -hw], -1), np.stack([hl, -hw], -1)], -2
    )  # (..., 4, 2)
    cx = x[..., None] + c[..., None] * local[..., 0] - s[..., None] * local[..., 1]
    cy = y[..., None] + s[..., None] * local[..., 0] + c[..., None] * local[..., 1]
    return np.stack([cx, cy], -1)


def pose_to_frame(pose, frame) -> np.ndarray:
    """Express map poses ``pose`` (..., 3) in the frame whose map pose is ``frame`` (3,) or (..., 3).

    Used to turn map-frame waypoints into the ``base_link`` frame of the ego at ``frame``.
    """
    pose = np.asarray(pose, dtype=float)
    frame = np.asarray(frame, dtype=float)
    dx = pose[..., 0] - frame[..., 0]
    dy = pose[..., 1] - frame[..., 1]
    c, s = np.cos(frame[..., 2]), np.sin(frame[..., 2])
    return np.stack([c * dx + s * dy, -s * dx + c * dy, wrap_angle(pose[..., 2] - frame[..., 2])], -1)


def pose_from_frame(pose, frame) -> np.ndarray:
    """Inverse of :func:`pose_to_frame`: poses given in ``frame`` back to map poses (..., 3)."""
    pose = np.asarray(pose, dtype=float)
    frame = np.asarray(frame, dtype=float)
    c, s = np.cos(frame[..., 2]), np.sin(frame[..., 2])
    x = frame[..., 0] + c * pose[..., 0] - s * pose[..., 1]
    y = frame[..., 1] + s * pose[..., 0] + c * pose[..., 1]
    return np.stack([x, y, wrap_angle(pose[..., 2] + frame[..., 2])], -1)
