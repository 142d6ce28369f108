"""Looks (parksim.visual): the config and its presets, varied's ranges and held-out looks, plain's
frames byte for byte, depth and semantics as geometric truth under varied (an independent ray cast
of the exported mesh), camera effects on RGB only, determinism, and --visual on the command line."""

from __future__ import annotations

import dataclasses
import hashlib

import numpy as np
import pytest

from parksim.cli_args import VISUAL_LOOKS
from parksim.config import SimConfig
from parksim.errors import UserError
from parksim.tasks import Task, make_scene, task_scene
from parksim.visual import HELD_OUT, LOOKS, PLAIN, VisualConfig, draw_varied, in_varied_ranges, scene_look


def test_every_look_round_trips_and_bad_fields_are_named():
    looks = [PLAIN, *HELD_OUT.values(), scene_look("varied", 3, 1)]
    for v in looks:
        assert VisualConfig.from_dict(v.to_dict()) == v
    with pytest.raises(UserError, match="colour"):
        VisualConfig.from_dict({"colour": 1})
    with pytest.raises(UserError, match="sun_elevation"):
        VisualConfig(sun_elevation=-0.1)
    with pytest.raises(UserError, match="line_color"):
        VisualConfig(line_color=(2.0, 0.0, 0.0))
    with pytest.raises(UserError, match="'sunset'"):
        scene_look("sunset", 0, 0)
    with pytest.raises(UserError, match="'sunset'"):
        SimConfig(visual="sunset")
    assert VISUAL_LOOKS == LOOKS


def test_varied_stays_in_its_ranges_never_draws_a_held_out_look_and_varies():
    rng = np.random.default_rng(0)
    draws = [draw_varied(rng) for _ in range(400)]
    assert all(in_varied_ranges(v) for v in draws)
    assert not any(in_varied_ranges(v) for v in HELD_OUT.values())
    assert not in_varied_ranges(PLAIN)  # plain's flat look is not one varied draws either
    elev = np.array([v.sun_elevation for v in draws])
    assert elev.max() - elev.min() > np.radians(50)
    assert {v.line_color[2] < 0.3 for v in draws} == {True, False}  # yellow and white lines


def test_a_look_is_one_per_task_and_leaves_the_scene_streams_alone():
    plain = make_scene(Task("3", 16, 5))
    varied = make_scene(Task("3", 16, 5), SimConfig(visual="varied"))
    other_spawn = make_scene(Task("3", 4, 5), SimConfig(visual="varied"))
    assert varied.static_cars == plain.static_cars and varied.start == plain.start
    assert varied.visual == other_spawn.visual and varied.visual != PLAIN
    assert make_scene(Task("3", 16, 6), SimConfig(visual="varied")).visual != varied.visual
    assert SimConfig(visual="varied").to_dict()["visual"] == "varied" and "visual" not in SimConfig().to_dict()


def _digest(views) -> str:
    h = hashlib.sha1()
    for name in sorted(views):
        v = views[name]
        h.update(v.rgb.tobytes() + v.depth.tobytes() + v.semantic.tobytes())
    return h.hexdigest()


# sha1 of the frames (render and render_stacked) of slot 3 spawn 16 seed 0 at its start, by renderer, as
# drawn by the renderer without looks
PLAIN_GOLDEN = {"llvmpipe (LLVM 15.0.6, 256 bits)|4.5 (Core Profile) Mesa 22.3.6": "2c091bbb84e8bc44cf5008072c70114c182fc6ec"}


@pytest.mark.usefixtures("needs_renderer")
def test_plain_is_the_reference_look_byte_for_byte():
    from parksim.render.gl import Renderer

    scene = make_scene(Task("3", 16, 0))
    by_name = make_scene(Task("3", 16, 0), SimConfig(visual="plain"))
    with Renderer(scene) as r, Renderer(by_name) as r2:
        assert r._look is None and r2._look is None  # no look passes: the reference path
        pose = scene.start.as_array()
        assert _digest(r.render(pose)) == _digest(r2.render(pose))
        h = hashlib.sha1()
        v = r.render(pose)
        for n in r.names:
            h.update(v[n].rgb.tobytes())
            h.update(v[n].depth.tobytes())
            h.update(v[n].semantic.tobytes())
        rgba, z = r.render_stacked(pose)
        h.update(rgba.tobytes())
        h.update(z.tobytes())
        with r.ctx:
            info = r.ctx.info
        key = f"{info['GL_RENDERER']}|{info['GL_VERSION']}"
    if key not in PLAIN_GOLDEN:
        pytest.skip(f"no golden frames for {key}")
    assert h.hexdigest() == PLAIN_GOLDEN[key]


@pytest.mark.usefixtures("needs_renderer")
def test_camera_effects_change_rgb_only_and_are_deterministic():
    from parksim.render.gl import Renderer

    scene = make_scene(Task("3", 16, 2), SimConfig(visual="varied"))
    flat = dataclasses.replace(scene, visual=dataclasses.replace(scene.visual, exposure=0.0, noise=0.0, blur=0.0,
                                                                 vignetting=0.0))
    pose = scene.start.as_array()
    with Renderer(scene) as r, Renderer(flat) as rf:
        a, b, c = r.render(pose), r.render(pose), rf.render(pose)
        rgba, z = r.render_stacked(pose)
        moved = r.render(pose + np.array([0.5, 0.0, 0.0]))
    for name in a:
        assert np.array_equal(a[name].rgb, b[name].rgb)  # the same pose, the same frame
        assert np.array_equal(a[name].depth, c[name].depth) and np.array_equal(a[name].semantic, c[name].semantic)
        assert np.abs(a[name].rgb.astype(int) - c[name].rgb).mean() > 1.0
        i = r.names.index(name)
        assert np.array_equal(rgba[i * r.H:(i + 1) * r.H, :, 3], a[name].semantic)
        assert np.array_equal(rgba[i * r.H:(i + 1) * r.H, :, :3], a[name].rgb)
    assert not np.array_equal(moved["front"].rgb, a["front"].rgb)


def _ray_depths(tri: np.ndarray, cam, pose, uv: np.ndarray) -> np.ndarray:
    from ray_cast import ray_depths as ray

    return np.concatenate([ray(tri, cam, pose, uv[k:k + 150]) for k in range(0, len(uv), 150)])


@pytest.mark.usefixtures("needs_renderer")
@pytest.mark.parametrize("lot,seed", [("town04_opt", 3), ("garage", 4)])
def test_depth_under_varied_agrees_with_a_ray_cast_of_the_exported_mesh(lot, seed, tmp_path):
    from ray_cast import glb_solids

    from parksim.render.cli import export_mesh
    from parksim.render.gl import Renderer
    from parksim.render.rig import e2e_parking_rig
    from parksim.render.soup import EGO

    scene = task_scene("2", 16, seed, lot, visual="varied")
    assert scene.visual.body_jitter > 0 or scene.visual.metallic > 0
    assert scene.clutter  # the mesh holds the look's clutter too (tests/test_clutter.py: depth at its pixels)
    export_mesh(scene, str(tmp_path / "scene.glb"), with_ego=True)
    tri = glb_solids(tmp_path / "scene.glb")
    pose = scene.start.as_array()
    with Renderer(scene, lod_distance=np.inf) as r:
        views = r.render(pose)
    agree, errs = [], []
    rng = np.random.default_rng(7)
    for cam in e2e_parking_rig(scene.config.vehicle):
        img = views[cam.name]
        v, u = np.nonzero(img.semantic != EGO)
        pick = rng.choice(len(v), size=500, replace=False)
        v, u = v[pick], u[pick]
        ref = _ray_depths(tri, cam, pose, np.column_stack([u, v]).astype(float))
        got = img.depth[v, u].astype(float)
        agree.append(np.isinf(ref) == np.isinf(got))
        fin = np.isfinite(ref) & np.isfinite(got)
        errs.append(np.abs(got[fin] - ref[fin]))
    assert np.concatenate(agree).mean() >= 0.995
    assert np.median(np.concatenate(errs)) <= 0.001


def test_the_exported_mesh_carries_the_looks_body_styles(tmp_path):
    import trimesh

    from parksim.render.cli import export_mesh

    plain, varied = task_scene("2", 16, 3), task_scene("2", 16, 3, visual="varied")
    export_mesh(plain, str(tmp_path / "p.glb"))
    export_mesh(varied, str(tmp_path / "v.glb"))
    vp = trimesh.load(tmp_path / "p.glb").geometry["solids"].vertices
    vv = trimesh.load(tmp_path / "v.glb").geometry["solids"].vertices
    assert vp.shape != vv.shape or not np.allclose(vp, vv)


def test_visual_on_the_command_line(run_parksim, tmp_path):
    out = tmp_path / "v.png"
    r = run_parksim("render", "--slot", "3", "--visual", "sunset", "--out", out, ok=False)
    assert r.returncode == 2 and r.stderr.strip().count("\n") == 0
    assert r.stderr.startswith("parksim: error: ") and "'sunset'" in r.stderr and not out.exists()
    r = run_parksim("task", "--slot", "3", "--visual", "sunset", "--export", tmp_path / "t.json", ok=False)
    assert r.returncode == 2 and not (tmp_path / "t.json").exists()
    run_parksim("task", "--slot", "3", "--visual", "dusk", "--export-mesh", tmp_path / "t.glb")
    assert (tmp_path / "t.glb").stat().st_size > 0


@pytest.mark.usefixtures("needs_renderer")
def test_the_gym_env_takes_a_look():
    import gymnasium

    import parksim  # noqa: F401 (registers the env)

    frames = {}
    for look in ("plain", "dusk"):
        env = gymnasium.make("ParkSim/Parking-v0", cameras=True, visual=look)
        try:
            obs, _ = env.reset(seed=0, options={"slot": "3", "spawn": 16, "task_seed": 0})
            frames[look] = obs["cameras"]["front"]
        finally:
            env.close()
    assert np.abs(frames["plain"].astype(int) - frames["dusk"]).mean() > 5
    with pytest.raises(UserError, match="sunset"):
        gymnasium.make("ParkSim/Parking-v0", visual="sunset")
