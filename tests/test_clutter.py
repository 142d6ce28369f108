"""Clutter (parksim.clutter) under the ``varied`` look: none under ``plain`` and the held-out looks, the same
for a seed and every spawn of its task, placed by its rules (out of the target slot, the aisle and the spawn
footprints, clear of the parked cars, the lot's own obstacles and each other), an obstacle in the contacts,
the planner's scenario, the BEV and the mesh, depth at its pixels the ray-cast truth, and the expert parks
around it."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import shapely

from parksim.clutter import (
    AISLE_CLEARANCE,
    CAR_CLEARANCE,
    CLUTTER_SPACING,
    KIND_NAMES,
    STATIC_CLEARANCE,
    TARGET_CLEARANCE,
    place_clutter,
)
from parksim.config import LOT_PRESETS
from parksim.errors import UserError
from parksim.footprint import ego_footprint
from parksim.tasks import scenario_dict, task_scene
from parksim.visual import CLUTTER_RANGE, HELD_OUT, PLAIN, VisualConfig, draw_varied

EPS = 1e-9


def _poly(ob) -> shapely.Polygon:
    return shapely.polygons(ob.corners())


def test_plain_and_the_held_out_looks_have_no_clutter_and_serialise_as_before():
    for look in (PLAIN, *HELD_OUT.values()):
        assert look.clutter == 0 and "clutter" not in look.to_dict()
        assert VisualConfig.from_dict(look.to_dict()) == look
    for lot in LOT_PRESETS:
        for visual in ("plain", "dusk"):
            scene = task_scene("1", 16, 3, lot, visual=visual)
            assert scene.clutter == () and scene.obstacles == scene.static_cars + scene.lot.static
            assert {o["kind"] for o in scenario_dict(scene)["obstacles"]} <= {"car", "curb", "wall", "pillar"}
    assert place_clutter(scene.lot, scene.slot, scene.static_cars, PLAIN) == ()


def test_the_clutter_count_is_checked_and_round_trips():
    v = task_scene("3", 16, 5, visual="varied").visual
    assert CLUTTER_RANGE[0] <= v.clutter <= CLUTTER_RANGE[1] and v.to_dict()["clutter"] == v.clutter
    assert VisualConfig.from_dict(v.to_dict()) == v
    old = {k: x for k, x in v.to_dict().items() if k != "clutter"}  # a look written before clutter
    assert VisualConfig.from_dict(old) == dataclasses.replace(v, clutter=0)
    for bad in (-1, 2.5, True, 1000):
        with pytest.raises(UserError, match="clutter"):
            VisualConfig(clutter=bad)
    counts = {draw_varied(np.random.default_rng(k)).clutter for k in range(200)}
    assert counts == set(range(CLUTTER_RANGE[0], CLUTTER_RANGE[1] + 1))


def test_varied_clutter_is_deterministic_per_seed_and_shared_by_the_spawns_of_a_task():
    a = task_scene("3", 16, 5, visual="varied")
    assert a.clutter and a.clutter == task_scene("3", 16, 5, visual="varied").clutter
    assert a.clutter == task_scene("3", 4, 5, visual="varied").clutter  # another spawn of the task
    assert a.clutter != task_scene("3", 16, 6, visual="varied").clutter
    assert a.obstacles == a.static_cars + a.lot.static + a.clutter
    assert {o.kind for o in a.clutter} == {"clutter"} and {o.model for o in a.clutter} <= set(KIND_NAMES)
    assert len({o.id for o in a.obstacles}) == len(a.obstacles)
    plain = task_scene("3", 16, 5)
    assert a.static_cars == plain.static_cars and a.start == plain.start and a.goal == plain.goal


@pytest.mark.parametrize("lot", tuple(LOT_PRESETS))
def test_no_clutter_in_the_target_slot_the_aisle_the_spawns_the_cars_or_each_other(lot):
    """Every placement rule, over seeds and two target slots of each preset, with every spawn cell's
    footprint; and clutter never makes a spawn unusable."""
    from parksim.layouts import with_lot
    from parksim.lot import build_lot
    from parksim.tasks import Task, make_scene

    plain_cfg = with_lot(None, lot)
    cfg = dataclasses.replace(plain_cfg, visual="varied")
    built = build_lot(cfg.lot)
    kinds, n = set(), 0
    for seed in range(4):
        for slot in ("0", "5"):
            scene = make_scene(Task(slot, 16, seed, built.reverse_in), cfg, built)
            assert len(scene.clutter) <= scene.visual.clutter
            polys = [_poly(o) for o in scene.clutter]
            target = shapely.polygons(scene.slot.corners())
            aisle = shapely.box(*scene.lot.aisle)
            inside = shapely.box(*scene.lot.bounds)
            for i, p in enumerate(polys):
                assert shapely.distance(p, target) >= TARGET_CLEARANCE - EPS
                assert shapely.distance(p, aisle) >= AISLE_CLEARANCE - EPS and shapely.contains(inside, p)
                assert all(shapely.distance(p, _poly(c)) >= CAR_CLEARANCE - EPS for c in scene.static_cars)
                assert all(shapely.distance(p, _poly(s)) >= STATIC_CLEARANCE - EPS for s in scene.lot.static)
                assert all(shapely.distance(p, q) >= CLUTTER_SPACING - EPS for q in polys[i + 1:])
            if not scene.clutter:
                continue
            n += len(scene.clutter)
            kinds |= {o.model for o in scene.clutter}
            clutter = shapely.union_all(polys)
            for spawn in range(cfg.spawn.n_cells):
                task = Task(slot, spawn, seed, built.reverse_in)
                sc = make_scene(task, cfg, built)
                assert sc.clutter == scene.clutter
                assert not shapely.intersects(shapely.polygons(ego_footprint(sc.start.as_array(), cfg.vehicle)), clutter)
                assert sc.spawn_issue == make_scene(task, plain_cfg, built).spawn_issue
    assert n >= 8 and len(kinds) >= 2


def _ego_on(scene, ob) -> np.ndarray:
    """The rear-axle pose whose body centre stands on the clutter object ``ob``."""
    c = scene.config.vehicle.center_offset
    return np.array([ob.x - c * math.cos(ob.yaw), ob.y - c * math.sin(ob.yaw), ob.yaw])


def test_every_clutter_object_is_an_obstacle_in_the_contacts_the_scenario_and_the_bev():
    from datagen.planning.collision import pose_hits
    from datagen.planning.scenario import Scenario
    from parksim.contacts import ContactChecker
    from parksim.render.bev import BEV_DRIVABLE, BEV_NONE, BevSpec, bev_raster

    scene = task_scene("3", 16, 1, visual="varied")
    bare = dataclasses.replace(scene, clutter=(), obstacles=scene.static_cars + scene.lot.static)
    assert len(scene.clutter) >= 3
    contacts = ContactChecker(scene.obstacles, scene.config.vehicle)
    scn = Scenario.from_dict(scenario_dict(scene))
    raw = {o["id"]: o for o in scn.raw_obstacles}
    spec = BevSpec()
    for ob in scene.clutter:
        pose = _ego_on(scene, ob)
        assert ob.id in contacts.query(*pose).ids
        o = raw[ob.id]
        assert o["kind"] == "clutter" and np.allclose([o["x"], o["y"], o["yaw"], o["length"], o["width"]],
                                                      [ob.x, ob.y, ob.yaw, ob.length, ob.width])
        k = scn.obstacle_ids.index(ob.id)
        assert pose_hits(*pose, scn.vehicle.car, 0.0, scn.obstacles[k:k + 1], scn.bounds) == 0
        # the window centred on the object (the rear axle there, along it): the 4 cells about its centre
        centre = spec.size // 2 - 1
        cells = [bev_raster(s, (ob.x, ob.y, ob.yaw), spec)[centre:centre + 2, centre:centre + 2] for s in (scene, bare)]
        assert (cells[0] == BEV_NONE).all() and (cells[1] == BEV_DRIVABLE).all()


def test_the_mesh_and_its_export_hold_every_clutter_object_inside_its_box(tmp_path):
    import trimesh

    from parksim.render.cli import export_mesh
    from parksim.render.clutter_mesh import clutter_soup
    from parksim.render.scene_mesh import PHASE_SOLID, build_scene_mesh
    from parksim.render.soup import CURB_WALL

    scene = task_scene("3", 16, 1, visual="varied")
    bare = dataclasses.replace(scene, clutter=(), obstacles=scene.static_cars + scene.lot.static)
    mesh, mesh0 = build_scene_mesh(scene), build_scene_mesh(bare)
    export_mesh(scene, str(tmp_path / "s.glb"))
    def points(v) -> set:
        return {tuple(p) for p in np.round(np.asarray(v, np.float64), 4).tolist()}

    glb = points(trimesh.load(tmp_path / "s.glb").geometry["solids"].vertices)
    solids = points(mesh.solids.triangles.reshape(-1, 3))
    extra = 0
    for ob in scene.clutter:
        soup, _ = clutter_soup(ob)
        v = soup.triangles.reshape(-1, 3)
        extra += len(soup)
        assert shapely.contains_xy(shapely.buffer(_poly(ob), 1e-4), v[:, 0], v[:, 1]).all()  # inside its box
        assert v[:, 2].min() >= 0 and abs(v[:, 2].max() - ob.height) < 1e-5 and (soup.cls == CURB_WALL).all()
        pts = points(v)
        assert pts <= solids and pts <= glb  # in the renderer's mesh and in task --export-mesh
    # the clutter's triangles are all the mesh gains (the ground's decals gain its shadows)
    solid = [c for c in mesh.chunks if c.phase == PHASE_SOLID]
    solid0 = [c for c in mesh0.chunks if c.phase == PHASE_SOLID]
    assert sum(c.count for c in solid) - sum(c.count for c in solid0) == extra > 0


@pytest.mark.usefixtures("needs_renderer")
def test_depth_at_the_clutter_is_the_ray_cast_of_the_exported_mesh(tmp_path):
    """The pixels where the clutter changes the depth (the ego in the aisle facing an object at the aisle's
    edge) are its geometric truth: an independent ray cast of ``task --export-mesh``."""
    from ray_cast import glb_solids as _glb_solids
    from ray_cast import ray_depths as _ray_depths

    from parksim.render.cli import export_mesh
    from parksim.render.gl import Renderer
    from parksim.render.rig import e2e_parking_rig
    from parksim.render.soup import CURB_WALL

    scene = task_scene("3", 16, 1, visual="varied")
    bare = dataclasses.replace(scene, clutter=(), obstacles=scene.static_cars + scene.lot.static)
    y_mid = (scene.lot.aisle[1] + scene.lot.aisle[3]) / 2
    edge = min(scene.clutter, key=lambda o: shapely.distance(_poly(o), shapely.box(*scene.lot.aisle)))
    yaw = math.pi / 2 if edge.y > y_mid else -math.pi / 2
    pose = np.array([edge.x, y_mid - 1.5 * math.sin(yaw), yaw])  # rear axle 1.5 m behind the aisle's middle
    export_mesh(scene, str(tmp_path / "scene.glb"))
    tri = _glb_solids(tmp_path / "scene.glb")
    cam = next(c for c in e2e_parking_rig(scene.config.vehicle) if c.name == "front")
    with Renderer(scene, lod_distance=np.inf) as r, Renderer(bare, lod_distance=np.inf) as r0:
        img, img0 = r.render(pose)["front"], r0.render(pose)["front"]
    d, d0 = img.depth.astype(float), img0.depth.astype(float)
    changed = np.isinf(d) != np.isinf(d0)
    both = np.isfinite(d) & np.isfinite(d0)
    changed[both] = np.abs(d[both] - d0[both]) > 0.01
    v, u = np.nonzero(changed)
    assert len(v) > 200 and (img.semantic[v, u] == CURB_WALL).mean() > 0.99
    pick = np.random.default_rng(0).choice(len(v), size=min(300, len(v)), replace=False)
    uv = np.column_stack([u[pick], v[pick]]).astype(float)
    ref = np.concatenate([_ray_depths(tri, cam, pose, uv[k:k + 100]) for k in range(0, len(uv), 100)])
    got = img.depth[v[pick], u[pick]].astype(float)
    assert (np.isinf(ref) == np.isinf(got)).mean() >= 0.995
    fin = np.isfinite(ref) & np.isfinite(got)
    assert np.median(np.abs(got[fin] - ref[fin])) <= 0.001


@pytest.mark.slow
def test_the_expert_parks_varied_tasks_around_their_clutter():
    """Two slots x three spawns under ``varied``, each with clutter near its slot: planned, driven and parked,
    no contact."""
    from datagen.driving.episode import run_episode
    from datagen.generation.grid_eval import driver_name_for

    for slot, seed in ((3, 1), (12, 0)):
        for spawn in (0, 16, 32):
            scene = task_scene(str(slot), spawn, seed, visual="varied")
            near = [o for o in scene.clutter if math.hypot(o.x - scene.slot.x, o.y - scene.slot.y) < 12.0]
            assert near and scene.spawn_issue is None
            ep = run_episode(scene, driver_name_for(slot, spawn, seed), seed)
            assert ep.outcome == "success", (slot, spawn, ep.outcome, ep.reason)
            assert float(ep.clearance.min()) > 0.0
