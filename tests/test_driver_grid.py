"""The grid evaluation: records per task, the success table and the shot histogram."""

import json
from importlib.metadata import entry_points

import pytest

from datagen.driving.drivers import PROFILES
from datagen.generation.grid_eval import driver_name_for, evaluate_grid


def test_grid_report_on_a_small_grid():
    rep = evaluate_grid(slots=[4], seeds=[1], spawns=[3, 20], drive=True)
    assert len(rep.records) == 2
    for r in rep.records:
        assert r["valid"] and r["plan_success"] and r["collision_free"]
        assert r["outcome"] == "success" and r["shots"] >= 1 and r["driver"] in PROFILES
    text = rep.table()
    assert "driven shots" in text and "median" in text and "p95" in text
    assert "drivers parked 100.00 %" in text


def test_round_robin_uses_every_driver_per_slot():
    assert {driver_name_for(5, j, 0) for j in range(33)} == set(PROFILES)
    assert driver_name_for(5, 3, 0) != driver_name_for(5, 3, 1)


def test_plan_command_through_parksim_cli(tmp_path, capsys):
    if "plan" not in {e.name for e in entry_points(group="parksim.commands")}:
        pytest.skip("entry point `plan = datagen.planning.cli:register` not registered yet")
    from parksim.cli import main
    from parksim.tasks import Task, make_scene, scenario_dict

    f = tmp_path / "s.json"
    f.write_text(json.dumps(scenario_dict(make_scene(Task("8", 30, 0)))))
    assert main(["plan", "--scenario", str(f), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["success"] is True
    assert main(["plan", "--scenario", str(tmp_path / "nope.json")]) == 2
