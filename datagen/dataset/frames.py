"""What an :class:`datagen.dataset.reader.EpisodeReader` hands back: the per-frame signals of an episode
(:class:`FrameTable`), one frame's images, depth and BEV (:class:`Frame`), and an on-policy episode's
training targets (:class:`ExpertFuture`). Plain frozen data, in the units and frames ``data_schema.md``
gives."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = ["FrameTable", "Frame", "ExpertFuture"]


@dataclass(frozen=True)
class FrameTable:
    """Per-frame ego signals of an episode, each an (N,) array unless noted.

    ``t`` [s] simulation time; ``pose`` (N, 3) rear-axle (x, y, yaw) in ``map``; ``speed`` signed
    [m/s]; ``accel`` [m/s^2]; ``throttle``, ``brake`` in [0, 1]; ``steer`` road-wheel angle [rad];
    ``gear`` int8 (:class:`parksim.vehicle.Gear`: P 0, R 1, N 2, D 3); ``motion`` int8 +1 forward,
    -1 reverse, 0 stationary; ``valid`` bool (inside the valid slice). Extras: ``index``,
    ``steer_command`` [-1, 1], ``gear_command``, ``yaw_rate`` [rad/s], ``clearance`` [m], ``shot``
    (1-based shot in the slice, 0 outside), ``gear_clean``, ``shift`` (bool), ``imu_accel`` and
    ``imu_gyro`` (N, 3) in ``base_link``, ``compass`` [rad], ``latlon`` (N, 2) [deg].
    """

    t: np.ndarray
    pose: np.ndarray
    speed: np.ndarray
    accel: np.ndarray
    throttle: np.ndarray
    brake: np.ndarray
    steer: np.ndarray
    gear: np.ndarray
    motion: np.ndarray
    valid: np.ndarray
    index: np.ndarray
    steer_command: np.ndarray
    gear_command: np.ndarray
    yaw_rate: np.ndarray
    clearance: np.ndarray
    shot: np.ndarray
    gear_clean: np.ndarray
    shift: np.ndarray
    imu_accel: np.ndarray
    imu_gyro: np.ndarray
    compass: np.ndarray
    latlon: np.ndarray

    def __len__(self) -> int:
        return len(self.t)


@dataclass(frozen=True)
class Frame:
    """One frame: ``index``, time ``t`` [s]; ``rgb`` camera -> (300, 400, 3) uint8; ``depth``
    camera -> (300, 400) float32 z-depth [m] (0 = no return); ``bev`` (rows, cols) uint8 class
    ids laid out as :func:`parksim.render.bev_raster` makes them (row 0 the far front, column 0 the
    far left; geometry in ``metadata["bev"]``), or ``None``."""

    index: int
    t: float
    rgb: dict[str, np.ndarray] = field(default_factory=dict)
    depth: dict[str, np.ndarray] = field(default_factory=dict)
    bev: np.ndarray | None = None


@dataclass(frozen=True)
class ExpertFuture:
    """The per-frame training targets of an on-policy episode (``/label/expert_future``, schema 2.1):
    ``waypoints`` (N, Q, 3) float32 x, y [m], yaw [rad] in ``base_link`` of each frame, ``motion`` (N, Q)
    int8 +1/-1/0 and ``valid`` (N, Q) bool (a frame with no valid waypoint makes no sample)."""

    waypoints: np.ndarray
    motion: np.ndarray
    valid: np.ndarray
