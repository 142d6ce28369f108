"""Sensors that need no renderer: IMU, GNSS and chassis signals, as pure functions of state.

IMU and GNSS sit at the vehicle origin (rear axle). The IMU frame is ``base_link`` (x forward,
y left, z up); its accelerometer reads specific force (gravity included: +9.81 on z at rest).
GNSS positions come from a local tangent plane at ``SimConfig.geo_origin_*`` (WGS84), with map x
pointing east and y north.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from parksim.config import SimConfig
from parksim.vehicle import Controls, Gear, VehicleState

GRAVITY = 9.80665
_WGS84_A = 6378137.0
_WGS84_E2 = 6.69437999014e-3


@dataclass(frozen=True)
class Imu:
    """``accel`` (3,) specific force in ``base_link`` [m/s^2]; ``gyro`` (3,) angular rate [rad/s];
    ``compass`` heading [rad] clockwise from north (0 = north, pi/2 = east)."""

    accel: np.ndarray
    gyro: np.ndarray
    compass: float


@dataclass(frozen=True)
class Gnss:
    """WGS84 latitude and longitude [deg] and altitude [m]."""

    latitude: float
    longitude: float
    altitude: float


@dataclass(frozen=True)
class Chassis:
    """Chassis signals: signed ``speed`` [m/s], ``accel`` [m/s^2], pedals in [0, 1], ``steer``
    road-wheel angle [rad], ``gear``."""

    speed: float
    accel: float
    throttle: float
    brake: float
    steer: float
    gear: Gear


def imu(state: VehicleState) -> Imu:
    """IMU reading for a state (longitudinal accel from the state, lateral = v * yaw_rate)."""
    acc = np.array([state.accel, state.v * state.yaw_rate, GRAVITY])
    gyro = np.array([0.0, 0.0, state.yaw_rate])
    compass = (math.pi / 2 - state.yaw) % (2 * math.pi)
    return Imu(acc, gyro, compass)


def gnss(state: VehicleState, cfg: SimConfig) -> Gnss:
    """Latitude/longitude of the rear axle from the map position (local tangent plane)."""
    lat0 = math.radians(cfg.geo_origin_lat)
    s = math.sin(lat0)
    rn = _WGS84_A / math.sqrt(1 - _WGS84_E2 * s * s)  # prime vertical radius
    rm = rn * (1 - _WGS84_E2) / (1 - _WGS84_E2 * s * s)  # meridian radius
    lat = cfg.geo_origin_lat + math.degrees(state.y / rm)
    lon = cfg.geo_origin_lon + math.degrees(state.x / (rn * math.cos(lat0)))
    return Gnss(lat, lon, cfg.geo_origin_alt)


def chassis(state: VehicleState, controls: Controls) -> Chassis:
    """Chassis signals for a state and the controls applied in it."""
    return Chassis(state.v, state.accel, controls.throttle, controls.brake, state.steer, state.gear)
