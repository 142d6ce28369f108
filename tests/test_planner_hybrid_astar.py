"""Hybrid A*: real lot tasks solve to exactly the goal along a dense collision-free path; a
blocked or walled-off goal fails cleanly and quickly; the `plan` command's JSON and exit codes."""

import json
import math

import numpy as np
import pytest

from datagen.planning import cli as cli_plan
from datagen.planning.collision import path_collision_free
from datagen.planning.hybrid_astar import PlannerConfig, plan
from datagen.planning.scenario import Scenario
from parksim.errors import UserError
from parksim.tasks import Task, make_scene, scenario_dict


def _scenario(slot, spawn, seed=0):
    scene = make_scene(Task(str(slot), spawn, seed))
    assert scene.spawn_issue is None
    return scenario_dict(scene)


@pytest.mark.parametrize("slot,spawn,seed", [(0, 0, 0), (5, 16, 1), (9, 32, 0), (15, 10, 2)])
def test_solves_lot_tasks_exactly_to_the_goal(slot, spawn, seed):
    scn = Scenario.from_dict(_scenario(slot, spawn, seed))
    res = plan(scn, timeout_s=10.0)
    assert res.success, res.reason
    p = res.path
    rows = p.rows()
    assert np.allclose(rows[0, :3], scn.start)
    assert math.hypot(*(rows[-1, :2] - scn.goal[:2])) < 0.01
    assert abs((rows[-1, 2] - scn.goal[2] + math.pi) % (2 * math.pi) - math.pi) < math.radians(0.5)
    assert p.max_spacing <= 0.1 + 1e-9
    assert set(np.unique(p.direction)) <= {-1, 1}
    assert p.direction[-1] == -1  # reverse-in: the last shot is driven in reverse
    assert p.gear_switches == int(np.sum(p.direction[1:] != p.direction[:-1]))
    assert np.all(np.abs(p.curvature) <= math.tan(scn.vehicle.max_steer) / scn.vehicle.wheelbase + 1e-9)
    assert res.collision_free
    assert path_collision_free(rows, scn.vehicle.car, scn.obstacles, scn.bounds, scn.vehicle.dims, margin=0.05)


def test_blocked_goal_fails_cleanly():
    d = _scenario(3, 5)
    g = d["goal"]
    d["obstacles"].append({"id": "intruder", "kind": "car", "x": g["x"], "y": g["y"] + 1.4, "yaw": g["yaw"],
                           "length": 4.5, "width": 1.8})
    res = plan(Scenario.from_dict(d), timeout_s=2.0)
    assert not res.success and res.path is None
    assert "goal" in res.reason and "intruder" in res.reason
    assert res.solve_time_s < 0.5


def test_walled_off_goal_fails_within_the_time_limit():
    d = _scenario(3, 5)
    g = d["goal"]
    # a wall across the slot's mouth: the goal pose itself is free but cannot be reached
    d["obstacles"].append({"id": "gate", "kind": "wall", "x": g["x"], "y": g["y"] + 4.1, "yaw": 0.0,
                           "length": 6.0, "width": 0.2})
    res = plan(Scenario.from_dict(d), timeout_s=1.0)
    assert not res.success
    assert res.solve_time_s < 1.5


def test_margins_are_kept_and_config_is_checked():
    scn = Scenario.from_dict(_scenario(6, 20))
    res = plan(scn, PlannerConfig(margin_car=0.3))
    assert res.success and res.margin_used == pytest.approx(0.3)
    cars = np.array([k == "car" for k in scn.obstacle_kinds])
    assert path_collision_free(res.path.rows(), scn.vehicle.car, scn.obstacles[cars], scn.bounds,
                               scn.vehicle.dims, margin=0.29)
    with pytest.raises(ValueError):
        PlannerConfig(sample_ds=0.2)
    with pytest.raises(UserError):
        PlannerConfig.preset("nope")


def test_plan_command_json_png_and_exit_codes(tmp_path, capsys, run_command):
    def _run_cli(argv):
        return run_command(cli_plan.register, ["plan", *argv])

    f = tmp_path / "scenario.json"
    f.write_text(json.dumps(_scenario(2, 7)))
    png = tmp_path / "plan.png"
    assert _run_cli(["--scenario", str(f), "--json", "--png", str(png)]) == 0
    out = json.loads(capsys.readouterr().out)
    assert {"success", "solve_time_s", "length_m", "gear_switches", "collision_free", "path"} <= set(out)
    assert out["success"] and out["collision_free"]
    path = np.array(out["path"])
    assert path.shape[1] == 4 and set(np.unique(path[:, 3])) <= {-1, 1}
    assert np.hypot(*np.diff(path[:, :2], axis=0).T).max() <= 0.1 + 1e-9
    assert out["gear_switches"] == int(np.sum(path[1:, 3] != path[:-1, 3]))
    assert png.stat().st_size > 10_000

    d = _scenario(2, 7)
    d["obstacles"].append({"id": "block", "kind": "car", **{k: d["goal"][k] for k in ("x", "y", "yaw")},
                           "length": 4.0, "width": 1.8})
    f.write_text(json.dumps(d))
    assert _run_cli(["--scenario", str(f), "--json", "--timeout", "1"]) == 1
    assert json.loads(capsys.readouterr().out)["success"] is False

    f.write_text("{not json")
    with pytest.raises(UserError):
        _run_cli(["--scenario", str(f)])
    with pytest.raises(UserError):
        _run_cli(["--scenario", str(tmp_path / "missing.json")])
    f.write_text(json.dumps({**_scenario(2, 7), "schema": "other/9"}))
    with pytest.raises(UserError):
        _run_cli(["--scenario", str(f)])
