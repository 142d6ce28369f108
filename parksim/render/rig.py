"""The surround camera rig of E2E Parking, as data: intrinsics ``K`` and extrinsics ``T_base_cam``.

Frames (``docs/architecture.md``): ``base_link`` is the ego's rear-axle centre on the ground,
x forward, y left, z up; ``camera_<name>_optical`` has x right, y down, z forward.

E2E Parking gives its rig in CARLA axes (x forward, y **right**, z up) relative to the vehicle
centre, with CARLA rotations (yaw clockwise seen from above, pitch positive nose-up)::

    front (1.5,  0.0, 1.5) pitch   0 yaw    0
    left  (0.0, -0.8, 1.5) pitch -40 yaw  -90
    right (0.0,  0.8, 1.5) pitch -40 yaw   90
    rear  (-2.2, 0.0, 1.5) pitch -30 yaw  180

Here ``y`` and the yaw change sign (our y is left, our yaw counter-clockwise), a CARLA pitch of
``-p`` is a downward tilt ``p``, and x gains the vehicle's ``center_offset`` (rear axle to body
centre). Each camera is 400 x 300 px with a 100 deg horizontal field of view and square pixels.

Pixel convention (OpenCV): pixel ``(col u, row v)`` has its centre at integer ``(u, v)``, row 0 at
the top, so a symmetric frustum has ``cx = (W - 1) / 2``, ``cy = (H - 1) / 2``. A point ``p_cam``
in the optical frame projects to ``(u, v) = (K @ p_cam)[:2] / p_cam[2]``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from parksim.config import VehicleConfig

IMAGE_WIDTH, IMAGE_HEIGHT = 400, 300  # px, every camera of the E2E Parking rig

CAMERA_NAMES = ("front", "left", "right", "rear")

# (x, y, z) [m] relative to the vehicle centre, pitch, yaw [deg]: CARLA axes and signs
E2E_PARKING_RIG_CARLA = {
    "front": ((1.5, 0.0, 1.5), 0.0, 0.0),
    "left": ((0.0, -0.8, 1.5), -40.0, -90.0),
    "right": ((0.0, 0.8, 1.5), -40.0, 90.0),
    "rear": ((-2.2, 0.0, 1.5), -30.0, 180.0),
}

# columns: the optical axes (x right, y down, z forward) in a camera body frame (x fwd, y left, z up)
_R_BODY_OPTICAL = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])


def rot_z(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def rot_y(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def intrinsics(width: int, height: int, hfov: float) -> np.ndarray:
    """(3, 3) pinhole matrix for ``hfov`` radians across ``width`` px, square pixels, centred."""
    f = (width / 2.0) / math.tan(hfov / 2.0)
    return np.array([[f, 0.0, (width - 1) / 2.0], [0.0, f, (height - 1) / 2.0], [0.0, 0.0, 1.0]])


@dataclass(frozen=True)
class Camera:
    """One camera. ``K`` (3, 3) intrinsics [px]; ``T_base_cam`` (4, 4) maps points in
    ``camera_<name>_optical`` to ``base_link`` (metres)."""

    name: str
    width: int
    height: int
    K: np.ndarray
    T_base_cam: np.ndarray

    @property
    def frame_id(self) -> str:
        return f"camera_{self.name}_optical"

    @property
    def T_cam_base(self) -> np.ndarray:
        """(4, 4) ``base_link`` -> optical frame."""
        R, t = self.T_base_cam[:3, :3], self.T_base_cam[:3, 3]
        out = np.eye(4)
        out[:3, :3] = R.T
        out[:3, 3] = -R.T @ t
        return out

    @property
    def hfov(self) -> float:
        return 2.0 * math.atan((self.width / 2.0) / self.K[0, 0])

    @property
    def vfov(self) -> float:
        return 2.0 * math.atan((self.height / 2.0) / self.K[1, 1])

    def project(self, p_base: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Project (N, 3) ``base_link`` points: returns (N, 2) pixel ``(u, v)`` and (N,) depth z [m]
        (points behind the camera get z <= 0; their (u, v) is meaningless)."""
        p = np.asarray(p_base, dtype=float).reshape(-1, 3)
        pc = p @ self.T_cam_base[:3, :3].T + self.T_cam_base[:3, 3]
        z = pc[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            uv = (pc @ self.K.T)[:, :2] / z[:, None]
        return uv, z

    def unproject(self, uv: np.ndarray, depth: np.ndarray) -> np.ndarray:
        """Pixels (N, 2) with z-depth (N,) [m] -> (N, 3) points in ``base_link``."""
        uv = np.asarray(uv, dtype=float).reshape(-1, 2)
        z = np.asarray(depth, dtype=float).reshape(-1)
        rays = np.linalg.solve(self.K, np.vstack([uv.T, np.ones(len(uv))])).T  # z = 1
        pc = rays * z[:, None]
        return pc @ self.T_base_cam[:3, :3].T + self.T_base_cam[:3, 3]

    def calibration(self) -> dict:
        """Plain dict for a dataset's calibration record (row-major lists)."""
        return {"name": self.name, "frame_id": self.frame_id, "width": self.width, "height": self.height,
                "K": self.K.tolist(), "T_base_cam": self.T_base_cam.tolist(), "distortion_model": "plumb_bob",
                "D": [0.0] * 5}


def camera_from_carla(name: str, xyz_carla, pitch_deg: float, yaw_deg: float, center_offset: float,
                      width: int = IMAGE_WIDTH, height: int = IMAGE_HEIGHT, hfov_deg: float = 100.0) -> Camera:
    """Build a :class:`Camera` from a CARLA mount relative to the vehicle centre (see module doc)."""
    x, y, z = xyz_carla
    t = np.array([x + center_offset, -y, z])
    R = rot_z(math.radians(-yaw_deg)) @ rot_y(math.radians(-pitch_deg)) @ _R_BODY_OPTICAL
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = t
    K = intrinsics(width, height, math.radians(hfov_deg))
    return Camera(name, width, height, K, T)


@dataclass(frozen=True)
class CameraRig:
    """The four surround cameras, in :data:`CAMERA_NAMES` order."""

    cameras: tuple[Camera, ...] = field(default_factory=tuple)

    def __post_init__(self) -> None:
        names = [c.name for c in self.cameras]
        if len(set(names)) != len(names):
            raise ValueError(f"camera names repeat: {names}")
        if self.cameras and len({(c.width, c.height) for c in self.cameras}) != 1:
            raise ValueError("all cameras of a rig must share one image size")

    def __getitem__(self, name: str) -> Camera:
        for c in self.cameras:
            if c.name == name:
                return c
        raise KeyError(name)

    def __iter__(self):
        return iter(self.cameras)

    def __len__(self) -> int:
        return len(self.cameras)

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(c.name for c in self.cameras)

    @property
    def size(self) -> tuple[int, int]:
        """(width, height) of every image."""
        return self.cameras[0].width, self.cameras[0].height

    def calibration(self) -> list[dict]:
        return [c.calibration() for c in self.cameras]


def e2e_parking_rig(vehicle: VehicleConfig | None = None, width: int = IMAGE_WIDTH, height: int = IMAGE_HEIGHT,
                    hfov_deg: float = 100.0) -> CameraRig:
    """E2E Parking's surround rig mounted on ``vehicle`` (default the Model 3 preset)."""
    off = (vehicle or VehicleConfig()).center_offset
    return CameraRig(tuple(camera_from_carla(n, *E2E_PARKING_RIG_CARLA[n], center_offset=off, width=width,
                                             height=height, hfov_deg=hfov_deg) for n in CAMERA_NAMES))
