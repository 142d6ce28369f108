"""Exact rectangle-versus-rectangle footprint checks (separating axes), compiled with numba.

The ego footprint and every obstacle are oriented rectangles. Two rectangles overlap unless one of
their four edge normals separates them (the separating-axis theorem), which is exact: no sampled
obstacle edges, no point clouds.

**Swept area between samples.** A path is checked at discrete rear-axle poses ``p_0 .. p_n``
spaced ``ds`` metres of arc apart along a constant-curvature piece (curvature ``k``). Every point
of the body moves on a circle about the instantaneous centre of rotation, so between two
consecutive samples the point at body coordinates ``(px, py)`` travels an arc of length
``ds * sqrt((k px)^2 + (1 - k py)^2) <= ds * sqrt((k a)^2 + (1 + |k| w/2)^2) =: l`` where ``a`` is the
larger of the rear overhang and the distance from the rear axle to the front bumper and ``w`` the
body width. At any intermediate moment that point is at most ``l / 2`` (straight-line distance
<= arc length) from where it was at the nearer of the two samples. Hence the swept area is
contained in the union, over the samples, of the footprint grown by a disc of radius ``l / 2``;
and that Minkowski sum is contained in the rectangle grown by ``l / 2`` on every side. Checking
those grown rectangles exactly is therefore *conservative*: a corner can never slip between two
samples (``tests/test_planner_collision.py`` builds that case and shows a plain per-sample check
misses it). :func:`sweep_inflation` gives ``l / 2``.

Obstacle arrays (built by :func:`pack_obstacles`) are ``(M, 7)`` float64 rows
``cx, cy, cos(yaw), sin(yaw), half_length, half_width, bounding_radius`` in ``map``. The car is
``(half_length, half_width, center_offset)``: the rear axle -> body centre distance along x.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

_jit = nb.njit(cache=True, nogil=True)


def pack_obstacles(obstacles) -> np.ndarray:
    """``(M, 7)`` obstacle rows from dicts/objects with ``x, y, yaw, length, width`` (box centre)."""
    rows = []
    for ob in obstacles:
        g = ob.__getitem__ if isinstance(ob, dict) else ob.__getattribute__
        hl, hw = 0.5 * float(g("length")), 0.5 * float(g("width"))
        yaw = float(g("yaw"))
        rows.append((float(g("x")), float(g("y")), math.cos(yaw), math.sin(yaw), hl, hw, math.hypot(hl, hw)))
    return np.asarray(rows, dtype=np.float64).reshape(-1, 7)


def car_geometry(length: float, width: float, rear_overhang: float) -> np.ndarray:
    """``(3,)`` car row ``half_length, half_width, center_offset`` (metres)."""
    return np.array([0.5 * length, 0.5 * width, 0.5 * length - rear_overhang], dtype=np.float64)


@_jit
def body_reach(length, rear_overhang):
    """``a`` of the module docstring [m]: the larger of the rear overhang and the rear axle -> front
    bumper distance (the farthest any body point lies from the rear axle along x)."""
    return max(rear_overhang, length - rear_overhang)


@_jit
def sweep_half_arc(ds, curvature, reach, half_width):
    """``l / 2`` of the module docstring [m]: half the longest arc any body point travels over ``ds``
    metres of rear-axle arc at ``curvature`` [1/m], for a body of ``reach`` (:func:`body_reach`) and
    ``half_width`` [m]. The one formula of the swept-area growth (every planner check uses it)."""
    k = abs(curvature)
    return 0.5 * ds * math.sqrt((k * reach) ** 2 + (1.0 + k * half_width) ** 2)


@_jit
def sweep_half_arcs(ds, curvatures, reach, half_width):
    """:func:`sweep_half_arc` for every element of the float64 array ``curvatures`` (same shape out)."""
    flat = curvatures.ravel()
    out = np.empty(flat.shape[0])
    for i in range(flat.shape[0]):
        out[i] = sweep_half_arc(ds, flat[i], reach, half_width)
    return out.reshape(curvatures.shape)


def sweep_inflation(ds: float, curvature: float, length: float, width: float, rear_overhang: float) -> float:
    """Half the longest arc any body point travels between samples ``ds`` apart at ``curvature``
    (see the module docstring): growing each sampled footprint by this covers the swept area."""
    return float(sweep_half_arc(ds, curvature, body_reach(length, rear_overhang), width / 2.0))


@_jit
def box_hits(cx, cy, c, s, hl, hw, obs):
    """Index of the first obstacle row of ``obs`` that overlaps the box (centre, cos/sin of yaw,
    half extents), or -1. Touching counts as overlap."""
    r = math.sqrt(hl * hl + hw * hw)
    for i in range(obs.shape[0]):
        tx = obs[i, 0] - cx
        ty = obs[i, 1] - cy
        rr = r + obs[i, 6]
        if tx * tx + ty * ty > rr * rr:
            continue
        oc, os_, ol, ow = obs[i, 2], obs[i, 3], obs[i, 4], obs[i, 5]
        # axis: ego x
        d = abs(tx * c + ty * s)
        if d > hl + ol * abs(oc * c + os_ * s) + ow * abs(-os_ * c + oc * s):
            continue
        # axis: ego y
        d = abs(-tx * s + ty * c)
        if d > hw + ol * abs(-oc * s + os_ * c) + ow * abs(os_ * s + oc * c):
            continue
        # axis: obstacle x
        d = abs(tx * oc + ty * os_)
        if d > ol + hl * abs(c * oc + s * os_) + hw * abs(-s * oc + c * os_):
            continue
        # axis: obstacle y
        d = abs(-tx * os_ + ty * oc)
        if d > ow + hl * abs(-c * os_ + s * oc) + hw * abs(s * os_ + c * oc):
            continue
        return i
    return -1


@_jit
def pose_hits(x, y, yaw, car, infl, obs, bounds):
    """First obstacle index hit by the car at rear-axle pose ``(x, y, yaw)`` grown by ``infl``
    metres on every side; -2 when a grown corner leaves ``bounds`` (x0, y0, x1, y1); -1 if free."""
    c = math.cos(yaw)
    s = math.sin(yaw)
    hl = car[0] + infl
    hw = car[1] + infl
    cx = x + car[2] * c
    cy = y + car[2] * s
    ex = abs(hl * c) + abs(hw * s)
    ey = abs(hl * s) + abs(hw * c)
    if cx - ex < bounds[0] or cx + ex > bounds[2] or cy - ey < bounds[1] or cy + ey > bounds[3]:
        return -2
    return box_hits(cx, cy, c, s, hl, hw, obs)


@_jit
def first_hit(poses, infl, car, obs, bounds):
    """Index of the first of ``poses`` (N, >=3 columns x, y, yaw) whose footprint grown by
    ``infl[i]`` hits an obstacle or leaves ``bounds``; -1 when all are free."""
    for i in range(poses.shape[0]):
        if pose_hits(poses[i, 0], poses[i, 1], poses[i, 2], car, infl[i], obs, bounds) != -1:
            return i
    return -1


@_jit
def path_inflation(path, margin, length, width, rear_overhang):
    """Per-sample growth ``margin + sweep`` (N,) for a dense path (N, 5: x, y, yaw, dir, curvature):
    the sweep term covers the motion to each neighbour sample (the larger of the two gaps)."""
    n = path.shape[0]
    out = np.empty(n)
    a = body_reach(length, rear_overhang)
    w2 = width / 2.0
    for i in range(n):
        best = 0.0
        for j in (i - 1, i + 1):
            if 0 <= j < n:
                ds = math.hypot(path[j, 0] - path[i, 0], path[j, 1] - path[i, 1])
                lo = min(i, j)
                k = abs(path[lo + 1, 4])
                # chord ds <= arc; use the arc from the yaw change when turning
                dth = abs(path[j, 2] - path[i, 2])
                dth = min(dth, 2 * math.pi - dth)
                arc = max(ds, dth / k) if k > 1e-9 else ds
                v = sweep_half_arc(arc, k, a, w2)
                if v > best:
                    best = v
        out[i] = margin + best
    return out


def path_collision_free(path: np.ndarray, car: np.ndarray, obs: np.ndarray, bounds: np.ndarray,
                        vehicle_dims: tuple[float, float, float], margin: float = 0.0) -> bool:
    """True when the whole swept area of ``path`` (N, 5) clears every obstacle by ``margin``."""
    L, W, ro = vehicle_dims
    infl = path_inflation(np.ascontiguousarray(path, dtype=np.float64), float(margin), L, W, ro)
    return first_hit(np.ascontiguousarray(path, dtype=np.float64), infl, car, obs, bounds) == -1


def grow_obstacles(obs: np.ndarray, amount) -> np.ndarray:
    """Obstacle rows grown by ``amount`` metres on every side (scalar or (M,)); growing the
    obstacle rectangle contains its Minkowski sum with a disc, so a check against the grown rows
    keeps at least ``amount`` of clearance."""
    out = np.array(obs, dtype=np.float64, copy=True)
    a = np.broadcast_to(np.asarray(amount, dtype=np.float64), (len(out),))
    out[:, 4] += a
    out[:, 5] += a
    out[:, 6] = np.hypot(out[:, 4], out[:, 5])
    return out


@_jit
def clearances(x, y, yaw, car, obs):
    """Distance [m] from the car footprint at ``(x, y, yaw)`` to each obstacle row: (M,)."""
    out = np.empty(obs.shape[0])
    for i in range(obs.shape[0]):
        out[i] = clearance(x, y, yaw, car, obs[i:i + 1])
    return out


@_jit
def clearance(x, y, yaw, car, obs):
    """Smallest distance [m] from the car footprint at ``(x, y, yaw)`` to any obstacle rectangle
    (0 when overlapping), by corner-to-edge distances of the two convex polygons."""
    c = math.cos(yaw)
    s = math.sin(yaw)
    cx = x + car[2] * c
    cy = y + car[2] * s
    ego = _corners(cx, cy, c, s, car[0], car[1])
    best = np.inf
    for i in range(obs.shape[0]):
        tx = obs[i, 0] - cx
        ty = obs[i, 1] - cy
        if math.sqrt(tx * tx + ty * ty) - obs[i, 6] - math.sqrt(car[0] ** 2 + car[1] ** 2) > best:
            continue
        if box_hits(cx, cy, c, s, car[0], car[1], obs[i:i + 1]) == 0:
            return 0.0
        oc = _corners(obs[i, 0], obs[i, 1], obs[i, 2], obs[i, 3], obs[i, 4], obs[i, 5])
        d = min(_poly_dist(ego, oc), _poly_dist(oc, ego))
        if d < best:
            best = d
    return best


@_jit
def _corners(cx, cy, c, s, hl, hw):
    out = np.empty((4, 2))
    k = 0
    for a, b in ((hl, hw), (-hl, hw), (-hl, -hw), (hl, -hw)):
        out[k, 0] = cx + c * a - s * b
        out[k, 1] = cy + s * a + c * b
        k += 1
    return out


@_jit
def _poly_dist(p, q):
    """Smallest distance from the corners of ``p`` to the edges of ``q`` (both (4, 2))."""
    best = np.inf
    for i in range(4):
        for j in range(4):
            ax, ay = q[j, 0], q[j, 1]
            bx, by = q[(j + 1) % 4, 0], q[(j + 1) % 4, 1]
            ex, ey = bx - ax, by - ay
            t = ((p[i, 0] - ax) * ex + (p[i, 1] - ay) * ey) / (ex * ex + ey * ey)
            t = min(1.0, max(0.0, t))
            d = math.hypot(p[i, 0] - ax - t * ex, p[i, 1] - ay - t * ey)
            if d < best:
                best = d
    return best
