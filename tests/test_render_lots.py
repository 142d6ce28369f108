"""Every preset of the layout family renders: the depth of the four cameras agrees with an
independent ray cast of the scene mesh that ``parksim task --export-mesh --with-ego`` writes (read
back from the .glb), and the RGB, semantics and BEV show the layout's parts (angled lines, kerbs,
pillars and walls)."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
import trimesh

from parksim.config import LOT_PRESETS
from parksim.render.bev import BEV_NONE, BEV_TARGET, bev_raster
from parksim.render.cli import export_mesh
from parksim.render.gl import Renderer, pose_matrix
from parksim.render.rig import e2e_parking_rig
from parksim.render.soup import CURB_WALL, LINE, TARGET_SLOT
from parksim.tasks import task_scene


def _glb_solids(path) -> np.ndarray:
    """(T, 3, 3) map-frame triangles of the exported solids and ego (the ground is the plane z = 0)."""
    sc = trimesh.load(path)
    tris = []
    for node in sc.graph.nodes_geometry:
        T, name = sc.graph[node]
        if name in ("solids", "ego"):
            v = trimesh.transform_points(sc.geometry[name].vertices, T)
            tris.append(v[sc.geometry[name].faces])
    return np.concatenate(tris)


def _ray_depths(tri: np.ndarray, cam, pose, uv: np.ndarray) -> np.ndarray:
    """Optical z of the first front face (or the ground) along each pixel's ray (Moller-Trumbore)."""
    T_map_cam = pose_matrix(*pose) @ cam.T_base_cam
    d = np.column_stack([uv, np.ones(len(uv))]) @ np.linalg.inv(cam.K).T @ T_map_cam[:3, :3].T  # optical z = 1
    o = T_map_cam[:3, 3]
    best = np.where(d[:, 2] < 0, -o[2] / np.minimum(d[:, 2], -1e-12), np.inf)
    e1, e2 = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
    front = np.einsum("rk,tk->rt", d, np.cross(e1, e2)) < 0
    p = np.cross(d[:, None, :], e2[None])
    det = np.einsum("tk,rtk->rt", e1, p)
    ok = front & (np.abs(det) > 1e-12)
    inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
    s = o - tri[:, 0]
    a = np.einsum("tk,rtk->rt", s, p) * inv
    q = np.cross(s, e1)
    b = np.einsum("rk,tk->rt", d, q) * inv
    t = np.einsum("tk,tk->t", e2, q)[None] * inv
    hit = ok & (a >= 0) & (b >= 0) & (a + b <= 1) & (t > 1e-6)
    return np.minimum(best, np.where(hit, t, np.inf).min(axis=1))


@pytest.mark.usefixtures("needs_renderer")
@pytest.mark.parametrize("name", tuple(LOT_PRESETS))
def test_depth_of_every_preset_agrees_with_a_ray_cast_of_the_exported_mesh(name, tmp_path):
    scene = task_scene("1", 16, 0, name)
    export_mesh(scene, str(tmp_path / "scene.glb"), with_ego=True)
    tri = _glb_solids(tmp_path / "scene.glb")
    rig = e2e_parking_rig(scene.config.vehicle)
    pose = scene.start.as_array()
    with Renderer(scene, lod_distance=np.inf) as r:
        views = r.render(pose)
    seen = set()
    for cam in rig:
        img = views[cam.name]
        seen |= set(np.unique(img.semantic).tolist())
        z = np.where(np.isfinite(img.depth), img.depth, 1e4).astype(np.float32)
        flat = (cv2.dilate(z, np.ones((3, 3))) - cv2.erode(z, np.ones((3, 3)))) < 0.02 * z
        rows, cols = np.nonzero(flat[1:-1, 1:-1])
        pick = np.random.default_rng(1).choice(len(rows), size=60, replace=False)
        v, u = rows[pick] + 1, cols[pick] + 1
        ref = _ray_depths(tri, cam, pose, np.column_stack([u, v]).astype(float))
        got = img.depth[v, u]
        assert np.array_equal(np.isinf(ref), np.isinf(got)), cam.name
        fin = np.isfinite(ref)
        assert np.abs(got[fin] - ref[fin]).max() < 0.01, cam.name
    assert {LINE, TARGET_SLOT} <= seen
    bev = bev_raster(scene, pose)
    assert (bev == BEV_TARGET).any() and (bev == BEV_NONE).any()
    if name in ("garage", "parallel"):
        assert CURB_WALL in seen  # the garage's walls and pillars, the parallel lot's kerbs
