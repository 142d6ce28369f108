"""Left-right mirror augmentation: a training sample as the same scene reflected in the car's x-z plane.

Reflecting the world in ``base_link``'s x-z plane (y -> -y) maps a parking manoeuvre into the slot on the
car's left onto one into the slot on its right. With a camera rig that is itself mirror-symmetric, what the
reflected world shows each camera is exactly the horizontally flipped image of its mirror partner (front
and rear are their own partners; left and right swap), so the reflected sample needs no rendering:

* images (Ncam, 3, H, W) and depth labels (Ncam, h, w): cameras permuted to their partners, flipped along W;
* target and waypoints (x, y, theta) in ``base_link``: y -> -y, theta -> -theta;
* motion, validity and the ego speed and gear: unchanged (a reflection keeps the driving direction).

The BEV geometry (``bev_index``) is unchanged: camera k of the reflected sample looks through camera k's
own calibration, which the symmetry makes the reflection of its partner's.

:func:`mirror_permutation` checks the symmetry on the calibration (it raises for a rig without it); the
flip is exact when the principal point of each image sits at its centre, (W - 1) / 2.

:func:`reflects` is the rule of ``DataConfig.reflect_left`` (the planner made equivariant by construction:
a sample, or a live frame, whose target lies on the car's left is planned as its reflection).
"""

from __future__ import annotations

import numpy as np

# base_link reflection (y -> -y) and the horizontal image flip in the optical frame (x -> -x)
_M = np.diag([1.0, -1.0, 1.0])
_F = np.diag([-1.0, 1.0, 1.0])


def mirror_permutation(calibration: dict, cameras, tol_m: float = 1e-3, tol_rad: float = 1e-3,
                       tol_px: float = 0.6) -> tuple[int, ...]:
    """The index of each camera's mirror partner, for ``cameras`` (names) with ``calibration`` (name ->
    object with ``width``, ``height``, ``K`` (3, 3), ``T_base_cam`` (4, 4) optical -> base_link).

    Camera j is camera i's partner when its pose is camera i's reflected (position y -> -y, rotation
    ``M R F``) within ``tol_m`` / ``tol_rad``, its image size is the same and its intrinsics are camera i's
    with the principal point flipped (cx -> W - 1 - cx) within ``tol_px``. Raises ValueError naming the
    camera that has no partner.
    """
    cameras = list(cameras)
    perm = []
    for cam in cameras:
        c = calibration[cam]
        t = np.asarray(c.T_base_cam, dtype=np.float64)
        r_want, p_want = _M @ t[:3, :3] @ _F, _M @ t[:3, 3]
        k_want = np.asarray(c.K, dtype=np.float64).copy()
        k_want[0, 2] = c.width - 1 - k_want[0, 2]
        found = None
        for j, other in enumerate(cameras):
            o = calibration[other]
            to = np.asarray(o.T_base_cam, dtype=np.float64)
            angle = np.arccos(np.clip((np.trace(r_want.T @ to[:3, :3]) - 1) / 2, -1.0, 1.0))
            if ((o.width, o.height) == (c.width, c.height) and np.linalg.norm(to[:3, 3] - p_want) <= tol_m
                    and angle <= tol_rad and np.abs(np.asarray(o.K, dtype=np.float64) - k_want).max() <= tol_px):
                found = j
                break
        if found is None:
            raise ValueError(f"camera {cam!r} has no mirror partner in the rig (pose y -> -y and the image "
                             "flipped): mirror augmentation needs a left-right symmetric rig")
        perm.append(found)
    return tuple(perm)


def mirror_pose(pose: np.ndarray) -> np.ndarray:
    """(..., 3) x, y [m], theta [rad] in ``base_link`` -> the reflected (x, -y, -theta), same dtype."""
    out = np.array(pose, copy=True)
    out[..., 1] = -out[..., 1]
    out[..., 2] = -out[..., 2]
    return out


def mirror_views(views: np.ndarray, perm) -> np.ndarray:
    """(Ncam, ..., W) per-camera images or labels -> the reflected views: camera k shows its partner
    ``perm[k]``'s view, flipped along the last axis (a contiguous copy)."""
    return np.ascontiguousarray(np.asarray(views)[list(perm)][..., ::-1])


def reflects(target) -> bool:
    """Whether ``DataConfig.reflect_left`` reflects a sample or frame with this target (x, y [m], theta) in
    ``base_link``: its target lies on the car's left, y > 0 (a target straight ahead or behind is not)."""
    return bool(np.asarray(target)[1] > 0)
