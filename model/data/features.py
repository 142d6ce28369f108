"""The one input builder shared by training, evaluation and closed-loop driving.

Training reads images that preprocessing passed through :func:`prepare_images` and assembles each sample
with :func:`assemble_inputs`; the :class:`model.predict.Planner` calls :func:`inputs_from_frame`, which is
exactly those two functions on a live frame. So training and deployment cannot see different inputs.

Model inputs of one sample (numpy; the DataLoader batches them):

* ``images``    (Ncam, 3, H, W) uint8 RGB, cameras in ``DataConfig.cameras`` order (normalized inside the net)
* ``target``    (3,) float32 target slot pose x, y [m], yaw [rad] in ``base_link`` of the current frame
* ``bev_index`` (Ncam, D, h, w) int32: the BEV cell (row * size + col) each frustum point (depth bin d of
  feature pixel (r, c)) falls into, -1 when outside the grid — the LSS geometry, from the calibration
* ``ego``       (3,) float32, only with ``DataConfig.ego_inputs``: :func:`ego_features` of the car's signed
  speed [m/s] and gear (training: the recorded frame's; closed loop: the observation's vehicle state)
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass

import cv2
import numpy as np

from model.configs import BEVConfig, DataConfig

DEPTH_IGNORE = 255


@dataclass(frozen=True)
class CameraModel:
    """A camera's calibration as the model needs it (same fields as the reader's CameraCalibration):
    image ``width`` x ``height`` [px], intrinsics ``K`` (3, 3), ``T_base_cam`` (4, 4) optical -> base_link."""

    width: int
    height: int
    K: np.ndarray
    T_base_cam: np.ndarray


def calibration_to_arrays(calibration: dict, cameras) -> dict:
    """Calibration dict -> plain arrays (for npz caches and checkpoints)."""
    return {
        "size": np.array([[calibration[c].width, calibration[c].height] for c in cameras], dtype=np.int64),
        "K": np.stack([np.asarray(calibration[c].K, dtype=np.float64) for c in cameras]),
        "T_base_cam": np.stack([np.asarray(calibration[c].T_base_cam, dtype=np.float64) for c in cameras]),
    }


def calibration_from_arrays(arrays: dict, cameras) -> dict:
    """Inverse of :func:`calibration_to_arrays`: name -> CameraModel."""
    return {c: CameraModel(int(arrays["size"][i][0]), int(arrays["size"][i][1]), np.asarray(arrays["K"][i]),
                           np.asarray(arrays["T_base_cam"][i])) for i, c in enumerate(cameras)}


def prepare_images(rgb: dict, cfg: DataConfig) -> np.ndarray:
    """Camera images dict name -> (H0, W0, 3) uint8 RGB -> (Ncam, 3, H, W) uint8, resized (area filter)."""
    out = np.empty((len(cfg.cameras), 3, cfg.image_height, cfg.image_width), dtype=np.uint8)
    for i, cam in enumerate(cfg.cameras):
        if cam not in rgb:
            raise KeyError(f"camera {cam!r} missing from the frame (have {sorted(rgb)})")
        img = np.asarray(rgb[cam])
        if img.ndim != 3 or img.shape[2] != 3 or img.dtype != np.uint8:
            raise ValueError(f"camera {cam!r}: expected (H, W, 3) uint8, got {img.shape} {img.dtype}")
        if img.shape[:2] != (cfg.image_height, cfg.image_width):
            img = cv2.resize(img, (cfg.image_width, cfg.image_height), interpolation=cv2.INTER_AREA)
        out[i] = img.transpose(2, 0, 1)
    return out


def _centres(n_in: int, n_out: int) -> np.ndarray:
    """Pixel index (integer-centre convention) nearest to the centre of each of n_out cells over n_in pixels."""
    return np.clip(np.floor((np.arange(n_out) + 0.5) * (n_in / n_out)), 0, n_in - 1).astype(np.int64)  # round(c - 0.5)


def depth_labels(depth: dict, cfg: DataConfig) -> np.ndarray:
    """Depth-bin labels on the feature grid: depth dict name -> (H0, W0) float32 z-depth [m] ->
    (Ncam, h, w) uint8: the bin of the depth along each feature pixel's ray (the rendered depth at the cell's
    centre pixel, the ray :func:`frustum_points` lifts along), DEPTH_IGNORE where that is invalid (<= 0,
    non-finite: no return) or outside [depth_min, depth_max)."""
    h, w = cfg.feature_hw
    if cfg.n_depth_bins >= DEPTH_IGNORE:
        raise ValueError("too many depth bins for uint8 labels")
    out = np.full((len(cfg.cameras), h, w), DEPTH_IGNORE, dtype=np.uint8)
    for i, cam in enumerate(cfg.cameras):
        d = np.asarray(depth[cam], dtype=np.float32)
        m = d[np.ix_(_centres(d.shape[0], h), _centres(d.shape[1], w))]
        b = np.floor((m - cfg.depth_min) / cfg.depth_step)
        ok = np.isfinite(m) & (m > 0) & (b >= 0) & (b < cfg.n_depth_bins)
        out[i][ok] = b[ok].astype(np.uint8)
    return out


def depth_bin_centres(cfg: DataConfig) -> np.ndarray:
    """(D,) z-depth [m] at the centre of each bin."""
    return cfg.depth_min + (np.arange(cfg.n_depth_bins) + 0.5) * cfg.depth_step


def frustum_points(calibration: dict, cfg: DataConfig) -> np.ndarray:
    """The LSS frustum in base_link: (Ncam, D, h, w, 3) float64 [m].

    ``calibration`` maps camera name -> object with ``width``, ``height``, ``K`` (3, 3) and ``T_base_cam``
    (4, 4) (optical frame -> base_link). Feature pixel (r, c) looks through the original-image pixel nearest
    to its cell's centre (pixel centres at integers, as K) — the pixel whose depth labels it; bin d sits at
    z-depth ``depth_bin_centres``.
    """
    h, w = cfg.feature_hw
    z = depth_bin_centres(cfg)
    pts = np.empty((len(cfg.cameras), z.size, h, w, 3))
    for i, cam in enumerate(cfg.cameras):
        c = calibration[cam]
        uu, vv = np.meshgrid(_centres(c.width, w).astype(float), _centres(c.height, h).astype(float))  # (h, w)
        rays = np.linalg.solve(np.asarray(c.K, dtype=np.float64), np.stack([uu, vv, np.ones_like(uu)]).reshape(3, -1))
        p_cam = rays.reshape(3, 1, h, w) * z.reshape(1, -1, 1, 1)  # (3, D, h, w)
        t = np.asarray(c.T_base_cam, dtype=np.float64)
        p = np.einsum("ij,jdhw->dhwi", t[:3, :3], p_cam) + t[:3, 3]
        pts[i] = p
    return pts


def bev_cells(xy: np.ndarray, bev: BEVConfig) -> tuple[np.ndarray, np.ndarray]:
    """Row and column (int64, possibly outside [0, size)) of base_link points xy (..., 2)."""
    row = np.floor((bev.x_range - xy[..., 0]) / bev.res_x).astype(np.int64)
    col = np.floor((bev.y_range - xy[..., 1]) / bev.res_y).astype(np.int64)
    return row, col


def bev_cell_centres(bev: BEVConfig, down: int = 1) -> np.ndarray:
    """(size/down, size/down, 2) base_link x, y [m] of the cell centres of the grid downsampled by ``down``."""
    n = bev.size // down
    x = bev.x_range - (np.arange(n) + 0.5) * bev.res_x * down
    y = bev.y_range - (np.arange(n) + 0.5) * bev.res_y * down
    xx, yy = np.meshgrid(x, y, indexing="ij")
    return np.stack([xx, yy], -1)


def calibration_key(calibration: dict, cameras) -> str:
    h = hashlib.sha1()
    for cam in cameras:
        c = calibration[cam]
        h.update(f"{cam}:{int(c.width)}x{int(c.height)}".encode())
        h.update(np.ascontiguousarray(c.K, dtype=np.float64).tobytes())
        h.update(np.ascontiguousarray(c.T_base_cam, dtype=np.float64).tobytes())
    return h.hexdigest()


_GEOMETRY: dict = {}


def bev_index(calibration: dict, cfg: DataConfig, bev: BEVConfig) -> np.ndarray:
    """(Ncam, D, h, w) int32 flat BEV cell of every frustum point, -1 outside the grid or the z range.
    Cached per (calibration, configs); the returned array is read-only."""
    key = (calibration_key(calibration, cfg.cameras), cfg, bev)
    if key not in _GEOMETRY:
        p = frustum_points(calibration, cfg)
        row, col = bev_cells(p[..., :2], bev)
        ok = (row >= 0) & (row < bev.size) & (col >= 0) & (col < bev.size) & (p[..., 2] >= bev.z_min) & (
            p[..., 2] <= bev.z_max)
        idx = np.where(ok, row * bev.size + col, -1).astype(np.int32)
        idx.setflags(write=False)
        if len(_GEOMETRY) > 16:
            _GEOMETRY.clear()
        _GEOMETRY[key] = idx
    return _GEOMETRY[key]


EGO_DIM = 3


def ego_features(speed: float, gear: int) -> np.ndarray:
    """The ego input (3,) float32: [signed speed along the heading [m/s], 1 in D else 0, 1 in R else 0]
    (``gear``: :class:`parksim.vehicle.Gear` as an int, P 0, R 1, N 2, D 3)."""
    from parksim.vehicle import Gear

    speed, gear = float(speed), int(gear)
    if not np.isfinite(speed) or gear not in set(Gear):
        raise ValueError(f"ego speed must be finite and gear one of P, R, N, D; got {speed}, {gear}")
    return np.array([speed, float(gear == Gear.D), float(gear == Gear.R)], dtype=np.float32)


def assemble_inputs(images: np.ndarray, target: np.ndarray, geometry: np.ndarray,
                    ego: np.ndarray | None = None) -> dict:
    """One sample's model inputs from prepared images (Ncam, 3, H, W) uint8, the target pose (3,) in the
    ego frame and the BEV geometry from :func:`bev_index`; ``ego`` (3,) from :func:`ego_features` (only for
    a config with ``ego_inputs``; then the item has an ``ego`` key)."""
    images = np.asarray(images)
    if images.dtype != np.uint8 or images.ndim != 4 or images.shape[1] != 3:
        raise ValueError(f"images must be (Ncam, 3, H, W) uint8, got {images.shape} {images.dtype}")
    target = np.asarray(target, dtype=np.float32)
    if target.shape != (3,) or not np.all(np.isfinite(target)):
        raise ValueError(f"target must be a finite (3,) pose, got {target}")
    item = {"images": images, "target": target, "bev_index": geometry}
    if ego is not None:
        ego = np.asarray(ego, dtype=np.float32)
        if ego.shape != (EGO_DIM,) or not np.all(np.isfinite(ego)):
            raise ValueError(f"ego must be a finite ({EGO_DIM},) vector, got {ego}")
        item["ego"] = ego
    return item


def inputs_from_frame(rgb: dict, target: np.ndarray, calibration: dict, cfg: DataConfig, bev: BEVConfig,
                      ego: tuple[float, int] | None = None) -> dict:
    """Model inputs of a live frame: camera dict of (H0, W0, 3) uint8 images, the target in the ego frame
    and ``ego`` = (signed speed [m/s], gear int), used when ``cfg.ego_inputs`` (then required)."""
    feats = None
    if cfg.ego_inputs:
        if ego is None:
            raise ValueError("this planner takes the ego speed and gear as inputs: pass ego=(speed, gear)")
        feats = ego_features(*ego)
    return assemble_inputs(prepare_images(rgb, cfg), target, bev_index(calibration, cfg, bev), feats)
