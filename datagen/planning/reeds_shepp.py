"""Reeds-Shepp curves: every candidate word between two poses, compiled with numba.

Why our own implementation (measured by ``bench/bench_planning.py --rs``, one core):

* OMPL 2.0.1 (``ompl.base.ReedsSheppStateSpace``) is C++ and fast for the *distance* (a few
  microseconds through the Python binding) but it only returns the single shortest word, and
  reading the path back through the binding costs much more than the distance;
* ``rsplan`` is pure Python (~300 us a path) and also returns one path;
* this module enumerates *all* valid words of the five families (CSC, CCC, CCCC, CCSC, CCSCC;
  up to 44 candidates, the formulas of Reeds & Shepp 1990 as corrected in OMPL's
  ``ReedsSheppStateSpace.cpp``) in ~2-4 us. The planner ranks those by *its own* cost (reverse
  and gear-switch penalties, the drivers' preferences) and collision-checks several of them, so a
  blocked shortest word does not end an analytic expansion. Its shortest length agrees with
  OMPL's distance to 1e-9 (``tests/test_planner_reeds_shepp.py``).

Conventions: poses are ``(x, y, yaw)`` [m, m, rad]; a word is 5 segment types
(``LEFT``, ``STRAIGHT``, ``RIGHT`` or ``NOP``) and 5 signed lengths in units of the turning radius
(positive: forward, negative: reverse).
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

NOP, LEFT, STRAIGHT, RIGHT = 0, 1, 2, 3
MAX_CANDIDATES = 48
_ZERO = 10 * np.finfo(float).eps
_PI = math.pi
_HALF_PI = 0.5 * math.pi

# segment types of the 18 words (OMPL's table)
WORDS = np.array([
    [LEFT, RIGHT, LEFT, NOP, NOP], [RIGHT, LEFT, RIGHT, NOP, NOP],
    [LEFT, RIGHT, LEFT, RIGHT, NOP], [RIGHT, LEFT, RIGHT, LEFT, NOP],
    [LEFT, RIGHT, STRAIGHT, LEFT, NOP], [RIGHT, LEFT, STRAIGHT, RIGHT, NOP],
    [LEFT, STRAIGHT, RIGHT, LEFT, NOP], [RIGHT, STRAIGHT, LEFT, RIGHT, NOP],
    [LEFT, RIGHT, STRAIGHT, RIGHT, NOP], [RIGHT, LEFT, STRAIGHT, LEFT, NOP],
    [RIGHT, STRAIGHT, RIGHT, LEFT, NOP], [LEFT, STRAIGHT, LEFT, RIGHT, NOP],
    [LEFT, STRAIGHT, RIGHT, NOP, NOP], [RIGHT, STRAIGHT, LEFT, NOP, NOP],
    [LEFT, STRAIGHT, LEFT, NOP, NOP], [RIGHT, STRAIGHT, RIGHT, NOP, NOP],
    [LEFT, RIGHT, STRAIGHT, LEFT, RIGHT], [RIGHT, LEFT, STRAIGHT, RIGHT, LEFT],
], dtype=np.int8)

_jit = nb.njit(cache=True, fastmath=False, nogil=True)


@_jit
def _mod2pi(x):
    v = x - 2.0 * _PI * math.trunc(x / (2.0 * _PI))
    if v < -_PI:
        v += 2.0 * _PI
    elif v > _PI:
        v -= 2.0 * _PI
    return v


@_jit
def _polar(x, y):
    return math.sqrt(x * x + y * y), math.atan2(y, x)


@_jit
def _tau_omega(u, v, xi, eta, phi):
    delta = _mod2pi(u - v)
    a = math.sin(u) - math.sin(delta)
    b = math.cos(u) - math.cos(delta) - 1.0
    t1 = math.atan2(eta * a - xi * b, xi * a + eta * b)
    t2 = 2.0 * (math.cos(delta) - math.cos(v) - math.cos(u)) + 3.0
    tau = _mod2pi(t1 + _PI) if t2 < 0 else _mod2pi(t1)
    omega = _mod2pi(tau - u + v - phi)
    return tau, omega


# Each base formula returns (ok, t, u, v).
@_jit
def _LpSpLp(x, y, phi):  # 8.1
    u, t = _polar(x - math.sin(phi), y - 1.0 + math.cos(phi))
    if t >= -_ZERO:
        v = _mod2pi(phi - t)
        if v >= -_ZERO:
            return True, t, u, v
    return False, 0.0, 0.0, 0.0


@_jit
def _LpSpRp(x, y, phi):  # 8.2
    u1, t1 = _polar(x + math.sin(phi), y - 1.0 - math.cos(phi))
    u1 = u1 * u1
    if u1 >= 4.0:
        u = math.sqrt(u1 - 4.0)
        theta = math.atan2(2.0, u)
        t = _mod2pi(t1 + theta)
        v = _mod2pi(t - phi)
        if t >= -_ZERO and v >= -_ZERO:
            return True, t, u, v
    return False, 0.0, 0.0, 0.0


@_jit
def _LpRmL(x, y, phi):  # 8.3 / 8.4
    xi = x - math.sin(phi)
    eta = y - 1.0 + math.cos(phi)
    u1, theta = _polar(xi, eta)
    if u1 <= 4.0:
        u = -2.0 * math.asin(0.25 * u1)
        t = _mod2pi(theta + 0.5 * u + _PI)
        v = _mod2pi(phi - t + u)
        if t >= -_ZERO and u <= _ZERO:
            return True, t, u, v
    return False, 0.0, 0.0, 0.0


@_jit
def _LpRupLumRm(x, y, phi):  # 8.7
    xi = x + math.sin(phi)
    eta = y - 1.0 - math.cos(phi)
    rho = 0.25 * (2.0 + math.sqrt(xi * xi + eta * eta))
    if rho <= 1.0:
        u = math.acos(rho)
        t, v = _tau_omega(u, -u, xi, eta, phi)
        if t >= -_ZERO and v <= _ZERO:
            return True, t, u, v
    return False, 0.0, 0.0, 0.0


@_jit
def _LpRumLumRp(x, y, phi):  # 8.8
    xi = x + math.sin(phi)
    eta = y - 1.0 - math.cos(phi)
    rho = (20.0 - xi * xi - eta * eta) / 16.0
    if 0.0 <= rho <= 1.0:
        u = -math.acos(rho)
        if u >= -0.5 * _PI:
            t, v = _tau_omega(u, u, xi, eta, phi)
            if t >= -_ZERO and v >= -_ZERO:
                return True, t, u, v
    return False, 0.0, 0.0, 0.0


@_jit
def _LpRmSmLm(x, y, phi):  # 8.9
    xi = x - math.sin(phi)
    eta = y - 1.0 + math.cos(phi)
    rho, theta = _polar(xi, eta)
    if rho >= 2.0:
        r = math.sqrt(rho * rho - 4.0)
        u = 2.0 - r
        t = _mod2pi(theta + math.atan2(r, -2.0))
        v = _mod2pi(phi - 0.5 * _PI - t)
        if t >= -_ZERO and u <= _ZERO and v <= _ZERO:
            return True, t, u, v
    return False, 0.0, 0.0, 0.0


@_jit
def _LpRmSmRm(x, y, phi):  # 8.10
    xi = x + math.sin(phi)
    eta = y - 1.0 - math.cos(phi)
    rho, theta = _polar(-eta, xi)
    if rho >= 2.0:
        t = theta
        u = 2.0 - rho
        v = _mod2pi(t + 0.5 * _PI - phi)
        if t >= -_ZERO and u <= _ZERO and v <= _ZERO:
            return True, t, u, v
    return False, 0.0, 0.0, 0.0


@_jit
def _LpRmSLmRp(x, y, phi):  # 8.11
    xi = x + math.sin(phi)
    eta = y - 1.0 - math.cos(phi)
    rho, theta = _polar(xi, eta)
    if rho >= 2.0:
        u = 4.0 - math.sqrt(rho * rho - 4.0)
        if u <= _ZERO:
            t = _mod2pi(math.atan2((4.0 - u) * xi - 2.0 * eta, -2.0 * xi + (u - 4.0) * eta))
            v = _mod2pi(t - phi)
            if t >= -_ZERO and v >= -_ZERO:
                return True, t, u, v
    return False, 0.0, 0.0, 0.0


@_jit
def _put(words, lens, n, w, a, b, c, d, e):
    words[n] = w
    lens[n, 0] = a
    lens[n, 1] = b
    lens[n, 2] = c
    lens[n, 3] = d
    lens[n, 4] = e
    return n + 1


@_jit
def _formula(k, x, y, phi):
    if k == 0:
        return _LpSpLp(x, y, phi)
    if k == 1:
        return _LpSpRp(x, y, phi)
    if k == 2:
        return _LpRmL(x, y, phi)
    if k == 3:
        return _LpRupLumRm(x, y, phi)
    if k == 4:
        return _LpRumLumRp(x, y, phi)
    if k == 5:
        return _LpRmSmLm(x, y, phi)
    if k == 6:
        return _LpRmSmRm(x, y, phi)
    return _LpRmSLmRp(x, y, phi)


@_jit
def rs_words_unit(x, y, phi, words, lens):
    """All valid words from the origin to ``(x, y, phi)`` for a unit turning radius.

    Writes word indices (rows of ``WORDS``) into ``words`` (int64, >= MAX_CANDIDATES) and signed
    segment lengths into ``lens`` (MAX_CANDIDATES, 5); returns the number of candidates.
    """
    n = 0
    xb = x * math.cos(phi) + y * math.sin(phi)
    yb = x * math.sin(phi) - y * math.cos(phi)
    hp = _HALF_PI
    # k: formula, base word index, reflected word index, layout code
    for k, w0, w1 in ((0, 14, 15), (1, 12, 13), (2, 0, 1), (3, 2, 3), (4, 2, 3), (5, 4, 5), (6, 8, 9), (7, 16, 17)):
        for flip in range(4):
            sx = -1.0 if (flip == 1 or flip == 3) else 1.0  # timeflip negates x and phi
            ry = -1.0 if flip >= 2 else 1.0  # reflect negates y and phi
            sg = sx  # lengths change sign under timeflip
            w = w0 if flip < 2 else w1
            ok, t, u, v = _formula(k, sx * x, ry * y, sx * ry * phi)
            if ok:
                if k <= 2:
                    n = _put(words, lens, n, w, sg * t, sg * u, sg * v, 0.0, 0.0)
                elif k == 3:
                    n = _put(words, lens, n, w, sg * t, sg * u, -sg * u, sg * v, 0.0)
                elif k == 4:
                    n = _put(words, lens, n, w, sg * t, sg * u, sg * u, sg * v, 0.0)
                elif k <= 6:
                    n = _put(words, lens, n, w, sg * t, -sg * hp, sg * u, sg * v, 0.0)
                else:
                    n = _put(words, lens, n, w, sg * t, -sg * hp, sg * u, -sg * hp, sg * v)
            # the "backwards" variants of CCC and CCSC (time-reversed words)
            if k == 2 or k == 5 or k == 6:
                ok, t, u, v = _formula(k, sx * xb, ry * yb, sx * ry * phi)
                if ok:
                    if k == 2:
                        n = _put(words, lens, n, w, sg * v, sg * u, sg * t, 0.0, 0.0)
                    else:
                        wb = (6 if k == 5 else 10) + (0 if flip < 2 else 1)
                        n = _put(words, lens, n, wb, sg * v, sg * u, -sg * hp, sg * t, 0.0)
    return n


@_jit
def rs_candidates(start, goal, radius, words, lens):
    """All words from ``start`` to ``goal`` (map poses, metres) for turning ``radius``.

    Fills ``words``/``lens`` (lengths in metres, signed) and returns the candidate count.
    """
    dx = goal[0] - start[0]
    dy = goal[1] - start[1]
    c = math.cos(start[2])
    s = math.sin(start[2])
    x = (c * dx + s * dy) / radius
    y = (-s * dx + c * dy) / radius
    n = rs_words_unit(x, y, goal[2] - start[2], words, lens)
    for i in range(n):
        for j in range(5):
            lens[i, j] *= radius
    return n


@_jit
def rs_length(start, goal, radius):
    """Length [m] of the shortest Reeds-Shepp path (inf if none, which does not happen)."""
    words = np.empty(MAX_CANDIDATES, np.int64)
    lens = np.empty((MAX_CANDIDATES, 5))
    n = rs_candidates(start, goal, radius, words, lens)
    best = np.inf
    for i in range(n):
        s = 0.0
        for j in range(5):
            s += abs(lens[i, j])
        if s < best:
            best = s
    return best


@_jit
def rs_lengths_batch(starts, goal, radius):
    """Shortest Reeds-Shepp length [m] from each of ``starts`` (N, 3) to ``goal`` (3,): (N,)."""
    out = np.empty(starts.shape[0])
    for i in range(starts.shape[0]):
        out[i] = rs_length(starts[i], goal, radius)
    return out


@_jit
def rs_sample(start, radius, word, seg_lens, step):
    """Dense samples along one word from ``start``: ``(K, 5)`` rows ``x, y, yaw, direction,
    curvature`` (direction +1 forward / -1 reverse, signed curvature 1/m), spacing <= ``step``
    metres of arc; the first row is the start, the last the word's end point."""
    n_tot = 1
    for j in range(5):
        if WORDS[word, j] != NOP and abs(seg_lens[j]) > 1e-12:
            n_tot += max(1, int(math.ceil(abs(seg_lens[j]) / step - 1e-9)))
    out = np.empty((n_tot, 5))
    x, y, th = start[0], start[1], start[2]
    out[0, 0], out[0, 1], out[0, 2] = x, y, th
    first_dir = 0.0
    first_k = 0.0
    k = 1
    for j in range(5):
        typ = WORDS[word, j]
        L = seg_lens[j]
        if typ == NOP or abs(L) <= 1e-12:
            continue
        m = max(1, int(math.ceil(abs(L) / step - 1e-9)))
        d = 1.0 if L > 0 else -1.0
        curv = 0.0
        if typ == LEFT:
            curv = 1.0 / radius
        elif typ == RIGHT:
            curv = -1.0 / radius
        if first_dir == 0.0:
            first_dir, first_k = d, curv
        x0, y0, th0 = x, y, th
        for i in range(1, m + 1):
            s = L * i / m
            if typ == STRAIGHT:
                xi = x0 + s * math.cos(th0)
                yi = y0 + s * math.sin(th0)
                ti = th0
            else:
                ti = th0 + s * curv
                xi = x0 + (math.sin(ti) - math.sin(th0)) / curv
                yi = y0 - (math.cos(ti) - math.cos(th0)) / curv
            out[k, 0], out[k, 1], out[k, 2], out[k, 3], out[k, 4] = xi, yi, ti, d, curv
            k += 1
        x, y, th = out[k - 1, 0], out[k - 1, 1], out[k - 1, 2]
    out[0, 3], out[0, 4] = first_dir, first_k
    return out


def shortest_path(start, goal, radius: float, step: float = 0.05) -> np.ndarray:
    """Convenience: dense samples ``(K, 5)`` (see :func:`rs_sample`) of the shortest word."""
    start = np.asarray(start, dtype=float)
    goal = np.asarray(goal, dtype=float)
    words = np.empty(MAX_CANDIDATES, np.int64)
    lens = np.empty((MAX_CANDIDATES, 5))
    n = rs_candidates(start, goal, float(radius), words, lens)
    tot = np.abs(lens[:n]).sum(axis=1)
    i = int(np.argmin(tot))
    return rs_sample(start, float(radius), int(words[i]), lens[i].copy(), float(step))


def all_words(start, goal, radius: float) -> tuple[np.ndarray, np.ndarray]:
    """Every candidate word: ``(word indices (n,), signed segment lengths in metres (n, 5))``."""
    words = np.empty(MAX_CANDIDATES, np.int64)
    lens = np.empty((MAX_CANDIDATES, 5))
    n = rs_candidates(np.asarray(start, float), np.asarray(goal, float), float(radius), words, lens)
    return words[:n].copy(), lens[:n].copy()
