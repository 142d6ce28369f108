"""``--lot`` in ``plan``, ``expert-grid``, ``generate`` (and ``--lots``), ``closed-loop`` and ``dagger``: the
layout reaches every task, slot labels and sets resolve against the chosen lot's own slots, the default
lot is the runs' of no flag, and bad names are one-line errors."""

from __future__ import annotations

import json
from types import SimpleNamespace

import pytest

from datagen.generation import job
from datagen.generation.cli import generate_lots
from datagen.generation.generate import GenerateOptions, raw_spec
from parksim.cli import main
from parksim.errors import UserError
from parksim.layouts import lot_config
from parksim.lot import build_lot


def _one_error(capsys, argv, match):
    rc = main(argv)
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and err[0].startswith("parksim: error: ") and match in err[0], err
    return err[0]


# ------------------------------------------------------------------------------------------------ generate
def test_mixed_lots_take_turns_and_draw_each_lots_own_slots():
    drivers = job.driver_names()
    lots = ("angled60", "parallel", "random:3")
    specs = [raw_spec(i, 5, drivers, lots) for i in range(300)]
    assert [s.lot for s in specs[:6]] == list(lots) * 2
    for s in specs:
        lot = build_lot(lot_config(s.lot))
        lot.slot_by_label(s.slot)  # a target slot of that lot
        assert int(s.slot) < lot.config.n_targets and 0 <= s.spawn < 33 and s.driver_seed == (5 << 20) + s.index
    # deterministic, and each lot's tasks are distinct (slot, spawn) cells within a round
    assert specs == [raw_spec(i, 5, drivers, lots) for i in range(300)]
    par = [(s.slot, s.spawn) for s in specs if s.lot == "parallel"]
    assert len(set(par)) == len(par)
    assert raw_spec(7, 5, drivers, lots) != raw_spec(7, 6, drivers, lots)


def test_one_lot_draws_as_the_default_does_and_the_default_row_has_no_lot_key():
    drivers = job.driver_names()
    for i in (0, 1, 527, 528, 1000):
        d, w = raw_spec(i, 2, drivers), raw_spec(i, 2, drivers, ("wide",))
        assert (d.slot, d.spawn, d.seed, d.driver, d.driver_seed) == (w.slot, w.spawn, w.seed, w.driver, w.driver_seed)
        assert d.lot == "" and w.lot == "wide"
    row = job.failure_row(raw_spec(0, 0, drivers), "invalid_spawn").to_dict()
    assert "lot" not in row and job.RawRow.from_dict(row).spec.lot == ""
    row = job.failure_row(raw_spec(0, 0, drivers, ("garage",)), "invalid_spawn").to_dict()
    assert row["lot"] == "garage" and job.RawRow.from_dict(row).spec.lot == "garage"


def test_generate_lot_flags():
    ns = lambda lot=None, lots=None: SimpleNamespace(lot=lot, lots=lots)  # noqa: E731
    assert generate_lots(ns()) == () == generate_lots(ns(lot="town04_opt"))
    assert generate_lots(ns(lot="garage")) == ("garage",)
    assert generate_lots(ns(lots="narrow,random:0-2")) == ("narrow", "random:0", "random:1", "random:2")
    for bad, match in ((ns(lot="garage", lots="wide"), "give one of them"), (ns(lots="wide,wide"), "named twice"),
                       (ns(lots="random:5-2"), "end is before the start"), (ns(lot="nope"), "unknown lot")):
        with pytest.raises(UserError, match=match):
            generate_lots(bad)
    opts = GenerateOptions(tasks=2, out="x", lots=("parallel", "random:1"))
    assert opts.pinned()["lots"] == ["parallel", "random:1"] and "lots" not in GenerateOptions(tasks=2, out="x").pinned()


def test_generate_bad_lots_write_nothing(capsys, tmp_path):
    out = tmp_path / "d"
    _one_error(capsys, ["generate", "--tasks", "1", "--out", str(out), "--lots", "wide,nope"], "unknown lot 'nope'")
    _one_error(capsys, ["generate", "--tasks", "1", "--out", str(out), "--lot", "wide", "--lots", "narrow"], "--lots")
    assert not out.exists()


def test_a_mixed_lot_task_simulates_in_its_lot():
    spec = raw_spec(1, 0, job.driver_names(), ("angled45", "parallel"))
    scene = spec.scene()
    assert scene.lot.config.name == "parallel" and scene.slot.target_index == int(spec.slot)
    assert scene.task.reverse_in == scene.lot.reverse_in


# ------------------------------------------------------------------------------------------------ expert-grid
def test_expert_grid_plans_in_the_chosen_lot():
    from datagen.generation.grid_eval import evaluate_grid, lot_targets

    assert lot_targets(None) == 16 and lot_targets("parallel") == len(build_lot(lot_config("parallel")).target_slots)
    rep = evaluate_grid(slots=[0], seeds=[0], spawns=[16], drive=False, lot="angled60")
    (rec,) = rep.records
    assert rec["lot"] == "angled60" and rec["valid"] and rec["plan_success"] and rec["collision_free"]


def test_expert_grid_of_several_lots_has_a_row_per_lot():
    from datagen.generation.grid_eval import evaluate_grid

    rep = evaluate_grid(slots=[1], seeds=[0], spawns=[16, 20], drive=False, lot=("random:2", "random:10", "parallel"))
    assert [r["lot"] for r in rep.records] == ["random:2"] * 2 + ["random:10"] * 2 + ["parallel"] * 2
    rows = [line.split()[0] for line in rep.table().splitlines()[:5]]
    assert rows == ["lot", "parallel", "random:2", "random:10", "all"]


def test_expert_grid_slots_are_the_lots_own(capsys):
    n = lot_config("parallel").n_targets
    _one_error(capsys, ["expert-grid", "--lot", "parallel", "--slots", str(n), "--planner-only"],
               f"--slots must lie in 0-{n - 1}")
    _one_error(capsys, ["expert-grid", "--lot", "angled99"], "unknown lot 'angled99'")
    _one_error(capsys, ["expert-grid", "--lot", "wide", "--lots", "random:0-3"], "give one of them")
    _one_error(capsys, ["expert-grid", "--lots", "random:0-3", "--slots", "0", "--spawns", "33"], "cells 0-32")


# ------------------------------------------------------------------------------------------------ plan
def test_plan_solves_a_task_of_the_chosen_lot(capsys, tmp_path):
    assert main(["plan", "--lot", "parallel", "--slot", "2", "--spawn", "5", "--json"]) == 0
    res = json.loads(capsys.readouterr().out)
    assert res["success"] and res["collision_free"]
    scene = build_lot(lot_config("parallel")).slot_by_label("2")
    x, y, _, _ = res["path"][-1]
    assert abs(x - scene.x) < 4 and abs(y - scene.y) < 1  # the goal lies in that lot's slot 2
    _one_error(capsys, ["plan", "--lot", "garage"], "give --scenario FILE or --slot K")
    assert main(["task", "--slot", "1", "--export", str(tmp_path / "s.json")]) == 0
    _one_error(capsys, ["plan", "--scenario", str(tmp_path / "s.json"), "--lot", "wide"], "--lot names a task")
    _one_error(capsys, ["plan", "--lot", "parallel", "--slot", "H99"], "unknown slot 'H99' in lot parallel")


# ------------------------------------------------------------------------------------------------ closed-loop
def test_slot_sets_resolve_against_the_lots_slots():
    from model.closed_loop.runner import SLOT_SETS, slot_sets, tasks_for

    lot = build_lot(lot_config("garage"))
    assert slot_sets(None) == SLOT_SETS and slot_sets("town04_opt") == SLOT_SETS
    sets = slot_sets("garage")
    assert sets["train"] == tuple(s.label for s in lot.target_slots) and sets["heldout"][0] == "H0"
    assert [t.slot for t in tasks_for("all", [0], [100], "garage")] == list(sets["train"] + sets["heldout"])
    assert len(tasks_for("train", [0], [100], "parallel")) == lot_config("parallel").n_targets


def test_closed_loop_config_carries_the_lot():
    from model.closed_loop.expert_cache import run_key
    from model.closed_loop.runner import ClosedLoopConfig, config_dict
    from model.closed_loop.task import task_scene

    cfg = ClosedLoopConfig(lot="angled45")
    assert cfg.sim.lot == lot_config("angled45") and config_dict(cfg)["lot"] == "angled45"
    assert ClosedLoopConfig().sim.lot == lot_config(None) and config_dict(ClosedLoopConfig())["lot"] is None
    scene, who = task_scene(("3", 16, 100), cfg)
    assert scene.lot.config.name == "angled45" and not scene.task.reverse_in  # angled: head-in, its own way
    assert run_key(("3", 16, 100), cfg) != run_key(("3", 16, 100), ClosedLoopConfig())
    with pytest.raises(UserError, match="unknown lot"):
        ClosedLoopConfig(lot="angled30")


def test_closed_loop_unknown_slot_of_the_lot_is_one_line(capsys):
    _one_error(capsys, ["closed-loop", "--checkpoint", "expert", "--lot", "parallel", "--slots", "H40", "--spawns", "0"],
               "unknown slot 'H40' in lot parallel")


# ------------------------------------------------------------------------------------------------ dagger
def test_dagger_slots_are_the_lots_targets():
    from model.dagger import config as C
    from model.dagger import loop as L

    par = C.lot_train_slots("parallel")
    assert C.lot_train_slots(None) == C.TRAIN_SLOTS and par == tuple(str(i) for i in range(len(par)))
    cfg = C.DaggerConfig(lot="parallel", slots=par, probe=(("0", 0), ("H1", 16)))
    assert cfg.loop_config().lot == "parallel" and cfg.to_dict()["lot"] == "parallel"
    assert "lot" not in C.DaggerConfig().to_dict()  # the default lot: the settings of runs without the flag
    with pytest.raises(UserError, match=f"training slots 0-{len(par) - 1}"):
        C.DaggerConfig(lot="parallel", slots=("15",), probe=(("0", 0),))
    with pytest.raises(UserError, match="unknown slot 'H40'"):
        C.DaggerConfig(lot="parallel", slots=par, probe=(("H40", 0),))
    tasks = L.round_tasks(3, 0, 4, exclude=set(), slots=par, lot="parallel")
    assert len(tasks) == 4 and all(t.slot in par and t.reverse_in for t in tasks)
