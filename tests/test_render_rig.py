"""The camera rig as data: CARLA -> base_link conversion, intrinsics, projection (no GL needed)."""

import math

import numpy as np
import pytest

from parksim.config import VehicleConfig
from parksim.render.rig import CAMERA_NAMES, camera_from_carla, e2e_parking_rig, intrinsics

V = VehicleConfig()
RIG = e2e_parking_rig(V)


def test_rig_names_size_and_intrinsics():
    assert RIG.names == CAMERA_NAMES == ("front", "left", "right", "rear")
    assert RIG.size == (400, 300)
    for cam in RIG:
        assert cam.frame_id == f"camera_{cam.name}_optical"
        assert math.degrees(cam.hfov) == pytest.approx(100.0)
        assert cam.K[0, 0] == pytest.approx(200.0 / math.tan(math.radians(50.0)))
        assert cam.K[0, 0] == cam.K[1, 1]
        assert (cam.K[0, 2], cam.K[1, 2]) == (199.5, 149.5)  # pixel centres at integers
        assert np.allclose(cam.T_base_cam @ cam.T_cam_base, np.eye(4))
        R = cam.T_base_cam[:3, :3]
        assert np.allclose(R.T @ R, np.eye(3)) and np.linalg.det(R) == pytest.approx(1.0)


def test_positions_follow_carla_with_y_flipped_and_rear_axle_origin():
    off = V.center_offset
    expect = {"front": (1.5 + off, 0.0, 1.5), "left": (off, 0.8, 1.5), "right": (off, -0.8, 1.5), "rear": (off - 2.2, 0.0, 1.5)}
    for name, p in expect.items():
        assert np.allclose(RIG[name].T_base_cam[:3, 3], p)


@pytest.mark.parametrize("name, forward, right", [
    ("front", (1, 0, 0), (0, -1, 0)),
    ("left", (0, math.cos(math.radians(40)), -math.sin(math.radians(40))), (1, 0, 0)),
    ("right", (0, -math.cos(math.radians(40)), -math.sin(math.radians(40))), (-1, 0, 0)),
    ("rear", (-math.cos(math.radians(30)), 0, -math.sin(math.radians(30))), (0, 1, 0)),
])
def test_optical_axes_in_base_link(name, forward, right):
    R = RIG[name].T_base_cam[:3, :3]
    assert np.allclose(R[:, 2], forward, atol=1e-12)  # optical z: viewing direction
    assert np.allclose(R[:, 0], right, atol=1e-12)  # optical x: image right
    assert R[2, 1] < 0  # optical y (image down) points down in the world


def test_project_unproject_round_trip_and_centre():
    cam = RIG["left"]
    rng = np.random.default_rng(0)
    uv = rng.uniform([0, 0], [399, 299], size=(50, 2))
    z = rng.uniform(0.5, 30.0, size=50)
    p = cam.unproject(uv, z)
    uv2, z2 = cam.project(p)
    assert np.allclose(uv2, uv) and np.allclose(z2, z)
    # a point on the optical axis lands on the principal point
    axis = cam.T_base_cam[:3, 3] + 5.0 * cam.T_base_cam[:3, 2]
    uv3, z3 = cam.project(axis)
    assert np.allclose(uv3, [[199.5, 149.5]]) and z3[0] == pytest.approx(5.0)


def test_calibration_record_and_custom_camera():
    cal = RIG.calibration()
    assert [c["name"] for c in cal] == list(CAMERA_NAMES)
    assert np.allclose(np.array(cal[0]["K"]), RIG["front"].K)
    cam = camera_from_carla("x", (0.0, 0.0, 2.0), 0.0, 0.0, center_offset=0.0, width=64, height=48, hfov_deg=90.0)
    assert np.allclose(cam.K, intrinsics(64, 48, math.radians(90.0)))
    assert cam.K[0, 0] == pytest.approx(32.0)


def test_a_missing_egl_is_a_clear_error(monkeypatch):
    import moderngl

    from parksim.render.gl import RendererUnavailable, create_context

    def broken(**kw):
        raise Exception("eglGetDisplay failed")

    monkeypatch.setattr(moderngl, "create_context", broken)
    with pytest.raises(RendererUnavailable, match="libegl1 libegl-mesa0 libgl1-mesa-dri"):
        create_context()
