"""Compiled inner loops of the Hybrid A* planner (numba): node expansion and analytic shots.

Everything here works on plain float64 arrays in ``map`` (metres, radians); see
:mod:`datagen.planning.collision` for the obstacle and car rows and :mod:`datagen.planning.hybrid_astar` for the
search that calls these.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from datagen.planning.collision import body_reach, pose_hits, sweep_half_arc
from datagen.planning.heuristics import holo_lookup
from datagen.planning.reeds_shepp import LEFT, MAX_CANDIDATES, NOP, RIGHT, WORDS, rs_candidates, rs_length, rs_sample

_jit = nb.njit(cache=True, nogil=True)
_KEY_OFF = 1 << 14


def build_primitives(step: float, ds: float, steers: np.ndarray, wheelbase: float):
    """Motion primitives in the parent's frame.

    Returns ``local`` (P, S, 3) rear-axle samples every ``step / S <= ds`` metres of arc (the last
    one is the primitive's end), ``direction`` (P,) +1/-1, ``steer`` (P,) [rad], ``curvature``
    (P,) [1/m], for P = 2 * len(steers) primitives (forward ones first).
    """
    n_s = max(1, int(math.ceil(step / ds - 1e-9)))
    s = np.arange(1, n_s + 1) * (step / n_s)
    local, dirs, st, curv = [], [], [], []
    for d in (1.0, -1.0):
        for delta in steers:
            k = math.tan(delta) / wheelbase
            arc = d * s
            if abs(k) < 1e-12:
                pts = np.column_stack([arc, np.zeros_like(arc), np.zeros_like(arc)])
            else:
                th = arc * k
                pts = np.column_stack([np.sin(th) / k, (1 - np.cos(th)) / k, th])
            local.append(pts)
            dirs.append(d)
            st.append(delta)
            curv.append(k)
    return np.asarray(local), np.asarray(dirs), np.asarray(st), np.asarray(curv)


@_jit
def state_key(x, y, yaw, d, xy_res, yaw_res, n_yaw):
    """Integer key of the discrete cell (x, y, yaw, direction) of a continuous pose."""
    ix = int(math.floor(x / xy_res)) + _KEY_OFF
    iy = int(math.floor(y / xy_res)) + _KEY_OFF
    a = yaw - 2.0 * math.pi * math.floor(yaw / (2.0 * math.pi))
    ia = int(math.floor(a / yaw_res + 0.5)) % n_yaw
    return ((ix * (2 * _KEY_OFF) + iy) * n_yaw + ia) * 2 + (1 if d > 0 else 0)


@_jit
def expand(pose, local, prim_dir, prim_infl, car, obs, bounds, goal, radius, hdist, hox, hoy, hres,
           xy_res, yaw_res, n_yaw):
    """Apply every primitive at ``pose``: returns ``ends`` (P, 3), ``ok`` (P,) collision-free
    (every sample's footprint grown by ``prim_infl[p]``, see :mod:`datagen.planning.collision`),
    ``h`` (P,) ``max(Reeds-Shepp length, holonomic distance)`` [m] (inf if unreachable) and the
    discrete ``keys`` (P,)."""
    P, S = local.shape[0], local.shape[1]
    c = math.cos(pose[2])
    s = math.sin(pose[2])
    ends = np.empty((P, 3))
    ok = np.zeros(P, np.bool_)
    h = np.full(P, np.inf)
    keys = np.zeros(P, np.int64)
    for p in range(P):
        free = True
        for i in range(S):
            lx, ly, lt = local[p, i, 0], local[p, i, 1], local[p, i, 2]
            x = pose[0] + c * lx - s * ly
            y = pose[1] + s * lx + c * ly
            t = pose[2] + lt
            if pose_hits(x, y, t, car, prim_infl[p], obs, bounds) != -1:
                free = False
                break
        lx, ly, lt = local[p, S - 1, 0], local[p, S - 1, 1], local[p, S - 1, 2]
        ends[p, 0] = pose[0] + c * lx - s * ly
        ends[p, 1] = pose[1] + s * lx + c * ly
        ends[p, 2] = pose[2] + lt
        if not free:
            continue
        hh = holo_lookup(hdist, hox, hoy, hres, ends[p, 0], ends[p, 1])
        if not math.isfinite(hh):
            continue
        ok[p] = True
        h[p] = max(hh, rs_length(ends[p], goal, radius))
        keys[p] = state_key(ends[p, 0], ends[p, 1], ends[p, 2], prim_dir[p], xy_res, yaw_res, n_yaw)
    return ends, ok, h, keys


@_jit
def word_cost(word, lens, prev_dir, prev_steer_frac, reverse_cost, switch_cost, steer_cost, steer_change_cost):
    """Planner cost of one Reeds-Shepp word taken after a motion in ``prev_dir`` (0: none yet)
    with steering ``prev_steer_frac`` (fraction of the planner's lock, signed)."""
    cost = 0.0
    d0 = prev_dir
    s0 = prev_steer_frac
    for j in range(5):
        typ = WORDS[word, j]
        L = lens[j]
        if typ == NOP or abs(L) < 1e-9:
            continue
        d = 1.0 if L > 0 else -1.0
        sf = 1.0 if typ == LEFT else (-1.0 if typ == RIGHT else 0.0)
        cost += abs(L) * (reverse_cost if d < 0 else 1.0) + steer_cost * abs(sf) * abs(L)
        if d0 != 0.0 and d != d0:
            cost += switch_cost
        cost += steer_change_cost * abs(sf - s0)
        d0 = d
        s0 = sf
    return cost


@_jit
def best_shot(pose, prev_dir, prev_steer_frac, goal, radius, costs, car, obs, bounds, margin, ds, dims,
              max_checks):
    """Cheapest collision-free Reeds-Shepp word from ``pose`` to ``goal``.

    ``costs`` = (reverse_cost, switch_cost, steer_cost, steer_change_cost). Candidates are sorted by
    :func:`word_cost` and the ``max_checks`` cheapest are checked densely (spacing <= ``ds``, each
    sample grown by ``margin`` + the swept-area term). Returns ``(samples (K, 5), cost)`` or an
    empty (0, 5) array and ``inf``.
    """
    words = np.empty(MAX_CANDIDATES, np.int64)
    lens = np.empty((MAX_CANDIDATES, 5))
    n = rs_candidates(pose, goal, radius, words, lens)
    cst = np.empty(n)
    for i in range(n):
        cst[i] = word_cost(words[i], lens[i], prev_dir, prev_steer_frac, costs[0], costs[1], costs[2], costs[3])
    order = np.argsort(cst)
    a = body_reach(dims[0], dims[2])
    w2 = dims[1] / 2.0
    for r in range(min(n, max_checks)):
        i = order[r]
        smp = rs_sample(pose, radius, words[i], lens[i], ds)
        free = True
        for q in range(smp.shape[0]):
            infl = margin + sweep_half_arc(ds, smp[q, 4], a, w2)
            if pose_hits(smp[q, 0], smp[q, 1], smp[q, 2], car, infl, obs, bounds) != -1:
                free = False
                break
        if free:
            return smp, cst[i]
    return np.empty((0, 5)), np.inf
