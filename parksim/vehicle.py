"""The ego car: a rear-axle kinematic bicycle driven by throttle, brake, steering and gear.

State is plain data (:class:`VehicleState`); :func:`step_vehicle` is a pure function of state,
controls, config and time step. :func:`integrate_pose` is the forward kinematics (exact circular
arcs), :func:`inverse_kinematics` the inverse (speed and steering that follow given poses) and
:func:`pedals_for_accel` inverts the longitudinal model (pedals that produce an acceleration).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import IntEnum

import numpy as np

from parksim.config import VehicleConfig
from parksim.geometry import clamp, wrap_angle, wrap_angle_f

MOTION_THRESHOLD = 0.05  # m/s: forward above +this, reverse below -this, stationary between (the paper's labels)


class Gear(IntEnum):
    """Automatic gearbox positions. ``direction`` is +1 (D), -1 (R) or 0 (P, N)."""

    P = 0
    R = 1
    N = 2
    D = 3

    @property
    def direction(self) -> int:
        return {Gear.D: 1, Gear.R: -1}.get(self, 0)


@dataclass(frozen=True)
class VehicleState:
    """Ego state. ``(x, y, yaw)``: rear-axle pose in ``map`` [m, m, rad]; ``v``: signed speed
    along the heading [m/s] (negative when reversing); ``steer``: road-wheel angle [rad, + left];
    ``accel``: last longitudinal acceleration [m/s^2]; ``yaw_rate`` [rad/s]; ``gear``."""

    x: float
    y: float
    yaw: float
    v: float = 0.0
    steer: float = 0.0
    accel: float = 0.0
    yaw_rate: float = 0.0
    gear: Gear = Gear.P

    @property
    def pose(self) -> np.ndarray:
        return np.array([self.x, self.y, self.yaw])


@dataclass(frozen=True)
class Controls:
    """Driver inputs: ``throttle`` and ``brake`` in [0, 1], ``steer`` in [-1, 1] as a fraction of
    the steering limit (+ turns left), and the requested ``gear``."""

    throttle: float = 0.0
    brake: float = 0.0
    steer: float = 0.0
    gear: Gear = Gear.D

    def __post_init__(self) -> None:
        for name in ("throttle", "brake", "steer"):
            v = getattr(self, name)
            if not math.isfinite(v):
                raise ValueError(f"control {name} is not finite: {v}")
        if not 0.0 <= self.throttle <= 1.0 or not 0.0 <= self.brake <= 1.0:
            raise ValueError(f"throttle and brake must be in [0, 1], got {self.throttle}, {self.brake}")
        if not -1.0 <= self.steer <= 1.0:
            raise ValueError(f"steer must be in [-1, 1], got {self.steer}")
        object.__setattr__(self, "gear", Gear(self.gear))


def integrate_pose(x, y, yaw, v, steer, wheelbase: float, dt: float):
    """Advance rear-axle poses along exact circular arcs at constant ``v`` and ``steer``.

    Arguments broadcast (scalars or arrays); returns ``(x, y, yaw)``. The arc radius is
    ``wheelbase / tan(steer)``, so a constant steer traces a circle of that radius.
    """
    if all(type(a) is float for a in (x, y, yaw, v, steer, wheelbase, dt)):
        return _integrate_pose_f(x, y, yaw, v, steer, wheelbase, dt)
    x, y, yaw, v, steer = (np.asarray(a, dtype=float) for a in (x, y, yaw, v, steer))
    ds = v * dt
    kappa = np.tan(steer) / wheelbase
    dyaw = ds * kappa
    small = np.abs(dyaw) < 1e-9
    safe = np.where(small, 1.0, kappa)
    nx = np.where(small, x + ds * np.cos(yaw), x + (np.sin(yaw + dyaw) - np.sin(yaw)) / safe)
    ny = np.where(small, y + ds * np.sin(yaw), y - (np.cos(yaw + dyaw) - np.cos(yaw)) / safe)
    return nx, ny, wrap_angle(yaw + dyaw)


def _integrate_pose_f(x: float, y: float, yaw: float, v: float, steer: float, wheelbase: float, dt: float):
    """:func:`integrate_pose` for Python floats (the per-physics-step path; same formulas)."""
    ds = v * dt
    kappa = math.tan(steer) / wheelbase
    dyaw = ds * kappa
    if abs(dyaw) < 1e-9:
        return x + ds * math.cos(yaw), y + ds * math.sin(yaw), wrap_angle_f(yaw + dyaw)
    return (x + (math.sin(yaw + dyaw) - math.sin(yaw)) / kappa, y - (math.cos(yaw + dyaw) - math.cos(yaw)) / kappa,
            wrap_angle_f(yaw + dyaw))


def _drive_accel(state: VehicleState, c: Controls, cfg: VehicleConfig, gear: Gear) -> float:
    """Longitudinal acceleration before brakes and resistances [m/s^2] (+ along the heading)."""
    d = gear.direction
    if d == 0:
        return 0.0
    along = state.v * d  # speed in the gear's direction
    taper = max(0.0, 1.0 - max(along, 0.0) / cfg.max_forward_speed) if d > 0 else 1.0
    creep = cfg.creep_accel * max(0.0, 1.0 - max(along, 0.0) / cfg.creep_speed)
    return d * (c.throttle * cfg.max_accel * taper + creep * (1.0 - c.brake))


def step_vehicle(state: VehicleState, c: Controls, cfg: VehicleConfig, dt: float) -> VehicleState:
    """One physics step of ``dt`` seconds. Pure: returns a new state.

    Steering moves toward ``c.steer * max_steer`` at most ``max_steer_rate * dt``. A gear change is
    taken only while ``|v| <= shift_speed_limit``; otherwise the old gear stays (visible in the
    returned state). ``P`` holds the car still. Brakes and rolling resistance never reverse the
    motion: they stop the car at zero.
    """
    gear = c.gear if (c.gear == state.gear or abs(state.v) <= cfg.shift_speed_limit) else state.gear
    target = c.steer * cfg.max_steer
    ds = cfg.max_steer_rate * dt
    steer = clamp(target, state.steer - ds, state.steer + ds)
    steer = clamp(steer, -cfg.max_steer, cfg.max_steer)

    v = state.v
    if gear == Gear.P:
        v_new = 0.0
    else:
        a_drive = _drive_accel(state, c, cfg, gear)
        resist = c.brake * cfg.max_decel + cfg.rolling_decel + cfg.drag_coeff * v * v
        v_free = v + a_drive * dt
        # resistances act against the motion and can only bring it to rest
        if v_free > 0:
            v_new = max(0.0, v_free - resist * dt)
        elif v_free < 0:
            v_new = min(0.0, v_free + resist * dt)
        else:
            v_new = 0.0
        if abs(v) < 1e-9 and abs(a_drive) <= resist:  # static friction holds a car at rest
            v_new = 0.0
        v_new = clamp(v_new, -cfg.max_reverse_speed, cfg.max_forward_speed)
    v_mid = 0.5 * (v + v_new)
    steer_mid = 0.5 * (state.steer + steer)
    nx, ny, nyaw = integrate_pose(state.x, state.y, state.yaw, v_mid, steer_mid, cfg.wheelbase, dt)
    yaw_rate = v_mid * math.tan(steer_mid) / cfg.wheelbase
    return VehicleState(float(nx), float(ny), float(nyaw), v_new, steer, (v_new - v) / dt, yaw_rate, gear)


def inverse_kinematics(poses: np.ndarray, dt: float, wheelbase: float) -> tuple[np.ndarray, np.ndarray]:
    """Speeds and road-wheel angles that carry consecutive rear-axle poses into each other.

    ``poses`` is (N, 3) map poses sampled every ``dt`` seconds. Returns ``v`` (N-1,) signed
    [m/s] and ``steer`` (N-1,) [rad], the constant arc between each pair (exact inverse of
    :func:`integrate_pose` for arcs; motion against the heading gives negative ``v``).
    """
    poses = np.asarray(poses, dtype=float)
    d = np.diff(poses[:, :2], axis=0)
    dyaw = wrap_angle(np.diff(poses[:, 2]))
    chord = np.hypot(d[:, 0], d[:, 1])
    heading = poses[:-1, 2] + dyaw / 2  # a chord of a circular arc points along the mean heading
    sign = np.sign(np.cos(heading) * d[:, 0] + np.sin(heading) * d[:, 1])
    half = dyaw / 2
    arc = np.where(np.abs(half) < 1e-9, chord, chord * half / np.where(np.abs(half) < 1e-9, 1.0, np.sin(half)))
    s = sign * arc
    kappa = np.where(np.abs(s) < 1e-12, 0.0, dyaw / np.where(np.abs(s) < 1e-12, 1.0, s))
    return s / dt, np.arctan(kappa * wheelbase)


def pedals_for_accel(a_des: float, state: VehicleState, cfg: VehicleConfig) -> tuple[float, float]:
    """Throttle and brake in [0, 1] that give acceleration ``a_des`` [m/s^2, along the gear's
    direction of travel] in the current state (inverse of the longitudinal model)."""
    d = state.gear.direction
    if d == 0:
        return 0.0, clamp(-a_des / cfg.max_decel, 0.0, 1.0) if a_des < 0 else 0.0
    along = state.v * d
    creep = cfg.creep_accel * max(0.0, 1.0 - max(along, 0.0) / cfg.creep_speed)
    resist = cfg.rolling_decel + cfg.drag_coeff * state.v * state.v
    taper = max(0.05, 1.0 - max(along, 0.0) / cfg.max_forward_speed) if d > 0 else 1.0
    need = a_des + resist - creep
    if need >= 0:
        return clamp(need / (cfg.max_accel * taper), 0.0, 1.0), 0.0
    # braking also cancels creep: creep * (1 - b) - b * max_decel = a_des + resist
    b = (creep - (a_des + resist)) / (cfg.max_decel + creep)
    return 0.0, clamp(b, 0.0, 1.0)
