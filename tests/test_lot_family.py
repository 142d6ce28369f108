"""The layout family (``parksim.lot``, ``parksim.layouts``): the default lot is today's, every preset
and random layout is geometrically sound (no overlaps, targets reachable from a spawn grid in the
aisle), ``random:SEED`` is deterministic and quick, bad layouts are one-line errors naming the field,
and the layout travels with the scenario file, the scene mesh and the gym env."""

from __future__ import annotations

import dataclasses
import json
import math
import statistics
import time

import numpy as np
import pytest
import shapely

from parksim.config import LOT_PRESETS, LotConfig, SimConfig
from parksim.errors import LotError, UserError
from parksim.footprint import ego_footprint
from parksim.layouts import lot_config, lot_specs, sample_lot, with_lot
from parksim.lot import build_lot
from parksim.tasks import Task, make_scene, scenario_dict, task_scene

PRESETS = tuple(LOT_PRESETS)
RANDOM = tuple(f"random:{k}" for k in range(24))


def _area(a, b) -> float:
    return shapely.area(shapely.intersection(shapely.polygons(a), shapely.polygons(b)))


def test_the_default_lot_is_the_town04_preset_and_todays_numbers():
    assert LotConfig.preset("town04_opt") == LotConfig() == lot_config(None) == lot_config("town04_opt")
    lot = build_lot()
    assert lot.bounds == (0.0, 0.0, 75.2, 40.6) and lot.kind == "perpendicular" and lot.reverse_in
    assert lot.row_y[1] == pytest.approx((11.9, 17.4)) and lot.row_y[2] == pytest.approx((23.2, 28.7))
    assert lot.aisle == pytest.approx((0.0, 17.4, 75.2, 23.2)) and lot.spawn_scale == 1.0
    for s in lot.slots:
        assert s.x == 12.0 + 3.2 * (s.col + 0.5) and s.shear == 0.0 and s.spawn_base == (s.x, 20.3, 0.0)
    assert [s.name for s in lot.target_slots[:3]] == ["r1c01", "r1c03", "r1c05"]
    assert [s.name for s in lot.heldout_slots[8:10]] == ["r2c01", "r2c03"]
    assert "lot" not in scenario_dict(make_scene(Task("3", 5, 100)))


@pytest.mark.parametrize("name", PRESETS + RANDOM)
def test_slots_do_not_overlap_each_other_or_the_lot(name):
    lot = build_lot(lot_config(name))
    polys = [s.corners() for s in lot.slots]
    for i, a in enumerate(polys):
        for b in polys[i + 1:]:
            assert _area(a, b) < 1e-9
        for ob in lot.static:
            assert _area(a, ob.corners()) < 1e-9, (lot.slots[i].name, ob.id)
    x0, y0, x1, y1 = lot.bounds
    inside = shapely.box(x0, y0, x1, y1)
    assert all(shapely.contains(inside, shapely.polygons(p)) for p in polys)
    assert len(lot.target_slots) >= 2 and len(lot.heldout_slots) >= 1
    assert {s.label for s in lot.target_slots} == {str(k) for k in range(len(lot.target_slots))}


@pytest.mark.parametrize("name", PRESETS + RANDOM[:8])
def test_parked_cars_stay_apart_and_the_goal_lies_in_its_slot(name):
    cfg = with_lot(None, name)
    lot = build_lot(cfg.lot)
    for seed in (0, 1):
        scene = make_scene(Task("1", 16, seed, lot.reverse_in), cfg, lot)
        cars = [c.corners() for c in scene.static_cars]
        for i, a in enumerate(cars):
            for b in cars[i + 1:]:
                assert _area(a, b) < 1e-9
        goal = shapely.polygons(ego_footprint(scene.goal.as_array(), cfg.vehicle))
        assert shapely.area(shapely.difference(goal, shapely.polygons(scene.slot.corners()))) < 1e-6
        assert not any(shapely.intersects(goal, shapely.polygons(c)) for c in cars)


@pytest.mark.parametrize("name", PRESETS + RANDOM[:12])
def test_every_target_has_a_spawn_grid_of_at_least_12_cells_in_the_aisle(name):
    cfg = with_lot(None, name)
    lot = build_lot(cfg.lot)
    for slot in (lot.target_slots[0], lot.target_slots[-1]):
        scenes = [make_scene(Task(slot.label, j, 3, lot.reverse_in), cfg, lot) for j in range(cfg.spawn.n_cells)]
        ok = [s for s in scenes if s.spawn_issue is None]
        assert len(ok) >= 12, (slot.name, [s.spawn_issue for s in scenes if s.spawn_issue][:3])
        for s in ok:  # start in the aisle, facing along it (east, within the jitter)
            assert lot.aisle[1] < s.start.y < lot.aisle[3] and abs(s.start.yaw) <= cfg.spawn.yaw_jitter + 1e-9


def test_the_paper_grid_in_the_slot_frame_and_its_scaled_forms():
    lot = build_lot()
    s = make_scene(Task("2", 5, 0))  # cell 5: 1 m south of the centre line, 0 m along
    cx = s.start.x + math.cos(s.start.yaw) * SimConfig().vehicle.center_offset
    assert abs(cx - s.slot.x) <= 0.2 + 1e-9 and lot.spawn_scale == 1.0
    narrow = build_lot(lot_config("narrow"))
    assert narrow.spawn_scale == pytest.approx(0.75)
    angled = build_lot(lot_config("angled60"))
    t = angled.target_slots[0]
    assert t.spawn_base[0] < t.mouth_center()[0] < t.x + 1e-9  # the grid starts upstream of the mouth
    assert not angled.reverse_in and build_lot(lot_config("parallel")).reverse_in


def test_angled_slots_are_parallelograms_along_the_row():
    for name, deg in (("angled45", 45.0), ("angled60", 60.0)):
        lot = build_lot(lot_config(name))
        for s in lot.target_slots:
            c = s.corners()  # front-left, rear-left, rear-right, front-right
            assert c[0, 1] == pytest.approx(c[3, 1]) and c[1, 1] == pytest.approx(c[2, 1])  # mouth / back along x
            side = c[0] - c[1]
            assert math.degrees(math.atan2(abs(side[1]), abs(side[0]))) == pytest.approx(deg)
            assert shapely.contains(shapely.buffer(shapely.polygons(c), 1e-9), shapely.polygons(s.rectangle()))


def test_kinds_have_their_parts():
    g = build_lot(lot_config("garage"))
    assert any(p.id.startswith("pillar_r") for p in g.pillars) and any(w.id.startswith("wall_m") for w in g.walls)
    p = build_lot(lot_config("parallel"))
    assert p.curbs and all(s.mouth != 0 and s.yaw == 0.0 and s.depth > s.width for s in p.slots)
    kinds = {sample_lot(k).kind for k in range(40)}
    assert kinds == {"perpendicular", "angled", "parallel", "garage"}


def test_random_layouts_are_deterministic_and_quick():
    assert sample_lot(7) == sample_lot(7) == lot_config("random:7") and sample_lot(7) != sample_lot(8)
    assert sample_lot(7).name == "random:7"
    assert lot_specs("town04_opt,random:2-4") == ["town04_opt", "random:2", "random:3", "random:4"]
    build_lot(sample_lot(0))
    times = []
    for k in range(30):
        t0 = time.perf_counter()
        build_lot(sample_lot(k))
        times.append(time.perf_counter() - t0)
    assert statistics.median(times) < 0.05


@pytest.mark.parametrize("fields, field", [
    ({"slot_width": 3.5}, "slot_width"),
    ({"slot_pitch": 3.0}, "slot_pitch"),  # narrower than the slot: slots would overlap
    ({"aisle_width": 4.2}, "aisle_width"),  # the car cannot turn
    ({"median_width": -0.5}, "median_width"),  # overlapping rows
    ({"kind": "angled", "slot_angle": math.radians(30.0)}, "slot_angle"),
    ({"slot_angle": math.radians(60.0)}, "slot_angle"),
    ({"kind": "spiral"}, "kind"),
    ({"n_rows": 3}, "n_rows"),
    ({"n_cols": 7}, "n_cols"),
    ({"slot_depth": 5.0}, "catalogue"),  # the pickup does not fit
    ({"end_lane_length": float("nan")}, "end_lane_length"),
    ({"kind": "garage"}, "pillar_gap"),
])
def test_bad_layouts_name_the_field(fields, field):
    with pytest.raises(LotError, match=rf"^lot {field} = ") as e:
        LotConfig(**fields)
    assert "\n" not in str(e.value) and isinstance(e.value, UserError)


def test_bad_lot_names_are_user_errors():
    for bad in ("nope", "random:-1", "random:x", "random:"):
        with pytest.raises(UserError, match="lot"):
            lot_config(bad)
    with pytest.raises(UserError, match="unknown slot '40' in lot parallel"):
        task_scene("40", 0, 0, "parallel")


def test_a_bad_lot_on_the_command_line_exits_2_and_writes_nothing(run_parksim, tmp_path):
    out = tmp_path / "s.json"
    for lot in ("random:x", "spiral"):
        r = run_parksim("task", "--lot", lot, "--slot", "0", "--export", out, ok=False)
        assert r.returncode == 2 and r.stderr.count("\n") == 1 and r.stderr.startswith("parksim: error:")
        assert not out.exists()
    bad = tmp_path / "bad.json"
    d = scenario_dict(task_scene("0", 16, 0, "angled45"))
    d["lot"]["aisle_width"] = 3.0
    bad.write_text(json.dumps(d))
    r = run_parksim("plan", "--scenario", bad, ok=False)
    assert r.returncode == 2 and "aisle_width" in r.stderr and r.stderr.count("\n") == 1


def test_the_layout_travels_with_the_scenario_and_the_mesh(tmp_path):
    import trimesh

    from datagen.planning.scenario import Scenario
    from parksim.render.cli import export_mesh

    scene = task_scene("2", 16, 0, "random:3")
    d = json.loads(json.dumps(scenario_dict(scene)))
    assert d["lot"]["name"] == "random:3" and Scenario.from_dict(d).lot == sample_lot(3)
    assert Scenario.from_dict(scenario_dict(make_scene(Task("2", 16, 0)))).lot is None
    export_mesh(scene, str(tmp_path / "m.glb"))
    assert LotConfig(**trimesh.load(tmp_path / "m.glb").metadata["parksim_lot"]) == sample_lot(3)
    assert SimConfig.from_dict(json.loads(json.dumps(scene.config.to_dict()))) == scene.config


@pytest.mark.parametrize("name", PRESETS)
def test_hybrid_astar_parks_a_few_spawns_of_every_preset(name):
    from datagen.planning.hybrid_astar import plan
    from datagen.planning.scenario import Scenario

    cfg = with_lot(None, name)
    lot = build_lot(cfg.lot)
    solved = tried = 0
    for slot, spawn in ((lot.target_slots[1], 5), (lot.target_slots[-2], 27), (lot.target_slots[2], 16)):
        scene = make_scene(Task(slot.label, spawn, 0, lot.reverse_in), cfg, lot)
        if scene.spawn_issue:
            continue
        tried += 1
        res = plan(Scenario.from_dict(scenario_dict(scene)), max_expansions=3000, timeout_s=20)
        solved += bool(res.success and res.collision_free)
    assert tried >= 2 and solved == tried


def test_the_gym_env_takes_a_lot():
    import gymnasium as gym

    env = gym.make("ParkSim/Parking-v0", lot="parallel").unwrapped
    assert env.lot.kind == "parallel" and env.slots == tuple(s.label for s in env.lot.target_slots)
    obs, info = env.reset(seed=0, options={"slot": "1", "spawn": 16, "task_seed": 2})
    assert info["task"]["slot"] == "1" and np.isfinite(obs["target"]).all()
    env2 = gym.make("ParkSim/Parking-v0", lot="angled45").unwrapped
    env2.reset(seed=1)
    assert not env2._sim.scene.task.reverse_in
    assert dataclasses.replace(env2.config, lot=LotConfig()) == SimConfig()
