"""Path tracking the way a driver's hands and feet do it: steering feedback per direction segment,
a speed profile that comes to rest at each gear-change point, smooth rate-limited pedals and wheel.

**Steering** (both directions; rear-axle reference). With ``e`` the signed lateral offset from the
segment (left of its heading positive), ``th`` the heading error and ``d`` the segment's direction
(+1/-1), the commanded curvature is the rear-wheel feedback law

    k = k_ref * cos(th) / (1 - k_ref * e) - k_th * d * th - k_e * e * sin(th) / th,

which makes ``V = e^2 + th^2 / k_e`` non-increasing for either sign of the speed (Samson's
Lyapunov argument): ``k_ref`` is read ``preview`` seconds ahead to make up for the wheel's rate
limit. The road-wheel angle ``atan(wheelbase * k)`` is clipped to the car's lock (never beyond
30 deg), then passed through the driver's hands: a first-order lag, the driver's wheel-rate
limit and slowly wandering noise (an Ornstein-Uhlenbeck process).

**Speed**: the reference is the smallest of the cruising speed, the speed from which
``BRAKE_SHARE`` of the driver's preferred deceleration stops the car at the stop point (creeping
in at ``stop_speed``; read ``|v| / K_V`` metres ahead, which takes off the lag ``a / K_V`` of the
proportional speed loop on a falling ramp, so the car really is on that curve and fast drivers
do not overshoot), and the speed at which the wheel can keep up with the steering the path will
need within the next metres. Pedals come from :func:`parksim.vehicle.pedals_for_accel` and move
at most ``pedal_rate`` per second.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba as nb
import numpy as np

from datagen.driving.drivers import DriverProfile
from datagen.planning.path import Path
from parksim.config import VehicleConfig
from parksim.geometry import clamp, wrap_angle_f
from parksim.vehicle import VehicleState, pedals_for_accel

K_E = 1.0  # lateral gain [1/m^2] at tracking_gain 1
K_TH = 2.0  # heading gain [1/m] at tracking_gain 1
K_V = 2.5  # speed-loop gain [1/s]
BRAKE_SHARE = 0.7  # the speed profile plans its stops with this share of the driver's preferred deceleration
NOISE_TAU = 1.5  # s, correlation time of the hand noise


@dataclass(frozen=True)
class SegmentRef:
    """One direction segment of a path: ``poses`` (K, 3) [m, m, rad, yaw unwrapped], ``s`` (K,)
    arc length from the segment start [m], ``steer`` (K,) road-wheel angle of the path's curvature
    [rad], ``curvature`` (K,) [1/m], ``direction`` +1/-1."""

    poses: np.ndarray
    s: np.ndarray
    curvature: np.ndarray
    steer: np.ndarray
    direction: int

    @classmethod
    def from_path(cls, path: Path, first: int, last: int, wheelbase: float) -> SegmentRef:
        poses = np.array(path.poses[first:last + 1], dtype=float)
        k = np.array(path.curvature[first:last + 1], dtype=float)
        if len(k) > 1:
            k[0] = k[1]  # row 0's curvature belongs to the motion before it
        s = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(poses[:, :2], axis=0).T))])
        d = int(path.direction[min(first + 1, last)])
        return cls(poses, s, k, np.arctan(wheelbase * k), d)

    @property
    def length(self) -> float:
        return float(self.s[-1])

    def project(self, x: float, y: float, hint: int) -> tuple[float, int, float, float]:
        """Closest point to ``(x, y)`` near row ``hint``: ``(s, row, lateral error, path yaw)``."""
        lo = max(0, hint - 15)
        hi = min(len(self.s), hint + 40)
        p = self.poses[lo:hi]
        if len(p) == 1:
            yaw = p[0, 2]
            e = -(x - p[0, 0]) * math.sin(yaw) + (y - p[0, 1]) * math.cos(yaw)
            return 0.0, lo, e, yaw
        j, tt, qx, qy = _nearest_on_polyline(p, float(x), float(y))
        i = lo + j
        s = float(self.s[i] + tt * (self.s[i + 1] - self.s[i]))
        yaw = float(self.poses[i, 2] + tt * (self.poses[i + 1, 2] - self.poses[i, 2]))
        e = -(x - qx) * math.sin(yaw) + (y - qy) * math.cos(yaw)
        if i == 0 and tt == 0.0:
            # before the start: distance still to go to reach it, along the travel direction
            st = self.poses[0]
            s = min(0.0, self.direction * ((x - st[0]) * math.cos(st[2]) + (y - st[1]) * math.sin(st[2])))
        if i + 1 == len(self.s) - 1 and tt == 1.0:
            # past the end: measure the overshoot along the end heading (in the driving direction)
            ex = self.poses[-1]
            over = self.direction * ((x - ex[0]) * math.cos(ex[2]) + (y - ex[1]) * math.sin(ex[2]))
            s = self.length + max(0.0, over)
            e = -(x - ex[0]) * math.sin(ex[2]) + (y - ex[1]) * math.cos(ex[2])
        return float(s), i, float(e), float(yaw)

    def at(self, s: float, values: np.ndarray) -> float:
        return float(np.interp(s, self.s, values))


@nb.njit(cache=True, nogil=True)
def _nearest_on_polyline(p: np.ndarray, x: float, y: float) -> tuple[int, float, float, float]:
    """Closest point to ``(x, y)`` on the polyline through the rows of ``p`` (K >= 2, columns x, y, ...):
    ``(segment j, fraction t in [0, 1], point x, point y)``; the first segment wins a tie."""
    best, bj, bt, bx, by = np.inf, 0, 0.0, 0.0, 0.0
    for j in range(p.shape[0] - 1):
        ax, ay = p[j, 0], p[j, 1]
        sx, sy = p[j + 1, 0] - ax, p[j + 1, 1] - ay
        L2 = max(sx * sx + sy * sy, 1e-12)
        t = min(max(((x - ax) * sx + (y - ay) * sy) / L2, 0.0), 1.0)
        qx, qy = ax + sx * t, ay + sy * t
        d2 = (x - qx) ** 2 + (y - qy) ** 2
        if d2 < best:
            best, bj, bt, bx, by = d2, j, t, qx, qy
    return bj, bt, bx, by


@dataclass(frozen=True)
class Hands:
    """The driver's current inputs: road-wheel ``steer`` command [rad], pedals in [0, 1] and the
    hand-noise state [rad]."""

    steer: float = 0.0
    throttle: float = 0.0
    brake: float = 1.0
    noise: float = 0.0


def steer_target(vs: VehicleState, ref: SegmentRef, hint: int, prof: DriverProfile, vcfg: VehicleConfig,
                 ) -> tuple[float, float, int, float, float]:
    """Road-wheel angle the driver aims for: ``(delta [rad], s, row, e [m], th [rad])``."""
    s, row, e, yaw = ref.project(vs.x, vs.y, hint)
    th = wrap_angle_f(vs.yaw - yaw)
    s_prev = min(ref.length, max(0.0, s) + abs(vs.v) * prof.preview + 0.15)
    k_ref = ref.at(s_prev, ref.curvature)
    g = prof.tracking_gain
    ke, kth = K_E * g * g, K_TH * g
    denom = 1.0 - k_ref * e
    sinc = math.sin(th) / th if abs(th) > 1e-6 else 1.0
    k = k_ref * math.cos(th) / max(denom, 0.2) - kth * ref.direction * th - ke * e * sinc
    delta = math.atan(vcfg.wheelbase * k)
    lim = vcfg.max_steer
    return clamp(delta, -lim, lim), s, row, e, th


def speed_reference(ref: SegmentRef, s: float, stop_s: float, steer_now: float, prof: DriverProfile,
                    speed_now: float = 0.0) -> float:
    """Speed [m/s, >= 0] the driver wants at arc position ``s`` of a segment ending at ``stop_s``;
    ``speed_now`` (|v| [m/s]) sets how far ahead the braking curve is read (see the module docstring)."""
    cruise = prof.forward_speed if ref.direction > 0 else prof.reverse_speed
    rem = stop_s - s
    if rem <= 0:
        return 0.0
    a = BRAKE_SHARE * prof.decel
    # the braking curve read speed_now / K_V metres ahead: a proportional loop follows a reference
    # falling at a m/s^2 a / K_V too fast, and reading the curve that far ahead takes that off
    brake_v = math.sqrt(prof.stop_speed ** 2 + 2 * a * max(rem - abs(speed_now) / K_V, 0.0))
    v = min(cruise, brake_v)
    # the wheel must keep up: |change of steer| over the coming distance <= steer_rate * time
    w = np.searchsorted(ref.s, [s, s + 2.5])
    i0, i1 = int(w[0]), int(min(len(ref.s), w[1] + 1))
    if i1 > i0:
        dist = np.maximum(ref.s[i0:i1] - s, 0.0) + 0.3
        need = np.abs(ref.steer[i0:i1] - steer_now)
        cap = float(np.min(prof.steer_rate * dist / np.maximum(need, 1e-6)))
        v = min(v, max(cap, 0.12))
    return v


def hands_step(h: Hands, delta_target: float, v_ref: float, vs: VehicleState, prof: DriverProfile,
               vcfg: VehicleConfig, dt: float, rng: np.random.Generator, hold: bool = False) -> Hands:
    """Move the hands one physics step toward the targets; ``hold`` presses the brake to stand."""
    kick = prof.steer_noise * math.sqrt(2 * dt / NOISE_TAU) * rng.standard_normal()
    noise = h.noise - h.noise / NOISE_TAU * dt + kick
    want = delta_target + noise
    if prof.steer_lag > 0:
        want = h.steer + (want - h.steer) * min(1.0, dt / prof.steer_lag)
    ds = prof.steer_rate * dt
    steer = clamp(clamp(want, h.steer - ds, h.steer + ds), -vcfg.max_steer, vcfg.max_steer)
    if hold:
        thr_t, brk_t = 0.0, max(0.5, h.brake)
    elif v_ref <= 0.0:
        thr_t, brk_t = 0.0, min(1.0, max(0.35, prof.decel * 1.5 / vcfg.max_decel))
    else:
        along = vs.v * vs.gear.direction if vs.gear.direction else 0.0
        a_des = clamp(K_V * (v_ref - along), -prof.decel, prof.accel)
        thr_t, brk_t = pedals_for_accel(a_des, vs, vcfg)
    step = prof.pedal_rate * dt
    throttle = clamp(thr_t, h.throttle - step, h.throttle + step)
    brake_rate = step * (3.0 if brk_t > h.brake and v_ref <= 0.0 else 1.0)  # stamping on the brake is faster
    brake = clamp(brk_t, h.brake - brake_rate, h.brake + brake_rate)
    if throttle > 0 and brake > 0:  # one foot: leave one pedal before pressing the other
        if thr_t > 0:
            brake = max(0.0, h.brake - 2 * step)
            throttle = 0.0 if brake > 0 else throttle
        else:
            throttle = max(0.0, h.throttle - 2 * step)
            brake = 0.0 if throttle > 0 else brake
    return Hands(steer, clamp(throttle, 0.0, 1.0), clamp(brake, 0.0, 1.0), float(noise))
