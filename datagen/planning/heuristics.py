"""Hybrid A* heuristics: holonomic-with-obstacles distance (2D Dijkstra) and Reeds-Shepp length.

**Holonomic with obstacles.** The rear-axle point of a collision-free car is at least
``r0 = min(width / 2, rear_overhang)`` from every obstacle (the axle lies inside the body at least
that far from its outline). The grid marks a cell blocked when its centre is closer than
``r0 - res / sqrt(2)`` to an obstacle rectangle (or the bounds): any collision-free rear-axle
position then lies in a free cell, and any collision-free motion visits a chain of 8-connected
free cells. Dijkstra from the goal cell gives the distance-to-go of every cell (metres);
unreachable cells are ``inf`` (a node there can never reach the goal, so it is pruned). The grid
covers a window around the goal and start; outside it the value is 0 (the Reeds-Shepp term still
applies). Maps are cached per (obstacles, goal, window, resolution), so the 33 spawns of a task,
which share lot and goal, build it once.

**Reeds-Shepp without obstacles.** :func:`datagen.planning.reeds_shepp.rs_length` at the planner's turning
radius. The planner uses ``max`` of the two.
"""

from __future__ import annotations

import hashlib
import heapq
import math
from collections import OrderedDict
from dataclasses import dataclass

import numba as nb
import numpy as np

_jit = nb.njit(cache=True, nogil=True)


@dataclass(frozen=True)
class HoloMap:
    """Distance-to-goal grid. ``dist[ix, iy]`` [m] for cell centres ``origin + (i + 0.5) * res``
    in ``map``; ``inf`` where blocked or unreachable."""

    origin: tuple[float, float]
    res: float
    dist: np.ndarray  # (nx, ny) float64

    def lookup(self, x: float, y: float) -> float:
        return float(holo_lookup(self.dist, self.origin[0], self.origin[1], self.res, x, y))


@_jit
def holo_lookup(dist, ox, oy, res, x, y):
    """Grid distance at map point ``(x, y)``: the cell's value minus one cell (so the discrete
    end effects never overestimate), 0 outside the window, ``inf`` in a blocked cell."""
    ix = int(math.floor((x - ox) / res))
    iy = int(math.floor((y - oy) / res))
    if ix < 0 or iy < 0 or ix >= dist.shape[0] or iy >= dist.shape[1]:
        return 0.0
    d = dist[ix, iy]
    return max(0.0, d - res)


@_jit
def _blocked_grid(nx, ny, ox, oy, res, obs, r, bounds):
    blocked = np.zeros((nx, ny), np.bool_)
    for ix in range(nx):
        x = ox + (ix + 0.5) * res
        for iy in range(ny):
            y = oy + (iy + 0.5) * res
            if x - bounds[0] < r or bounds[2] - x < r or y - bounds[1] < r or bounds[3] - y < r:
                blocked[ix, iy] = True
    for k in range(obs.shape[0]):
        cx, cy, c, s, hl, hw, br = obs[k, 0], obs[k, 1], obs[k, 2], obs[k, 3], obs[k, 4], obs[k, 5], obs[k, 6]
        ext = br + r
        i0 = max(0, int(math.floor((cx - ext - ox) / res)))
        i1 = min(nx - 1, int(math.floor((cx + ext - ox) / res)))
        j0 = max(0, int(math.floor((cy - ext - oy) / res)))
        j1 = min(ny - 1, int(math.floor((cy + ext - oy) / res)))
        for ix in range(i0, i1 + 1):
            x = ox + (ix + 0.5) * res - cx
            for iy in range(j0, j1 + 1):
                y = oy + (iy + 0.5) * res - cy
                u = abs(c * x + s * y) - hl
                v = abs(-s * x + c * y) - hw
                du = max(u, 0.0)
                dv = max(v, 0.0)
                if du * du + dv * dv < r * r:
                    blocked[ix, iy] = True
    return blocked


@_jit
def _dijkstra(blocked, gx, gy, res):
    nx, ny = blocked.shape
    dist = np.full((nx, ny), np.inf)
    if gx < 0 or gy < 0 or gx >= nx or gy >= ny or blocked[gx, gy]:
        return dist
    dist[gx, gy] = 0.0
    heap = [(0.0, gx * ny + gy)]
    diag = res * math.sqrt(2.0)
    while len(heap) > 0:
        d, k = heapq.heappop(heap)
        ix = k // ny
        iy = k - ix * ny
        if d > dist[ix, iy]:
            continue
        for dx in (-1, 0, 1):
            for dy in (-1, 0, 1):
                if dx == 0 and dy == 0:
                    continue
                jx = ix + dx
                jy = iy + dy
                if jx < 0 or jy < 0 or jx >= nx or jy >= ny or blocked[jx, jy]:
                    continue
                if dx != 0 and dy != 0 and (blocked[ix + dx, iy] or blocked[ix, iy + dy]):
                    continue  # no corner cutting
                nd = d + (diag if dx != 0 and dy != 0 else res)
                if nd < dist[jx, jy]:
                    dist[jx, jy] = nd
                    heapq.heappush(heap, (nd, jx * ny + jy))
    return dist


_CACHE: OrderedDict = OrderedDict()
_CACHE_SIZE = 64


def holonomic_map(obs: np.ndarray, bounds: np.ndarray, goal_xy, window: tuple[float, float, float, float],
                  res: float, r0: float) -> HoloMap:
    """Build (or fetch from the cache) the distance-to-goal grid over ``window`` (x0, y0, x1, y1).

    ``obs`` are packed obstacle rows (:func:`datagen.planning.collision.pack_obstacles`), ``r0`` the
    clearance of the rear-axle point (see the module docstring), ``res`` the cell size [m].
    """
    x0, y0, x1, y1 = (float(v) for v in window)
    # snap the window to the resolution grid so nearby windows share cells
    x0 = math.floor(x0 / res) * res
    y0 = math.floor(y0 / res) * res
    nx = max(1, int(math.ceil((x1 - x0) / res)))
    ny = max(1, int(math.ceil((y1 - y0) / res)))
    key = (hashlib.blake2b(obs.tobytes() + np.asarray(bounds, float).tobytes(), digest_size=16).digest(),
           round(float(goal_xy[0]), 4), round(float(goal_xy[1]), 4), x0, y0, nx, ny, res, round(r0, 6))
    hit = _CACHE.get(key)
    if hit is not None:
        _CACHE.move_to_end(key)
        return hit
    r = max(0.0, r0 - res / math.sqrt(2.0))
    blocked = _blocked_grid(nx, ny, x0, y0, res, obs, r, np.asarray(bounds, dtype=np.float64))
    gx = int(math.floor((goal_xy[0] - x0) / res))
    gy = int(math.floor((goal_xy[1] - y0) / res))
    dist = _dijkstra(blocked, gx, gy, res)
    hm = HoloMap((x0, y0), res, dist)
    _CACHE[key] = hm
    if len(_CACHE) > _CACHE_SIZE:
        _CACHE.popitem(last=False)
    return hm


def clear_cache() -> None:
    """Forget every cached map (benchmarks use it to time cold solves)."""
    _CACHE.clear()
