"""``parksim render`` and the mesh export, called through their argparse handlers."""

import argparse

import cv2
import numpy as np
import pytest
import trimesh

from parksim.errors import UserError
from parksim.render.cli import add_render_command, export_mesh
from parksim.tasks import Task, make_scene


def parse(argv):
    parser = argparse.ArgumentParser(prog="parksim")
    add_render_command(parser.add_subparsers(dest="command"))
    return parser.parse_args(argv)


@pytest.mark.usefixtures("needs_renderer")
def test_render_writes_a_labelled_mosaic(tmp_path):
    out = tmp_path / "views.png"
    args = parse(["render", "--slot", "H3", "--spawn", "5", "--seed", "2", "--out", str(out), "--bev"])
    assert args.func(args) == 0
    img = cv2.imread(str(out))
    assert img is not None and img.shape[0] > 600 and img.shape[1] > 2000


@pytest.mark.parametrize("argv", [
    ["render", "--slot", "16", "--out", "x.png"],
    ["render", "--slot", "H16", "--out", "x.png"],
    ["render", "--slot", "3", "--spawn", "33", "--out", "x.png"],
    ["render", "--slot", "3", "--out", "x.bmp"],
    ["render", "--slot", "3", "--out", "/no/such/folder/x.png"],
    ["render", "--slot", "3", "--pose", "1,2", "--out", "x.png"],
])
def test_bad_input_is_a_user_error(argv, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    args = parse(argv)
    with pytest.raises(UserError):
        args.func(args)


def test_export_mesh_is_in_the_map_frame(tmp_path):
    scene = make_scene(Task("3", 16, 0))
    export_mesh(scene, str(tmp_path / "no_ego.glb"))
    assert "ego" not in set(trimesh.load(str(tmp_path / "no_ego.glb")).geometry)  # by default: no ghost car
    path = tmp_path / "scene.glb"
    export_mesh(scene, str(path), with_ego=True)
    sc = trimesh.load(str(path))
    assert {"solids", "lines", "marks", "asphalt", "ego"} <= set(sc.geometry)
    lot = scene.lot
    lines = sc.geometry["lines"].vertices
    assert lines[:, 0].min() > lot.bounds[0] and lines[:, 0].max() < lot.bounds[2]
    assert np.allclose(lines[:, 2], 0.002)  # lifted 2 mm over the asphalt
    ego = sc.geometry["ego"].vertices
    v = scene.config.vehicle
    centre = np.array([scene.start.x, scene.start.y]) + v.center_offset * np.array([np.cos(scene.start.yaw), np.sin(scene.start.yaw)])
    assert np.allclose((ego[:, :2].min(0) + ego[:, :2].max(0)) / 2, centre, atol=0.15)
    assert ego[:, 2].max() == pytest.approx(v.height, abs=0.01)
    with pytest.raises(UserError):
        export_mesh(scene, str(tmp_path / "scene.xyz"))


def test_parking_env_camera_observations():
    from parksim.env import ParkingEnv

    env = ParkingEnv(cameras=True)
    try:
        obs, _ = env.reset(seed=0, options={"slot": "3", "spawn": 16, "task_seed": 0})
        assert env.observation_space.contains(obs)
        assert set(obs["cameras"]) == {"front", "left", "right", "rear"}
        before = obs["cameras"]["front"].copy()
        for _ in range(5):
            obs, *_ = env.step({"throttle": [0.5], "brake": [0.0], "steer": [0.0], "gear": 3})
        assert env.observation_space.contains(obs)
        assert not np.array_equal(before, obs["cameras"]["front"])  # the view moves with the car
    finally:
        env.close()
