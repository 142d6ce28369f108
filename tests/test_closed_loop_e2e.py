"""End to end: a `tiny` planner trained a couple of steps drives one closed-loop task (rendered cameras,
the training input builder, the tracking controller, the simulator), and the `closed-loop` command."""

import argparse
import json

import cv2
import pytest

from model.closed_loop.cli import register
from model.closed_loop.metrics import markdown_table, summarize
from model.closed_loop.runner import OUTCOMES, ClosedLoopConfig, run_closed_loop
from parksim.errors import UserError
from parksim.tasks import Task


def _cli(argv):
    ap = argparse.ArgumentParser(prog="parksim")
    register(ap.add_subparsers())
    args = ap.parse_args(argv)
    return args.func(args)


def test_tiny_planner_drives_one_task_end_to_end(tiny_checkpoint, tmp_path, needs_renderer):
    cfg = ClosedLoopConfig(max_time=30.0, settle_time=2.0, video_dir=str(tmp_path / "videos"))
    (res,) = run_closed_loop(str(tiny_checkpoint), [Task("15", 16, 100)], cfg, workers=1, progress=False)
    assert res["policy"] == "sunnyparking" and res["slot"] == "15" and res["slot_set"] == "train"
    assert res["outcome"] in OUTCOMES and res["outcome"] not in ("crash", "planner_failure")
    assert res["policy_calls"] >= 1 and 0 < res["time_s"] <= 30.0 + 1e-6
    assert res["infer_ms_mean"] > 0 and res["render_ms_mean"] > 0 and not res["calibration_mismatch"]
    # the expert drove the same task for the gear-shift comparison, and parked it
    assert res["expert"]["outcome"] == "success" and res["expert"]["gear_shifts"] >= 0
    if res["outcome"] != "success":  # an untrained planner: a replay of the failure, one frame per planner call
        cap = cv2.VideoCapture(res["video"])
        assert cap.isOpened() and int(cap.get(cv2.CAP_PROP_FRAME_COUNT)) == res["policy_calls"]
        ok, frame = cap.read()
        assert ok and frame.shape[0] >= 600 and frame.shape[1] > 1200
        cap.release()
        from parksim.video import probe

        assert probe(res["video"])["codec"] == "h264"
    s = summarize([res])
    assert s["tasks"] == 1 and s[f"{'target_success' if res['outcome'] == 'success' else res['outcome']}_rate"] == 1.0
    assert s["avg_inference_time_ms"] == pytest.approx(res["infer_ms_mean"])
    assert "| tiny | train | 1 |" in markdown_table([("tiny", "train", s)])


def test_command_expert_reference_row_as_json(capsys):
    assert _cli(["closed-loop", "--checkpoint", "expert", "--slots", "15", "--spawns", "16", "--workers", "1",
                 "--json", "--no-progress"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["planner"] == "expert" and len(out["tasks"]) == 1
    s = out["summary"]["train"]
    assert s["tasks"] == 1 and s["target_success_rate"] == 1.0 and s["avg_position_error_m"] < 0.25
    assert out["tasks"][0]["expert"] is None  # the expert is not compared with itself


def test_command_pool_of_two_workers_keeps_task_order(capsys):
    assert _cli(["closed-loop", "--checkpoint", "expert", "--slots", "15,H12", "--spawns", "10", "--workers", "2",
                 "--json", "--no-progress"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert [t["slot"] for t in out["tasks"]] == ["15", "H12"]
    assert set(out["summary"]) == {"train", "heldout", "all"}
    assert all(t["outcome"] == "success" for t in out["tasks"])
    assert out["config"]["follower"]["name"] == "default" and out["config"]["follower"]["overrides"] == []
    # deterministic: the same tasks in this process end exactly where the workers' did
    again = run_closed_loop("expert", [Task("15", 10, 100), Task("H12", 10, 100)], ClosedLoopConfig(), workers=1,
                            progress=False)
    assert [r["final_pose"] for r in again] == [t["final_pose"] for t in out["tasks"]]


def test_command_rejects_bad_input(tmp_path):
    with pytest.raises(UserError, match="no such checkpoint"):
        _cli(["closed-loop", "--checkpoint", str(tmp_path / "none.pt"), "--spawns", "0", "--no-progress"])
    with pytest.raises(UserError, match="spawn grid"):
        _cli(["closed-loop", "--checkpoint", "expert", "--spawns", "40"])
    with pytest.raises(UserError, match="unknown slot"):
        _cli(["closed-loop", "--checkpoint", "expert", "--slots", "99", "--spawns", "0"])
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"not a checkpoint")
    with pytest.raises(UserError, match="not a readable checkpoint"):
        _cli(["closed-loop", "--checkpoint", str(bad), "--spawns", "0", "--no-progress"])
