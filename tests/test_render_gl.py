"""The OpenGL renderer against geometry: known boxes, published calibration, an independent ray
caster, the ground plane, side cameras and determinism.

Needs a headless EGL context: without one these tests skip, except under CI (``CI`` set), where
they must run.
"""

import dataclasses
import math
import os

import cv2
import numpy as np
import pytest
import trimesh
from ray_cast import interior_pixels, ray_depths

from parksim.lot import Obstacle
from parksim.render.gl import Renderer, RendererUnavailable, pose_matrix
from parksim.render.rig import e2e_parking_rig
from parksim.render.scene_mesh import PHASE_ASPHALT, PHASE_SOLID, SceneMesh, _hull, box_points
from parksim.render.soup import CAR, EGO, GROUND, LINE, SKY, TARGET_SLOT, TriSoup
from parksim.tasks import Task, make_scene

SCENE = make_scene(Task("3", 16, 0))
RIG = e2e_parking_rig(SCENE.config.vehicle)


def renderer(*args, **kw) -> Renderer:
    try:
        return Renderer(*args, **kw)
    except RendererUnavailable as e:
        if os.environ.get("CI"):
            raise
        pytest.skip(f"no headless EGL here: {e}")


def render_with(pose, *renderers) -> list:
    """The views of each renderer at ``pose``; every renderer is closed afterwards."""
    try:
        return [r.render(pose) for r in renderers]
    finally:
        for r in renderers:
            r.close()


@pytest.fixture(scope="module")
def full():
    r = renderer(SCENE, lod_distance=math.inf)
    yield r
    r.close()


def solid_mesh(soups) -> SceneMesh:
    return SceneMesh.from_parts([(s, None, PHASE_SOLID) for s in soups])


def map_of(pose, p_base):
    return np.asarray(p_base, float) @ pose_matrix(*pose)[:3, :3].T + pose_matrix(*pose)[:3, 3]


def test_box_at_known_distance_lands_on_predicted_pixels_with_exact_depth():
    cam = RIG["front"]
    cx = cam.T_base_cam[0, 3]
    dist, half_w, half_h = 8.0, 1.0, 0.5
    pts = box_points(2.0, 2 * half_w, 1.5 - half_h, 1.5 + half_h) + np.array([cx + dist + 1.0, 0.0, 0.0])
    box = TriSoup.make(_hull(pts), (0.5, 0.5, 0.5), CAR)
    r = renderer(solid_mesh([box]), rig=RIG, background=False)
    try:
        img = r.render((0.0, 0.0, 0.0))["front"]
    finally:
        r.close()
    f = cam.K[0, 0]
    u0, u1 = 199.5 - f * half_w / dist, 199.5 + f * half_w / dist
    v0, v1 = 149.5 - f * half_h / dist, 149.5 + f * half_h / dist
    expect = np.zeros((300, 400), bool)
    expect[math.ceil(v0):math.floor(v1) + 1, math.ceil(u0):math.floor(u1) + 1] = True  # pixel centres inside
    got = img.semantic == CAR
    assert np.array_equal(got, expect)
    assert np.abs(img.depth[got] - dist).max() < 0.01
    assert np.all(img.depth[~got] == 0.0)  # nothing else drawn (no background)
    assert np.all(img.rgb[got] == img.rgb[got][0]) and img.rgb[got][0].max() > 0


@pytest.mark.parametrize("name", ["front", "left", "right", "rear"])
def test_points_project_through_published_calibration(name):
    cam = RIG[name]
    pose = (10.0, 5.0, 0.7)
    targets = np.array([[60.0, 50.0], [340.0, 70.0], [199.5, 149.5], [80.0, 250.0], [330.0, 240.0]])
    depth = np.array([5.0, 7.0, 6.0, 4.0, 8.0])
    p_base = cam.unproject(targets, depth)
    spheres = []
    for p in map_of(pose, p_base):
        s = trimesh.creation.icosphere(subdivisions=2, radius=0.1)
        spheres.append(TriSoup.make(s.triangles + p, (0.7, 0.2, 0.2), CAR))
    r = renderer(solid_mesh(spheres), rig=RIG, background=False)
    try:
        img = r.render(pose)[name]
    finally:
        r.close()
    uv, _ = cam.project(p_base)  # independent of the GL path: published K and T_base_cam
    n, labels, stats, cents = cv2.connectedComponentsWithStats((img.semantic == CAR).astype(np.uint8))
    assert n - 1 == len(targets)
    for c in cents[1:]:
        assert np.min(np.linalg.norm(uv - c, axis=1)) < 1.0


def _ray_depths(scene_mesh, rig, cam, pose, uv):
    """Independent oracle: :func:`ray_cast.ray_depths` over every full-detail front face (the ego's too) plus
    the ground plane."""
    ch = [c for c in scene_mesh.chunks if c.phase == PHASE_SOLID]
    tri = np.concatenate([scene_mesh.solids.triangles[c.first:c.first + c.count] for c in ch]).astype(float)
    tri = np.concatenate([tri, map_of(pose, scene_mesh.ego.triangles.reshape(-1, 3)).reshape(-1, 3, 3)])
    return ray_depths(tri, cam, pose, uv)


@pytest.mark.parametrize("name", ["front", "left", "right", "rear"])
def test_depth_matches_an_independent_ray_caster(full, name):
    cam = RIG[name]
    pose = SCENE.start.as_array()
    img = full.render(pose)[name]
    z = img.depth
    v, u = interior_pixels(z, 150)  # interior pixels only (no silhouette edge)
    ref = _ray_depths(full.mesh, RIG, cam, pose, np.column_stack([u, v]).astype(float))
    got = z[v, u]
    assert np.array_equal(np.isinf(ref), np.isinf(got))
    fin = np.isfinite(ref)
    assert np.abs(got[fin] - ref[fin]).max() < 0.01


def test_ground_pixels_back_project_onto_the_ground(full):
    pose = SCENE.start.as_array()
    views = full.render(pose)
    seen = set()
    for cam in RIG:
        img = views[cam.name]
        m = np.isin(img.semantic, (GROUND, LINE, TARGET_SLOT))
        v, u = np.nonzero(m)
        seen |= set(np.unique(img.semantic[m]).tolist())
        p = map_of(pose, cam.unproject(np.column_stack([u, v]).astype(float), img.depth[v, u]))
        assert np.abs(p[:, 2]).max() < 0.01, cam.name
        assert np.all(np.isinf(img.depth[img.semantic == SKY]))
    assert seen == {GROUND, LINE, TARGET_SLOT}


def test_ego_body_shows_at_the_bottom_of_the_side_views(full):
    views = full.render(SCENE.start.as_array())
    for name in ("left", "right"):
        sem = views[name].semantic
        assert (sem[-5:] == EGO).mean() > 0.9
        assert not (sem[:150] == EGO).any()
    assert not (views["front"].semantic[:200] == EGO).any()


def _scene_with(cars):
    lot = SCENE.lot
    return dataclasses.replace(SCENE, static_cars=tuple(cars), obstacles=tuple(cars) + lot.static)


def _car_at(pose, x_base, y_base, name="probe"):
    x, y = map_of(pose, [[x_base, y_base, 0.0]])[0, :2]
    return Obstacle(name, "car", float(x), float(y), float(pose[2]), 4.7, 1.85, 1.45, "sedan", (0.8, 0.1, 0.1))


@pytest.mark.parametrize("side, seen, unseen", [(1, "left", "right"), (-1, "right", "left")])
def test_a_car_beside_the_ego_shows_in_that_side_camera_only(side, seen, unseen):
    slot, lot, off = SCENE.slot, SCENE.lot, SCENE.config.vehicle.center_offset
    pose = (slot.x - off, (lot.aisle[1] + lot.aisle[3]) / 2, 0.0)
    r = renderer(_scene_with([_car_at(pose, off, side * 2.6)]))
    try:
        views = r.render(pose)
    finally:
        r.close()
    assert (views[seen].semantic == CAR).mean() > 0.10
    assert not (views[unseen].semantic == CAR).any()


def test_left_and_right_within_the_front_and_rear_images():
    slot, lot, off = SCENE.slot, SCENE.lot, SCENE.config.vehicle.center_offset
    pose = (slot.x - off, (lot.aisle[1] + lot.aisle[3]) / 2, 0.0)
    r = renderer(_scene_with([_car_at(pose, 14.0, 2.5, "ahead_left"), _car_at(pose, -12.0, 2.5, "behind_left")]))
    try:
        views = r.render(pose)
    finally:
        r.close()
    for name, expect_left_half in (("front", True), ("rear", False)):
        v, u = np.nonzero(views[name].semantic == CAR)
        assert len(u) > 200
        assert (u.mean() < 199.5) == expect_left_half, name


def test_same_state_gives_identical_images_and_frames_are_never_overwritten(full):
    p1 = SCENE.start.as_array()
    p2 = p1 + np.array([1.3, -0.2, 0.05])
    a = full.render(p1)
    kept = {n: (v.rgb.copy(), v.depth.copy(), v.semantic.copy()) for n, v in a.items()}
    b = full.render(p2)
    c = full.render(p1)
    for n in RIG.names:
        assert np.array_equal(a[n].rgb, kept[n][0]) and np.array_equal(a[n].depth, kept[n][1])
        assert np.array_equal(a[n].semantic, kept[n][2])
        assert np.array_equal(c[n].rgb, a[n].rgb) and np.array_equal(c[n].depth, a[n].depth)
        assert np.array_equal(c[n].semantic, a[n].semantic)
    assert not np.array_equal(b["front"].rgb, a["front"].rgb)
    r2 = renderer(SCENE, lod_distance=math.inf)
    try:
        d = r2.render(p1)
    finally:
        r2.close()
    for n in RIG.names:
        assert np.array_equal(d[n].rgb, a[n].rgb) and np.array_equal(d[n].depth, a[n].depth)


def test_rgb_only_render_gives_the_same_colour_without_depth_or_semantics(full):
    pose = SCENE.start.as_array() + np.array([0.7, -0.1, 0.08])
    a = full.render(pose)
    b = full.render(pose, depth=False)
    for n in RIG.names:
        assert np.array_equal(b[n].rgb, a[n].rgb)
        assert b[n].depth is None and b[n].semantic is None
    c = full.render(pose)  # a full frame after an RGB-only one reads its own depth
    for n in RIG.names:
        assert np.array_equal(c[n].depth, a[n].depth) and np.array_equal(c[n].semantic, a[n].semantic)


def test_scene_meshes_are_shared_by_the_spawns_of_a_slot_and_equal_a_fresh_build():
    from parksim.render.scene_mesh import build_scene_mesh, scene_mesh

    a, b = make_scene(Task("5", 3, 7)), make_scene(Task("5", 20, 7))
    other = make_scene(Task("6", 3, 7))
    m = scene_mesh(a)
    assert scene_mesh(b) is m and scene_mesh(other) is not m  # same cars and slot; another slot
    assert scene_mesh(make_scene(Task("5", 3, 8))) is not m  # another seed parks other cars
    fresh = build_scene_mesh(a)
    assert np.array_equal(m.solids.triangles, fresh.solids.triangles) and len(m.chunks) == len(fresh.chunks)
    with pytest.raises(ValueError):
        m.solids.triangles[0, 0, 0] = 1.0  # shared: read-only
    pose = b.start.as_array()
    v1, v2 = render_with(pose, renderer(b), renderer(build_scene_mesh(b), e2e_parking_rig(b.config.vehicle)))
    for n in RIG.names:
        assert np.array_equal(v1[n].rgb, v2[n].rgb) and np.array_equal(v1[n].depth, v2[n].depth)


def test_background_equals_drawn_ground_and_culling_changes_nothing():
    """The per-camera ground/sky background and frustum culling are pure speed-ups: drawing the
    asphalt tiles and sky dome, and every chunk in every view, gives the same ground depth and
    the same objects."""
    pose = SCENE.start.as_array() + np.array([0.4, 0.3, 0.1])
    a, b = render_with(pose, renderer(SCENE), renderer(SCENE, background=False, cull=False))
    for n in RIG.names:
        sa, sb = a[n].semantic, b[n].semantic
        assert (sa != sb).mean() < 0.002, n  # a few pixels where the sky dome meets the horizon
        both = (sa == sb) & np.isfinite(a[n].depth) & np.isfinite(b[n].depth)
        assert np.abs(a[n].depth[both] - b[n].depth[both]).max() < 0.01
        assert (sa == CAR).sum() == (sb == CAR).sum()


def test_one_draw_per_command_without_multi_draw_indirect_matches(full):
    pose = SCENE.start.as_array() + np.array([2.0, 0.1, -0.1])
    a = full.render(pose)
    full._multi_draw = False
    try:
        b = full.render(pose)
    finally:
        full._multi_draw = True
    for n in RIG.names:
        assert np.array_equal(a[n].rgb, b[n].rgb) and np.array_equal(a[n].depth, b[n].depth)


def test_far_cars_use_stand_ins_without_changing_what_is_seen(full):
    pose = SCENE.start.as_array()
    lod = renderer(SCENE, lod_distance=15.0)
    try:
        a, b = full.render(pose)["front"], lod.render(pose)["front"]
    finally:
        lod.close()
    assert (a.semantic != b.semantic).mean() < 0.01
    assert full.mesh.n_triangles > 5000 and len(full.mesh.chunks) > 60
    assert any(c.lod_count < c.count for c in full.mesh.chunks)
    assert all(c.phase != PHASE_ASPHALT or c.count == 2 for c in full.mesh.chunks)
