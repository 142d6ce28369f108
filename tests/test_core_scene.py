import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from parksim.config import SimConfig
from parksim.contacts import ContactChecker
from parksim.errors import UserError
from parksim.lot import build_lot
from parksim.sim import Simulator
from parksim.tasks import Pose, Task, goal_pose, is_success, make_scene, scenario_dict, spawn_cell
from parksim.vehicle import Controls, Gear, VehicleState

CFG = SimConfig()


def test_lot_dimensions_and_slot_sets():
    lot = build_lot(CFG.lot)
    assert len(lot.slots) == 64
    assert len(lot.target_slots) == 16 and len(lot.heldout_slots) == 16
    assert {s.row for s in lot.target_slots} == {1, 2}
    assert not {s.index for s in lot.target_slots} & {s.index for s in lot.heldout_slots}
    aisle = lot.aisle[3] - lot.aisle[1]
    assert 5.4 <= aisle <= 6.0
    # neighbouring slots one pitch apart
    xs = sorted(s.x for s in lot.slots if s.row == 1)
    assert np.allclose(np.diff(xs), CFG.lot.slot_pitch)


def test_every_other_slot_holds_a_jittered_car():
    scene = make_scene(Task("5", 3, 7), CFG)
    assert len(scene.static_cars) == 63
    slots = {c.id.removeprefix("car_") for c in scene.static_cars}
    assert scene.slot.name not in slots
    lot = scene.lot
    for car in scene.static_cars:
        slot = next(s for s in lot.slots if s.name == car.id.removeprefix("car_"))
        d = math.remainder(car.yaw - slot.yaw, math.pi)
        assert abs(d) <= math.radians(8.0) + 1e-9
        assert math.hypot(car.x - slot.x, car.y - slot.y) <= math.hypot(0.2, 0.2) + 1e-9


def test_same_seed_same_scene_other_seed_differs():
    a = make_scene(Task("3", 10, 11), CFG)
    b = make_scene(Task("3", 10, 11), CFG)
    c = make_scene(Task("3", 10, 12), CFG)
    assert scenario_dict(a) == scenario_dict(b)
    assert scenario_dict(a) != scenario_dict(c)


def test_spawn_grid_follows_the_appendix():
    assert CFG.spawn.n_cells == 33
    assert spawn_cell(CFG, 0) == (-1.0, -10.0)
    assert spawn_cell(CFG, 16) == (0.0, 0.0)
    assert spawn_cell(CFG, 32) == (1.0, 10.0)
    scene = make_scene(Task("4", 16, 0), CFG)
    off = CFG.vehicle.center_offset
    cx = scene.start.x + off * math.cos(scene.start.yaw)
    cy = scene.start.y + off * math.sin(scene.start.yaw)
    aisle_c = (scene.lot.aisle[1] + scene.lot.aisle[3]) / 2
    assert abs(cx - scene.slot.x) <= 0.2 + 1e-9 and abs(cy - aisle_c) <= 0.2 + 1e-9
    assert abs(scene.start.yaw) <= math.radians(15.0)


def test_bad_slot_and_spawn_are_user_errors():
    with pytest.raises(UserError, match="slot"):
        make_scene(Task("16", 0, 0), CFG)
    with pytest.raises(UserError, match="spawn"):
        make_scene(Task("0", 33, 0), CFG)


def test_spawn_in_collision_is_reported_not_moved():
    cfg = SimConfig(spawn=dict(x_offsets=(5.0,), y_offsets=(0.0,)))  # 5 m across: into the parked row
    scene = make_scene(Task("2", 0, 0), cfg)
    assert scene.spawn_issue is not None and "aisle" in scene.spawn_issue


def test_scenario_has_exactly_the_documented_shape():
    d = scenario_dict(make_scene(Task("0", 0, 0), CFG))
    assert set(d) == {"schema", "vehicle", "start", "goal", "obstacles", "bounds"}
    assert d["schema"] == "parksim.scenario/1"
    assert set(d["vehicle"]) == {"length", "width", "wheelbase", "rear_overhang", "max_steer"}
    assert set(d["start"]) == set(d["goal"]) == {"x", "y", "yaw"}
    assert set(d["obstacles"][0]) == {"id", "kind", "x", "y", "yaw", "length", "width"}
    assert set(d["bounds"]) == {"x_min", "y_min", "x_max", "y_max"}


def test_parked_in_slot_is_clear_and_driving_into_neighbour_collides():
    scene = make_scene(Task("6", 16, 3), CFG)
    cc = ContactChecker(scene.obstacles, CFG.vehicle)
    g = scene.goal
    parked = cc.query(g.x, g.y, g.yaw)
    assert not parked.collided and parked.clearance > 0.05
    # drive the parked car sideways into its neighbour: collision with that car only
    sim = Simulator(scene)
    neighbour = next(s for s in scene.lot.slots if s.row == scene.slot.row and s.col == scene.slot.col + 1)
    state = sim.initial_state()
    from parksim.sim import SimState

    yaw = g.yaw - math.pi / 2  # heading along the row, towards the neighbour at +x
    state = SimState(VehicleState(g.x - 1.5, g.y + 1.4, yaw, gear=Gear.D))
    hit = None
    for _ in range(200):
        state, info = sim.step(state, Controls(throttle=0.3, gear=Gear.D))
        if info.collided:
            hit = info
            break
    assert hit is not None and f"car_{neighbour.name}" in hit.contact_ids


def test_success_test_at_its_edges():
    g = Pose(10.0, 5.0, 0.5)
    assert is_success((10.249, 5.0, 0.5), 0.0, g, CFG)
    assert not is_success((10.251, 5.0, 0.5), 0.0, g, CFG)
    assert is_success((10.0, 5.0, 0.5 + math.radians(2.49)), 0.0, g, CFG)
    assert not is_success((10.0, 5.0, 0.5 - math.radians(2.51)), 0.0, g, CFG)
    assert not is_success((10.0, 5.0, 0.5), 0.2, g, CFG)  # not stopped
    assert is_success((10.0, 5.0, 0.5 + 2 * math.pi), 0.0, g, CFG)  # angles wrap


def test_same_controls_same_trajectory():
    def run():
        scene = make_scene(Task("9", 20, 5), CFG)
        sim = Simulator(scene)
        s = sim.initial_state()
        rng = np.random.default_rng(0)
        out = []
        for i in range(60):
            c = Controls(float(rng.uniform(0, 0.4)), 0.0, float(rng.uniform(-1, 1)), Gear.D if i < 30 else Gear.R)
            s, info = sim.step(s, c)
            out.append((s.vehicle.x, s.vehicle.y, s.vehicle.yaw, s.vehicle.v, info.clearance))
        return np.asarray(out)

    assert np.array_equal(run(), run())


def test_goal_is_inside_the_slot():
    lot = build_lot(CFG.lot)
    for slot in lot.target_slots:
        g = goal_pose(slot, CFG)
        off = CFG.vehicle.center_offset
        assert math.hypot(g.x + off * math.cos(g.yaw) - slot.x, g.y + off * math.sin(g.yaw) - slot.y) < 1e-9


@settings(max_examples=60, deadline=None)
@given(x=st.floats(-40.0, 40.0), y=st.floats(-22.0, 22.0), yaw=st.floats(-math.pi, math.pi))
def test_clearance_is_the_brute_force_nearest_obstacle(x, y, yaw):
    # the bounding-circle pre-filter must never change the answer: every obstacle through shapely
    import shapely

    cc = _CC
    d = shapely.distance(cc._polys, shapely.polygons(cc.footprint(x, y, yaw)))
    got, k = cc.nearest(x, y, yaw)
    assert got == float(d.min())
    assert k == int(np.argmin(d))
    c = cc.query(x, y, yaw)
    assert c.nearest == cc.obstacles[k].id
    assert c.clearance == (0.0 if c.collided else got)


_CC = ContactChecker(make_scene(Task("5", 12, 3), CFG).obstacles, CFG.vehicle)
