"""Synthetic episodes for the model's tests and benchmarks (no simulator, no generated data needed).

* :func:`e2e_rig` — the E2E Parking camera rig (front, left, right, rear; 400 x 300, FOV 100 deg) as
  :class:`model.data.features.CameraModel` with ``T_base_cam`` optical -> base_link;
* :func:`synthetic_batch` — a training batch of random images and a fixed two-shot target, for network
  tests and the model benchmark;
* :func:`ground_depth` — the exact z-depth of the ground plane z = 0 seen by a camera;
* :func:`write_synthetic_mcap` — a small multi-shot episode written as a real episode file by
  ``datagen.dataset.writer.EpisodeWriter`` (read back by the real ``EpisodeReader``);
* :func:`write_synthetic_episode` / :class:`NpzEpisodeReader` — the same content as ``.npz``, read through
  the EpisodeReader interface without MCAP encoding (fast, for unit tests of the dataset code).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from datagen.dataset.recording import motion_labels
from model.data.features import CameraModel, bev_index, calibration_from_arrays, calibration_to_arrays

# (x, y, z) in base_link [m], yaw (CCW from +x) and pitch (positive up) [deg] — E2E Parking's rig with
# CARLA's y-right axes turned into base_link's y-left and its origin moved to the rear axle (the Model 3's
# body centre is 1.375 m ahead of it)
RIG = {
    "front": ((2.875, 0.0, 1.5), 0.0, 0.0),
    "left": ((1.375, 0.8, 1.5), 90.0, -40.0),
    "right": ((1.375, -0.8, 1.5), -90.0, -40.0),
    "rear": ((-0.825, 0.0, 1.5), 180.0, -30.0),
}


def camera_pose(pos, yaw_deg: float, pitch_deg: float) -> np.ndarray:
    """T_base_cam (4, 4): optical axes (x right, y down, z forward) of a camera at ``pos`` looking along
    yaw / pitch, expressed in base_link."""
    y, p = math.radians(yaw_deg), math.radians(pitch_deg)
    f = np.array([math.cos(p) * math.cos(y), math.cos(p) * math.sin(y), math.sin(p)])
    r = np.array([math.sin(y), -math.cos(y), 0.0])
    d = np.cross(f, r)
    t = np.eye(4)
    t[:3, :3] = np.stack([r, d, f], 1)
    t[:3, 3] = pos
    return t


def e2e_rig(width: int = 400, height: int = 300, fov_deg: float = 100.0) -> dict:
    fx = (width / 2) / math.tan(math.radians(fov_deg) / 2)
    k = np.array([[fx, 0, (width - 1) / 2], [0, fx, (height - 1) / 2], [0, 0, 1.0]])
    return {c: CameraModel(width, height, k.copy(), camera_pose(*RIG[c])) for c in RIG}


def ground_depth(cam: CameraModel, max_range: float = 60.0) -> np.ndarray:
    """(height, width) float32 z-depth [m] of the ground z = 0 (0 where the ray misses it within range)."""
    u, v = np.meshgrid(np.arange(cam.width), np.arange(cam.height))
    rays = np.linalg.solve(cam.K, np.stack([u, v, np.ones_like(u)]).reshape(3, -1).astype(np.float64))
    rb = cam.T_base_cam[:3, :3] @ rays  # base_link direction per unit z-depth
    z0 = cam.T_base_cam[2, 3]
    with np.errstate(divide="ignore", invalid="ignore"):
        s = np.where(rb[2] < -1e-9, -z0 / rb[2], 0.0)
    s = np.where((s > 0) & (s * np.linalg.norm(rb, axis=0) < max_range), s, 0.0)
    return s.reshape(cam.height, cam.width).astype(np.float32)


def multi_shot_poses(rng: np.random.Generator, dt: float = 0.2, shots: int = 2):
    """A rear-axle trajectory of ``shots`` alternating forward / reverse legs with stationary pauses.

    Returns poses (N, 3) in map, speed (N,) signed [m/s], motion (N,) int8, valid (N,) (first and last two
    frames outside the slice)."""
    pose = np.array([0.0, 0.0, rng.uniform(-0.2, 0.2)])
    poses, speeds = [pose.copy()] * 2, [0.0, 0.0]
    direction = 1.0
    for leg in range(shots):
        n = int(rng.integers(8, 14))
        curv = rng.uniform(-0.25, 0.25)
        for k in range(n):
            v = direction * 1.2 * math.sin(math.pi * (k + 1) / (n + 1))
            pose = pose + np.array([v * dt * math.cos(pose[2]), v * dt * math.sin(pose[2]), v * dt * curv])
            poses.append(pose.copy())
            speeds.append(v)
        if leg < shots - 1:
            for _ in range(2):
                poses.append(pose.copy())
                speeds.append(0.0)
        direction = -direction
    poses += [pose.copy()] * 2
    speeds += [0.0, 0.0]
    speed = np.array(speeds)
    motion = motion_labels(speed)
    valid = np.ones(len(speed), bool)
    valid[:2] = valid[-2:] = False
    return np.array(poses), speed, motion, valid


@dataclass(frozen=True)
class FrameTable:
    t: np.ndarray
    pose: np.ndarray
    speed: np.ndarray
    motion: np.ndarray
    valid: np.ndarray
    gear: np.ndarray  # int8 parksim Gear: R (1) where the motion is reverse, else D (3), as write_synthetic_mcap


@dataclass(frozen=True)
class Frame:
    index: int
    t: float
    rgb: dict
    depth: dict


def synthetic_image(cam: str, depth: np.ndarray, pose: np.ndarray, goal: np.ndarray) -> np.ndarray:
    """A cheap RGB image whose content depends on the ground depth and the goal's direction from the ego."""
    rel = goal[:2] - pose[:2]
    ang = math.atan2(rel[1], rel[0]) - pose[2]
    g = np.clip(depth * 20, 0, 255).astype(np.uint8)
    return np.stack([g, np.full_like(g, int(127 + 100 * math.sin(ang))),
                     np.full_like(g, int(127 + 100 * math.cos(ang)))], -1)


def write_synthetic_episode(path, seed: int, shots: int = 2, split: str = "train", width: int = 400,
                            height: int = 300) -> Path:
    """Write one synthetic episode (``.npz``) readable by :class:`NpzEpisodeReader`."""
    rng = np.random.default_rng(seed)
    poses, speed, motion, valid = multi_shot_poses(rng, shots=shots)
    rig = e2e_rig(width, height)
    goal = poses[np.flatnonzero(valid)[-1]]
    cal = calibration_to_arrays(rig, tuple(RIG))
    path = Path(path)
    np.savez(path, poses=poses, speed=speed, motion=motion, valid=valid, goal=goal, seed=seed, shots=shots,
             split=split, cal_size=cal["size"], cal_K=cal["K"], cal_T=cal["T_base_cam"])
    return path


class NpzEpisodeReader:
    """Reads :func:`write_synthetic_episode` files through the EpisodeReader interface."""

    SCHEMA_VERSION = "synthetic-1"

    def __init__(self, path):
        with np.load(path) as z:
            self._z = {k: z[k] for k in z.files}
        self.calibration = calibration_from_arrays(
            {"size": self._z["cal_size"], "K": self._z["cal_K"], "T_base_cam": self._z["cal_T"]}, tuple(RIG))
        g = self._z["goal"]
        self.scenario = {"schema": "parksim.scenario/1", "goal": {"x": g[0], "y": g[1], "yaw": g[2]},
                         "start": {"x": self._z["poses"][0, 0], "y": self._z["poses"][0, 1],
                                   "yaw": self._z["poses"][0, 2]}}
        self.metadata = {"split": str(self._z["split"]), "shots": int(self._z["shots"]),
                         "seed": int(self._z["seed"]), "schema_version": self.SCHEMA_VERSION}
        self.num_frames = len(self._z["poses"])

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False

    def timeline(self) -> FrameTable:
        n = self.num_frames
        return FrameTable(np.arange(n) * 0.2, self._z["poses"], self._z["speed"], self._z["motion"], self._z["valid"],
                          np.where(self._z["motion"] < 0, 1, 3).astype(np.int8))

    def frames(self, images: bool = True, depth: bool = True):
        depths = {c: ground_depth(cam) for c, cam in self.calibration.items()}
        for i in range(self.num_frames):
            p = self._z["poses"][i]
            rgb = {c: synthetic_image(c, depths[c], p, self._z["goal"]) for c in depths} if images else {}
            yield Frame(i, i * 0.2, rgb, dict(depths) if depth else {})


def write_synthetic_mcap(path, seed: int, shots: int = 2, split: str = "train", width: int = 400,
                         height: int = 300) -> Path:
    """Write a synthetic episode as a real ``.mcap`` episode file through ``datagen``'s writer."""
    from datagen.dataset import schema as S
    from datagen.dataset.proto import parksim_episode_pb2 as pb
    from datagen.dataset.writer import EpisodeHeader, EpisodeWriter, FrameRecord

    rng = np.random.default_rng(seed)
    poses, speed, motion, valid = multi_shot_poses(rng, shots=shots)
    rig = e2e_rig(width, height)
    idx = np.flatnonzero(valid)
    goal = poses[idx[-1]]
    calib = {c: S.CameraCalibration(cam.width, cam.height, cam.K, cam.T_base_cam) for c, cam in rig.items()}
    task = pb.Task(episode_id=f"synthetic{seed}", task_id=f"T0_J00_S{seed}", slot="0", slot_name="r1c00", spawn=0,
                   seed=seed, reverse_in=True, driver="synthetic", start=pb.Pose2D(x=poses[0, 0], y=poses[0, 1],
                                                                                   yaw=poses[0, 2]),
                   goal=pb.Pose2D(x=goal[0], y=goal[1], yaw=goal[2]), slot_pose=pb.Pose2D(x=goal[0], y=goal[1],
                                                                                          yaw=goal[2]),
                   slot_width=3.1, slot_depth=5.5, shots=shots, valid_start=int(idx[0]), valid_end=int(idx[-1]),
                   split=split)
    scenario = {"schema": "parksim.scenario/1", "start": {"x": poses[0, 0], "y": poses[0, 1], "yaw": poses[0, 2]},
                "goal": {"x": goal[0], "y": goal[1], "yaw": goal[2]}, "obstacles": [],
                "vehicle": {"length": 4.69, "width": 1.85, "wheelbase": 2.875}, "bounds": {}}
    meta = {"episode_id": f"synthetic{seed}", "task": f"T0_J00_S{seed}", "slot": "0", "spawn": 0, "seed": seed,
            "reverse_in": True, "driver": "synthetic", "shots": shots, "split": split, "record_hz": 5.0,
            "rendered": True, "outcome": "success", "valid_start": int(idx[0]), "valid_end": int(idx[-1]),
            "code_version": "synthetic"}
    header = EpisodeHeader(metadata=meta, scenario=scenario, task=task, obstacles=(), ego_box=(1.375, 4.69, 1.85, 1.44),
                           calibration=calib)
    depths = {c: ground_depth(cam) for c, cam in rig.items()}
    path = Path(path)
    gear = np.where(motion < 0, 1, 3)
    with EpisodeWriter(path, header) as w:
        for i in range(len(poses)):
            p = poses[i]
            rgb = {c: synthetic_image(c, depths[c], p, goal) for c in rig}
            w.write_frame(FrameRecord(
                index=i, t=0.2 * i, x=p[0], y=p[1], yaw=p[2], speed=speed[i], accel=0.0, steer=0.0, yaw_rate=0.0,
                gear=int(gear[i]), clearance=1.0, throttle=0.2 if speed[i] else 0.0, brake=0.0, steer_command=0.0,
                gear_command=int(gear[i]), imu_accel=(0.0, 0.0, 9.81), imu_gyro=(0.0, 0.0, 0.0), compass=p[2],
                latitude=0.0, longitude=0.0, altitude=0.0, motion=int(motion[i]), valid=bool(valid[i]), shot=1,
                gear_clean=int(gear[i]), shift=False, rgb=rgb, depth=depths))
    return path


def synthetic_batch(cfg, b: int = 2, rng: np.random.Generator | None = None, rig: dict | None = None) -> dict:
    """A batch as the DataLoader yields it for ``cfg`` (an :class:`model.configs.ExperimentConfig`): ``b``
    frames of random uint8 images from ``rig`` (default :func:`e2e_rig`), the target at (4, -5) m, 1.5 rad,
    and a path of ``horizon`` waypoints driven forward, one stationary waypoint, then reversed (the first
    sample's last third padded); with ``ego_inputs`` an ``ego`` of 1.2 m/s in D."""
    import torch

    rng = rng if rng is not None else np.random.default_rng(0)
    d = cfg.data
    n, (h, w), q = len(d.cameras), d.feature_hw, d.horizon
    t = np.linspace(0, 1, q, dtype=np.float32)
    wp = np.stack([t * 5, t * t * 2, t * 0.4], -1)[None].repeat(b, 0)
    motion = np.ones((b, q), np.int8)
    motion[:, q // 2:] = -1
    motion[:, q // 2 - 1] = 0
    valid = np.ones((b, q), bool)
    valid[0, q * 2 // 3:] = False
    geo = np.array(bev_index(rig or e2e_rig(), d, cfg.bev))
    extra = {"ego": torch.tensor([[1.2, 1.0, 0.0]]).repeat(b, 1)} if d.ego_inputs else {}  # 1.2 m/s in D
    return extra | {
        "images": torch.from_numpy(rng.integers(0, 256, (b, n, 3, d.image_height, d.image_width), dtype=np.uint8)),
        "bev_index": torch.from_numpy(geo)[None].repeat(b, 1, 1, 1, 1),
        "target": torch.tensor([[4.0, -5.0, 1.5]]).repeat(b, 1),
        "depth_labels": torch.from_numpy(rng.integers(0, d.n_depth_bins, (b, n, h, w), dtype=np.uint8)),
        "waypoints": torch.from_numpy(wp), "valid": torch.from_numpy(valid), "motion": torch.from_numpy(motion),
    }
