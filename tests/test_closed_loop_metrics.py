"""Closed-loop metrics, the end-of-episode classification, task lists and the command's argument parsing."""

import math

import pytest

from model.closed_loop.metrics import markdown_table, summarize, summarize_by_set
from model.closed_loop.runner import ClosedLoopConfig, end_outcome, tasks_for
from parksim.cli_args import parse_int_list
from parksim.errors import UserError
from parksim.tasks import Task, make_scene


def _r(outcome, slot="0", pos=0.1, yaw=1.0, t=20.0, shifts=2, calls=100, infer=30.0, expert=None):
    return {"slot": slot, "slot_set": "heldout" if slot.startswith("H") else "train", "outcome": outcome,
            "pos_err_m": pos, "yaw_err_deg": yaw, "parking_time_s": t if outcome == "success" else None,
            "gear_shifts": shifts, "policy_calls": calls, "infer_ms_mean": infer, "infer_ms_max": infer * 2,
            "render_ms_mean": 6.0, "expert": expert, "skipped": None}


def _e(outcome="success", shifts=2):
    return {"outcome": outcome, "gear_shifts": shifts, "time_s": 25.0}


def test_summary_golden_values():
    rs = [
        _r("success", "0", pos=0.10, yaw=1.0, t=20.0, shifts=3, calls=100, infer=30.0, expert=_e(shifts=2)),
        _r("success", "1", pos=0.20, yaw=2.0, t=30.0, shifts=2, calls=150, infer=40.0, expert=_e(shifts=2)),
        _r("collision", "1", pos=3.0, yaw=40.0, shifts=1, calls=50, infer=20.0, expert=_e(shifts=4)),
        _r("target_fail", "2", pos=0.6, yaw=3.0, calls=300, infer=30.0, expert=_e("timeout", None)),
        {"slot": "3", "slot_set": "train", "outcome": None, "skipped": "spawn footprint overlaps car_r1c07"},
    ]
    s = summarize(rs)
    assert s["tasks"] == 4 and s["skipped"] == 1
    assert s["target_success_rate"] == 0.5 and s["collision_rate"] == 0.25 and s["target_fail_rate"] == 0.25
    assert s["timeout_rate"] == s["outbound_rate"] == s["non_target_success_rate"] == 0.0
    rates = [v for k, v in s.items() if k.endswith("_rate") and not k.startswith(("expert", "gear"))]
    assert sum(rates) == pytest.approx(1.0)
    assert s["avg_position_error_m"] == pytest.approx(0.15)  # successes only (E2E Parking's APE)
    assert s["avg_orientation_error_deg"] == pytest.approx(1.5)
    assert s["avg_parking_time_s"] == pytest.approx(25.0)
    assert s["final_position_error_m"] == pytest.approx((0.1 + 0.2 + 3.0 + 0.6) / 4)
    # per planner call over all steps: (100*30 + 150*40 + 50*20 + 300*30) / 600
    assert s["avg_inference_time_ms"] == pytest.approx(19000 / 600)
    assert s["max_inference_time_ms"] == 80.0
    assert s["gear_shifts_mean"] == 2.5
    assert s["expert_success_rate"] == 0.75 and s["expert_gear_shifts_mean"] == pytest.approx(8 / 3)
    assert s["both_success"] == 2 and s["gear_shift_diff_mean"] == 0.5 and s["gear_shift_abs_diff_mean"] == 0.5
    assert s["gear_shift_match_rate"] == 0.5
    assert s["by_slot"]["1"] == {"tasks": 2, "target_success_rate": 0.5}


def test_summary_without_successes_has_no_averages_and_rejects_unknown_outcomes():
    s = summarize([_r("timeout"), _r("outbound")])
    assert s["target_success_rate"] == 0.0 and s["avg_position_error_m"] is None and s["gear_shifts_mean"] is None
    assert "expert_success_rate" not in s
    with pytest.raises(ValueError, match="unknown outcomes"):
        summarize([_r("parked-ish")])


def test_summary_by_slot_set_and_tables():
    rs = [_r("success", "0"), _r("collision", "H3"), _r("success", "H4")]
    by = summarize_by_set(rs)
    assert set(by) == {"train", "heldout", "all"}
    assert by["train"]["target_success_rate"] == 1.0 and by["heldout"]["target_success_rate"] == 0.5
    table = markdown_table([("sunny", k, v) for k, v in by.items()])
    lines = table.splitlines()
    assert lines[0].startswith("| planner | slots | tasks | TSR %") and len(lines) == 5
    assert "| sunny | heldout | 2 | 50.0 | 0.0 | 0.0 | 50.0 |" in table


def _stopped_at(scene, slot, dx=0.0, dyaw=0.0, reverse_in=True):
    """Rear-axle pose with the body centred in ``slot`` (shifted dx along it), facing out (reverse-in)."""
    off = scene.config.vehicle.center_offset
    yaw = slot.yaw + (0.0 if reverse_in else math.pi) + dyaw
    cx, cy = slot.x + dx * math.cos(slot.yaw), slot.y + dx * math.sin(slot.yaw)
    return (cx - off * math.cos(yaw), cy - off * math.sin(yaw), yaw)


def test_end_outcome_target_fail_non_target_success_and_timeout():
    scene = make_scene(Task("3", 16, 100))
    in_target = _stopped_at(scene, scene.slot, dx=0.8, dyaw=math.radians(4))  # parked, out of tolerance
    assert end_outcome(scene, in_target, 0.0) == "target_fail"
    assert end_outcome(scene, in_target, 0.3) == "timeout"  # still moving
    other = next(s for s in scene.lot.slots if s.row == 1 and s.col == scene.slot.col + 1)
    assert end_outcome(scene, _stopped_at(scene, other, reverse_in=False), 0.0) == "non_target_success"
    assert end_outcome(scene, _stopped_at(scene, other, dyaw=math.radians(30)), 0.0) == "timeout"  # askew
    assert end_outcome(scene, scene.start.as_array(), 0.0) == "timeout"  # standing in the aisle


def test_task_lists_and_number_lists():
    assert [t.slot for t in tasks_for("heldout", [0], [1])] == [f"H{i}" for i in range(16)]
    ts = tasks_for("all", [3, 4], [100])
    assert len(ts) == 64 and ts[0] == Task("0", 3, 100) and ts[-1] == Task("H15", 4, 100)
    assert [t.slot for t in tasks_for(["h2", "7"], [0], [0])] == ["H2", "7"]
    with pytest.raises(UserError):
        tasks_for("nope", [0], [0])
    assert parse_int_list("0-3,7, 5") == [0, 1, 2, 3, 5, 7]
    assert parse_int_list("100") == [100]
    for bad in ("3-1", "x", "-2", "", "1,,2"):
        with pytest.raises(ValueError, match="range A-B"):
            parse_int_list(bad)
    from model.closed_loop.follower_config import FollowerConfig

    with pytest.raises(UserError):
        ClosedLoopConfig(follower=FollowerConfig.resolve("default", ["policy_hz=7"]))
    with pytest.raises(UserError):
        ClosedLoopConfig(driver="nobody")
