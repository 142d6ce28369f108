"""Planner inputs for the tests that call a ``Planner`` directly: the camera models of E2E Parking's rig on
the default vehicle, and frames of random images and targets (``Planner.predict_frames``'s items)."""

import numpy as np

from model.data.features import CameraModel
from parksim.config import SimConfig
from parksim.render import e2e_parking_rig


def planner_rig() -> dict:
    """Camera name -> :class:`model.data.features.CameraModel` of the default vehicle's rig."""
    return {c.name: CameraModel(c.width, c.height, c.K, c.T_base_cam)
            for c in e2e_parking_rig(SimConfig.preset("default").vehicle)}


def planner_frames(n: int, seed: int = 0, ego: bool = False) -> list[tuple]:
    """``n`` frames ``(images, target, None)`` of random 300 x 400 images and a random target (x, y, yaw) in
    ``base_link``; with ``ego`` each frame ends with a random ego state ``(speed, gear)`` too. The same
    ``seed`` gives the same frames."""
    rng = np.random.default_rng(seed)
    frames = []
    for _ in range(n):
        images = {name: rng.integers(0, 256, (300, 400, 3), dtype=np.uint8) for name in planner_rig()}
        target = np.array([rng.uniform(-8, 8), rng.uniform(-8, 8), rng.uniform(-3, 3)])
        frames.append((images, target, None, (float(rng.uniform(-1, 1)), int(rng.choice([1, 3])))) if ego
                      else (images, target, None))
    return frames
