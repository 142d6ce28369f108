"""The records an episode file is written from (:class:`datagen.dataset.writer.EpisodeWriter` takes them):
what is written once per episode (:class:`EpisodeHeader`, with its :class:`ObstacleBox` list and
:class:`BevGrid`) and once per frame (:class:`FrameRecord`). Plain frozen data; the layout on disk is in
``data_schema.md``."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from datagen.dataset import schema as S
from datagen.dataset.proto import parksim_episode_pb2 as pb


@dataclass(frozen=True)
class BevGrid:
    """Geometry of the BEV raster (the same for every frame of an episode).

    A raster ``bev[r, c]`` (``rows`` x ``cols`` uint8 class ids) covers ``base_link`` so that cell
    ``(r, c)`` has its centre at ``origin + (r + 0.5) * row_axis * resolution + (c + 0.5) *
    col_axis * resolution``; ``origin`` (2,) [m] is the raster corner, ``row_axis`` and
    ``col_axis`` (2,) unit vectors in ``base_link``. ``classes`` names the class ids.
    """

    rows: int
    cols: int
    resolution: float
    origin: tuple[float, float]
    row_axis: tuple[float, float]
    col_axis: tuple[float, float]
    classes: tuple[str, ...]


@dataclass(frozen=True)
class ObstacleBox:
    """A static obstacle for ``/scene/obstacles``: class, id, catalogue model, centre pose (map),
    3D box size [m] and RGB colour in [0, 1]."""

    id: str
    kind: str
    model: str
    x: float
    y: float
    yaw: float
    length: float
    width: float
    height: float
    color: tuple[float, float, float] = (0.5, 0.5, 0.5)


@dataclass(frozen=True)
class EpisodeHeader:
    """Everything written once per episode.

    ``metadata``: the ``episode`` record (values are turned into strings: ints/floats as text,
    bools as ``true``/``false``, dicts and lists as JSON). ``scenario``: the parksim.scenario/1
    dict (attached as ``scenario.json``). ``task``: a filled ``parksim.Task`` message (its
    timestamp is set here). ``calibration``: per camera, or ``None`` for an episode without
    images. ``ego_box``: ``(center_offset, length, width, height)`` of the ego body [m].
    """

    metadata: Mapping[str, Any]
    scenario: Mapping[str, Any]
    task: pb.Task
    obstacles: Sequence[ObstacleBox]
    ego_box: tuple[float, float, float, float]
    calibration: Mapping[str, S.CameraCalibration] | None = None
    bev_grid: BevGrid | None = None
    expert_future: bool = False  # on-policy episodes: every frame carries FrameRecord.expert_future


@dataclass(frozen=True)
class FrameRecord:
    """One recorded frame. Pose: rear axle in ``map`` [m, m, rad]; speeds m/s, accelerations
    m/s^2, angles rad; ``gear``/``gear_command``/``gear_clean`` as :class:`parksim.vehicle.Gear`
    ints; ``motion`` +1 forward / -1 reverse / 0 stationary. ``imu_accel``/``imu_gyro`` (3,) in
    ``base_link``; GNSS in degrees / metres. ``rgb``: camera -> (H, W, 3) uint8; ``depth``: camera
    -> (H, W) float32 z-depth [m] (non-finite or beyond 65.535 m is written as 0 = no return);
    ``bev``: (rows, cols) uint8 class ids. ``bgr``: instead of ``rgb``, camera -> (H, W, 3) BGR or
    (H, W, 4) BGRA uint8 (OpenCV's order, what the JPEG encoder takes without a conversion; the
    same JPEG bytes); when both are given, ``bgr`` is encoded. ``expert_future`` (on-policy episodes,
header ``expert_future``): the expert's future from this state, ``(waypoints (Q, 3) x, y [m], yaw [rad]
in base_link, motion (Q,) +1/-1/0, valid (Q,) bool)``, written on ``/label/expert_future``."""

    index: int
    t: float
    x: float
    y: float
    yaw: float
    speed: float
    accel: float
    steer: float
    yaw_rate: float
    gear: int
    clearance: float
    throttle: float
    brake: float
    steer_command: float
    gear_command: int
    imu_accel: tuple[float, float, float]
    imu_gyro: tuple[float, float, float]
    compass: float
    latitude: float
    longitude: float
    altitude: float
    motion: int
    valid: bool
    shot: int
    gear_clean: int
    shift: bool
    rgb: Mapping[str, np.ndarray] | None = None
    depth: Mapping[str, np.ndarray] | None = None
    bev: np.ndarray | None = field(default=None, repr=False)
    bgr: Mapping[str, np.ndarray] | None = field(default=None, repr=False)
    expert_future: tuple[np.ndarray, np.ndarray, np.ndarray] | None = field(default=None, repr=False)
