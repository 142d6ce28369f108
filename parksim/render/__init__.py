"""Software rendering of the four surround cameras (RGB, z-depth, semantics) and the BEV raster.

``Renderer(scene).render((x, y, yaw))`` -> ``{name: CameraImage}`` for the rear-axle pose in
``map``; ``e2e_parking_rig()`` gives the cameras' intrinsics and extrinsics; ``bev_raster`` the
ego-centred ground-truth raster. See ``gl.py`` for the engine and ``rig.py`` for the frames.

The names below are imported on first use (PEP 562): importing ``parksim.render.cli`` to build
the ``parksim`` parser must not load trimesh, numba and OpenGL.
"""

from __future__ import annotations

import importlib

_HOMES = {
    "parksim.render.bev": ("BEV_CLASS_NAMES", "BevRasterizer", "BevSpec", "bev_raster"),
    "parksim.render.gl": ("CameraImage", "Renderer", "RendererUnavailable", "create_context"),
    "parksim.render.rig": ("CAMERA_NAMES", "Camera", "CameraRig", "e2e_parking_rig"),
    "parksim.render.scene_mesh": ("SceneMesh", "build_scene_mesh"),
    "parksim.render.soup": ("CLASS_NAMES",),
}
_MODULE_OF = {name: mod for mod, names in _HOMES.items() for name in names}

__all__ = [name for names in _HOMES.values() for name in names]


def __getattr__(name: str):
    mod = _MODULE_OF.get(name)
    if mod is None:
        raise AttributeError(f"module 'parksim.render' has no attribute {name!r}")
    value = getattr(importlib.import_module(mod), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
