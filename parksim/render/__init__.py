"""Software rendering of the four surround cameras (RGB, z-depth, semantics) and the BEV raster.

``Renderer(scene).render((x, y, yaw))`` -> ``{name: CameraImage}`` for the rear-axle pose in
``map``; ``e2e_parking_rig()`` gives the cameras' intrinsics and extrinsics; ``bev_raster`` the
ego-centred ground-truth raster. See ``gl.py`` for the engine and ``rig.py`` for the frames.
"""

from parksim.render.bev import BEV_CLASS_NAMES, BevRasterizer, BevSpec, bev_raster
from parksim.render.gl import CameraImage, Renderer, RendererUnavailable, create_context
from parksim.render.rig import CAMERA_NAMES, Camera, CameraRig, e2e_parking_rig
from parksim.render.scene_mesh import CLASS_NAMES, SceneMesh, build_scene_mesh

__all__ = ["BEV_CLASS_NAMES", "BevRasterizer", "BevSpec", "bev_raster", "CameraImage", "Renderer", "RendererUnavailable",
           "create_context", "CAMERA_NAMES", "Camera", "CameraRig", "e2e_parking_rig", "CLASS_NAMES",
           "SceneMesh", "build_scene_mesh"]
