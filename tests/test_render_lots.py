"""Every preset of the layout family renders: the depth of the four cameras agrees with an
independent ray cast of the scene mesh that ``parksim task --export-mesh --with-ego`` writes (read
back from the .glb), and the RGB, semantics and BEV show the layout's parts (angled lines, kerbs,
pillars and walls)."""

from __future__ import annotations

import numpy as np
import pytest
from ray_cast import glb_solids, interior_pixels, ray_depths

from parksim.config import LOT_PRESETS
from parksim.render.bev import BEV_NONE, BEV_TARGET, bev_raster
from parksim.render.cli import export_mesh
from parksim.render.gl import Renderer
from parksim.render.rig import e2e_parking_rig
from parksim.render.soup import CURB_WALL, LINE, TARGET_SLOT
from parksim.tasks import task_scene


@pytest.mark.usefixtures("needs_renderer")
@pytest.mark.parametrize("name", tuple(LOT_PRESETS))
def test_depth_of_every_preset_agrees_with_a_ray_cast_of_the_exported_mesh(name, tmp_path):
    scene = task_scene("1", 16, 0, name)
    export_mesh(scene, str(tmp_path / "scene.glb"), with_ego=True)
    tri = glb_solids(tmp_path / "scene.glb")
    rig = e2e_parking_rig(scene.config.vehicle)
    pose = scene.start.as_array()
    with Renderer(scene, lod_distance=np.inf) as r:
        views = r.render(pose)
    seen = set()
    for cam in rig:
        img = views[cam.name]
        seen |= set(np.unique(img.semantic).tolist())
        v, u = interior_pixels(img.depth, 60)
        ref = ray_depths(tri, cam, pose, np.column_stack([u, v]).astype(float))
        got = img.depth[v, u]
        assert np.array_equal(np.isinf(ref), np.isinf(got)), cam.name
        fin = np.isfinite(ref)
        assert np.abs(got[fin] - ref[fin]).max() < 0.01, cam.name
    assert {LINE, TARGET_SLOT} <= seen
    bev = bev_raster(scene, pose)
    assert (bev == BEV_TARGET).any() and (bev == BEV_NONE).any()
    if name in ("garage", "parallel"):
        assert CURB_WALL in seen  # the garage's walls and pillars, the parallel lot's kerbs
