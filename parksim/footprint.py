"""The ego body: rear axle <-> body centre and the footprint rectangle, written once.

A pose of the ego is the pose of its rear-axle centre (``base_link``): ``(x, y, yaw)`` in ``map``,
metres and radians. The body centre lies ``center_offset`` metres ahead of the rear axle along the
heading (:attr:`parksim.config.VehicleConfig.center_offset` = ``length / 2 - rear_overhang``); the
footprint is the ``length`` x ``width`` rectangle centred there with the ego's yaw.

Scalar (Python float) inputs are computed with :mod:`math`, arrays with numpy (same values: both
round ``cos``/``sin`` the same way here); every function broadcasts over arrays of poses.
"""

from __future__ import annotations

import math

import numpy as np

from parksim.geometry import box_corners


def _cos_sin(yaw):
    if isinstance(yaw, (float, int)):
        return math.cos(yaw), math.sin(yaw)
    return np.cos(yaw), np.sin(yaw)


def center_offset(length: float, rear_overhang: float) -> float:
    """Rear axle -> body centre distance [m] along the heading: ``length / 2 - rear_overhang``."""
    return length / 2.0 - rear_overhang


def body_centre(x, y, yaw, offset):
    """``(cx, cy)`` [m, map] of the body centre of the ego at rear-axle pose ``(x, y, yaw)``.

    ``offset``: rear axle -> body centre distance [m]. Scalars give floats, arrays give arrays of their
    broadcast shape.
    """
    c, s = _cos_sin(yaw)
    return x + offset * c, y + offset * s


def rear_axle_from_centre(cx, cy, yaw, offset):
    """``(x, y)`` [m, map] of the rear axle of the ego whose body centre is ``(cx, cy)`` at heading
    ``yaw``: the inverse of :func:`body_centre`."""
    c, s = _cos_sin(yaw)
    return cx - offset * c, cy - offset * s


def footprint_corners(x, y, yaw, length, width, offset) -> np.ndarray:
    """Footprint corners ``(..., 4, 2)`` [m, map] of the ego at rear-axle pose ``(x, y, yaw)``:
    front-left, rear-left, rear-right, front-right (counter-clockwise, as :func:`box_corners`)."""
    cx, cy = body_centre(x, y, yaw, offset)
    return box_corners(cx, cy, yaw, length, width)


def ego_footprint(pose, vehicle) -> np.ndarray:
    """(4, 2) footprint corners [m, map] of the ego at rear-axle ``pose`` (x, y, yaw, ...) for a vehicle
    with ``length``, ``width`` and ``center_offset`` (e.g. :class:`parksim.config.VehicleConfig`)."""
    x, y, yaw = (float(p) for p in pose[:3])
    return footprint_corners(x, y, yaw, vehicle.length, vehicle.width, vehicle.center_offset)


def local_footprint(length: float, width: float, rear_overhang: float) -> np.ndarray:
    """(4, 2) footprint corners [m] in ``base_link`` (rear-axle origin, x forward, y left), in the order of
    :func:`box_corners`: front-left, rear-left, rear-right, front-right."""
    f, r, w = length - rear_overhang, -rear_overhang, width / 2
    return np.array([(f, w), (r, w), (r, -w), (f, -w)], dtype=float)


def to_map(local: np.ndarray, x: float, y: float, yaw: float) -> np.ndarray:
    """Points ``local`` (N, 2) [m] given in the frame of pose ``(x, y, yaw)`` (floats) -> (N, 2) in ``map``."""
    c, s = math.cos(yaw), math.sin(yaw)
    out = np.empty((len(local), 2))
    out[:, 0] = x + c * local[:, 0] - s * local[:, 1]
    out[:, 1] = y + s * local[:, 0] + c * local[:, 1]
    return out
