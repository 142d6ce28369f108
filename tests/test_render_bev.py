"""The ground-truth BEV raster, the depth encoding and the mosaic picture (no GL needed)."""

import math

import numpy as np
import pytest

from parksim.render.bev import (
    BEV_DRIVABLE,
    BEV_NONE,
    BEV_TARGET,
    BEV_VEHICLE,
    BevRasterizer,
    BevSpec,
    bev_masks,
    bev_raster,
)
from parksim.render.encode import decode_jpeg, depth_to_mm, encode_jpeg, mm_to_depth
from parksim.render.gl import CameraImage
from parksim.render.mosaic import colorize_depth, mosaic
from parksim.tasks import Task, make_scene

SCENE = make_scene(Task("3", 16, 0))
SPEC = BevSpec()


def label_at(img, pose_xy_base):
    col, row = SPEC.to_pixels(np.asarray(pose_xy_base, float))
    return img[int(round(row)), int(round(col))]


def test_parked_in_the_target_the_slot_is_under_the_ego_and_neighbours_are_vehicles():
    g = SCENE.goal
    img = bev_raster(SCENE, (g.x, g.y, g.yaw))
    assert img.shape == (200, 200) and img.dtype == np.uint8
    off = SCENE.config.vehicle.center_offset
    assert label_at(img, (off, 0.0)) == BEV_TARGET  # the body centre sits on the slot centre
    pitch = SCENE.lot.config.slot_pitch
    assert label_at(img, (off, pitch)) == BEV_VEHICLE and label_at(img, (off, -pitch)) == BEV_VEHICLE
    assert label_at(img, (off + 5.0, 0.0)) == BEV_DRIVABLE  # reverse-in: the aisle lies ahead
    area = (img == BEV_TARGET).sum() * SPEC.resolution ** 2  # cells whose centres lie in the slot
    rim = (SCENE.slot.width + SCENE.slot.depth) * SPEC.resolution  # half a cell all round
    assert abs(area - SCENE.slot.width * SCENE.slot.depth) <= rim
    with_ego = bev_raster(SCENE, (g.x, g.y, g.yaw), BevSpec(include_ego=True))
    assert label_at(with_ego, (off, 0.0)) == BEV_VEHICLE


def test_orientation_left_is_left_and_forward_is_up():
    s = SCENE.start
    img = bev_raster(SCENE, (s.x, s.y, 0.0))
    # heading east along the aisle: rows 2 (north, left) and 1 (south, right) of parked cars
    left, right = img[:, :80], img[:, 120:]
    assert (left == BEV_VEHICLE).mean() > 0.15 and (right == BEV_VEHICLE).mean() > 0.10
    assert (img[:, 85:115] == BEV_DRIVABLE).mean() > 0.95  # the aisle runs up the middle
    # the target slot (row 1, south) is on the right
    cols = np.nonzero(img == BEV_TARGET)[1]
    assert len(cols) > 1000 and cols.min() > 100
    # turning the ego by 90 deg left turns the picture: the aisle now runs across
    img90 = bev_raster(SCENE, (s.x, s.y, math.pi / 2))
    assert (img90[85:115, :] == BEV_DRIVABLE).mean() > 0.95
    masks = bev_masks(img)
    assert masks.shape == (3, 200, 200) and not (masks.sum(0) > 1).any()


def test_outside_the_walls_is_not_drivable():
    img = bev_raster(SCENE, (1.0, 1.0, 0.0))  # near the south-west corner
    assert np.array_equal(img, BevRasterizer(SCENE)((1.0, 1.0, 0.0)))
    assert label_at(img, (-5.0, 0.0)) == BEV_NONE and label_at(img, (0.0, -5.0)) == BEV_NONE
    assert label_at(img, (3.0, 3.0)) == BEV_DRIVABLE


def test_depth_mm_encoding_round_trips():
    d = np.array([[0.0004, 0.5, 1.2344, 12.5, 65.535, 70.0, np.inf, np.nan]], np.float32)
    mm = depth_to_mm(d)
    assert mm.dtype == np.uint16
    assert mm.tolist() == [[0, 500, 1234, 12500, 65535, 0, 0, 0]]
    r = mm_to_depth(mm)
    assert np.isinf(r[0, 0]) and r[0, 2] == pytest.approx(1.234)


def test_jpeg_and_mosaic():
    rng = np.random.default_rng(0)
    rgb = np.full((300, 400, 3), 120, np.uint8)
    rgb[100:200, 100:300] = (200, 30, 30)
    back = decode_jpeg(encode_jpeg(rgb))
    assert back.shape == rgb.shape and np.abs(back.astype(int) - rgb).mean() < 3
    depth = rng.uniform(0.5, 40, (300, 400)).astype(np.float32)
    depth[:50] = np.inf
    views = {n: CameraImage(rgb, depth, np.zeros((300, 400), np.uint8)) for n in ("front", "left", "right", "rear")}
    img = mosaic(views, title="t")
    assert img.dtype == np.uint8 and img.shape[0] > 600 and img.shape[1] > 1600
    c = colorize_depth(depth)
    assert (c[:50] == 0).all() and c[50:].any()
