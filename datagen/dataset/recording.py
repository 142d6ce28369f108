"""From a physics-rate episode to recorded frames and the paper's labels.

Everything here is a pure function of arrays (physics-rate time series of one episode):

* frames: every ``physics_hz / record_hz``-th physics step from t = 0 (5 Hz by default);
* motion label per sample: +1 forward if v > 0.05 m/s, -1 reverse if v < -0.05 m/s, else 0;
* ``gear_clean``: the engaged gear with neutral/park transients removed (a run of N or P between
  two driving gears takes the next driving gear; before the first driving gear it takes that gear,
  after the last one that gear), so D -> N -> R is one shift and a pass through N is no extra shot;
* the valid slice: from the first physics step whose throttle produces acceleration (throttle > 0
  and the speed's magnitude grows in the engaged driving gear's direction) to the full stop at the
  end (the first step of the final standstill, |v| <= 1e-3 m/s from there on);
* gear shifts: changes of ``gear_clean`` between D and R inside the slice; shots = shifts + 1;
* slice statistics (the definition that makes the paper's filtering table self-consistent, see
  ``data_schema.md``): slice length in *statistics frames* -- ticks of a 10 Hz clock
  (:data:`STATS_HZ`, 0.1 s, the simulator tick; the recorded frames stay at 5 Hz) from the
  slice's start to its end, both included; trajectory length [m] (rear-axle path length over the
  slice at physics rate); average speed [km/h] = trajectory length / slice duration (every frame
  of the slice, pauses included).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from parksim.vehicle import MOTION_THRESHOLD, Gear

STANDSTILL = 1e-3  # m/s: |v| at or below this is "speed zero" for the end of the slice
THROTTLE_EPS = 1e-3
STATS_HZ = 10.0  # Hz: the clock the slice length is counted in (the paper's table fits 0.1 s frames, not 5 Hz)
GEAR_P, GEAR_R, GEAR_N, GEAR_D = (int(g) for g in (Gear.P, Gear.R, Gear.N, Gear.D))


def frame_steps(n_steps: int, physics_hz: float, record_hz: float) -> np.ndarray:
    """Physics-step indices of the recorded frames: 0, k, 2k, ... < ``n_steps`` with
    ``k = physics_hz / record_hz`` (which must be a whole number)."""
    ratio = physics_hz / record_hz
    k = int(round(ratio))
    if k < 1 or abs(ratio - k) > 1e-9:
        raise ValueError(f"record_hz {record_hz} must divide physics_hz {physics_hz}")
    return np.arange(0, n_steps, k)


def motion_labels(v: np.ndarray, threshold: float = MOTION_THRESHOLD) -> np.ndarray:
    """(N,) int8: +1 where v > threshold, -1 where v < -threshold, 0 otherwise."""
    v = np.asarray(v, dtype=float)
    return np.where(v > threshold, 1, np.where(v < -threshold, -1, 0)).astype(np.int8)


def clean_gears(gear: np.ndarray) -> np.ndarray:
    """(N,) int8 gears with every N/P run replaced by the next driving gear (D or R), or by the
    previous one after the last driving gear. An episode that never engages D or R stays as is."""
    g = np.asarray(gear, dtype=np.int8).copy()
    driving = (g == GEAR_D) | (g == GEAR_R)
    if not driving.any():
        return g
    idx = np.where(driving, np.arange(len(g)), len(g))
    nxt = np.minimum.accumulate(idx[::-1])[::-1]  # index of the next driving sample (or len)
    last = int(np.flatnonzero(driving)[-1])
    nxt = np.where(nxt == len(g), last, nxt)
    return g[nxt]


def valid_slice(v: np.ndarray, throttle: np.ndarray, gear: np.ndarray) -> tuple[int, int]:
    """``(start, end)`` physics-step indices (inclusive) of the valid slice.

    ``v[i]`` is the speed of sample ``i``, ``throttle[i]`` the pedal that brought the car from
    sample ``i - 1`` to ``i`` and ``gear[i]`` the gear engaged at ``i``. ``start``: the first
    ``i`` with throttle > 0 whose speed grew in the gear's direction (``(v[i] - v[i-1]) * dir > 0``). ``end``: the first step of the final standstill
    (``|v| <= 1e-3`` from there on), or the last step if the car never comes to rest. An episode
    without any effective throttle gives ``(0, end)``.
    """
    v = np.asarray(v, dtype=float)
    n = len(v)
    if n == 0:
        raise ValueError("empty episode")
    g = np.asarray(gear)
    direction = np.where(g == GEAR_D, 1.0, np.where(g == GEAR_R, -1.0, 0.0))
    dv = np.diff(v, prepend=0.0)
    ok = (np.asarray(throttle) > THROTTLE_EPS) & (dv * direction > 0)
    start = int(np.argmax(ok)) if ok.any() else 0
    moving = np.flatnonzero(np.abs(v) > STANDSTILL)
    end = n - 1 if not len(moving) else min(int(moving[-1]) + 1, n - 1)
    return start, max(start, end)


def shift_points(gear_clean: np.ndarray, start: int, end: int) -> np.ndarray:
    """Indices ``i`` in ``(start, end]`` where ``gear_clean`` changes between D and R."""
    g = np.asarray(gear_clean)[start:end + 1]
    return start + 1 + np.flatnonzero(g[1:] != g[:-1])


@dataclass(frozen=True)
class SliceStats:
    """The paper's per-episode statistics of the valid slice.

    ``start``/``end``: physics steps (inclusive); ``frame_start``/``frame_end``: recorded frames
    (inclusive) inside it; ``slice_frames``: the slice length in statistics frames (:func:`stats_frames`,
    0.1 s ticks, not the recorded frames: those are ``frame_end - frame_start + 1``); ``duration_s``;
    ``traj_len_m``; ``avg_speed_kmh``; ``gear_shifts`` and ``shots`` (= gear_shifts + 1);
    ``shift_steps`` (physics steps of the shifts).
    """

    start: int
    end: int
    frame_start: int
    frame_end: int
    slice_frames: int
    duration_s: float
    traj_len_m: float
    avg_speed_kmh: float
    gear_shifts: int
    shots: int
    shift_steps: tuple[int, ...]

    def as_dict(self) -> dict:
        d = dict(self.__dict__)
        d["shift_steps"] = list(self.shift_steps)
        return d


def stats_frames(t_start: float, t_end: float, hz: float = STATS_HZ) -> int:
    """Ticks ``k / hz`` (k integer) of the statistics clock in ``[t_start, t_end]`` [s], both ends
    included: the paper's slice length in frames, ``floor(t_end * hz) - ceil(t_start * hz) + 1`` (1e-9 of
    slack on each end). A slice of duration ``T`` [s] gives ``floor(T * hz) + 1`` when ``t_start`` lies on a
    tick or the fractional part of ``t_end * hz`` is smaller than that of ``t_start * hz``, else
    ``floor(T * hz)`` (about ``10 T`` at 10 Hz)."""
    if t_end < t_start:
        raise ValueError("the slice ends before it starts")
    eps = 1e-9
    return int(math.floor(t_end * hz + eps) - math.ceil(t_start * hz - eps) + 1)


def slice_stats(t: np.ndarray, xy: np.ndarray, v: np.ndarray, throttle: np.ndarray, gear: np.ndarray,
                steps: np.ndarray) -> SliceStats:
    """Statistics of an episode's valid slice. ``t`` (M,) [s], ``xy`` (M, 2) rear-axle positions
    [m], ``v`` (M,) [m/s], ``throttle`` (M,), ``gear`` (M,) at physics rate; ``steps`` (N,) the
    physics steps of the recorded frames (:func:`frame_steps`)."""
    start, end = valid_slice(v, throttle, gear)
    gc = clean_gears(gear)
    shifts = shift_points(gc, start, end)
    seg = np.hypot(*np.diff(np.asarray(xy, float)[start:end + 1], axis=0).T) if end > start else np.zeros(0)
    length = float(seg.sum())
    dur = float(t[end] - t[start])
    inside = np.flatnonzero((steps >= start) & (steps <= end))
    f0, f1 = (int(inside[0]), int(inside[-1])) if len(inside) else (0, -1)
    n_stat = stats_frames(float(t[start]), float(t[end]))
    return SliceStats(start, end, f0, f1, n_stat, dur, length, 3.6 * length / dur if dur > 0 else 0.0,
                      int(len(shifts)), int(len(shifts)) + 1, tuple(int(s) for s in shifts))


@dataclass(frozen=True)
class FrameLabels:
    """Per-frame labels (N,): ``motion`` int8 +1/-1/0, ``valid`` bool, ``shot`` (1-based shot
    inside the slice, 0 outside), ``gear_clean`` int8, ``shift`` bool (a shift happened since the
    previous frame, inside the slice)."""

    motion: np.ndarray
    valid: np.ndarray
    shot: np.ndarray
    gear_clean: np.ndarray
    shift: np.ndarray


def frame_labels(v: np.ndarray, gear: np.ndarray, steps: np.ndarray, stats: SliceStats) -> FrameLabels:
    """Labels of the recorded frames at physics ``steps`` (see :func:`slice_stats`)."""
    steps = np.asarray(steps)
    gc = clean_gears(gear)
    valid = (steps >= stats.start) & (steps <= stats.end)
    sp = np.asarray(stats.shift_steps, dtype=int)
    # shots so far at each frame: shifts at or before the frame's step
    shot = np.where(valid, 1 + np.searchsorted(sp, steps, side="right"), 0).astype(np.int16)
    prev = np.concatenate([[-1], steps[:-1]])
    shift = np.array([bool(((sp > a) & (sp <= b)).any()) for a, b in zip(prev, steps)]) & valid
    return FrameLabels(motion_labels(np.asarray(v)[steps]), valid, shot, gc[steps].astype(np.int8), shift)
