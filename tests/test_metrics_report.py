"""The report: paper rows, our rows mapped onto the paper's tables, the case selection and the PNGs."""

from __future__ import annotations

import json

import numpy as np
import pytest

from model.evaluation import metrics as M
from model.evaluation.evaluate import dump_predictions, model_info
from model.evaluation.report import ablation_set, ablation_table, comparison_table, save_run, select_cases, write_report
from model.presets import get_config


@pytest.mark.parametrize("name, expected", [("cpu", 7), ("cpu/sunnyparking", 7), ("cpu/parking_e2e", 1),
                                            ("tiny/set2", 2), ("paper/set3", 3), ("cpu/set4", 4), ("cpu/set5", 5),
                                            ("cpu/set6", 6), ("cpu/set8", 8), ("cpu/transfuser", None)])
def test_configs_map_onto_the_ablation_sets(name, expected):
    assert ablation_set(model_info(get_config(name))) == expected


def _run(l2, motion_source="head", variant="cpu"):
    r = {"l2_m": l2, "fourier_diff": 20.0, "hausdorff_m": 1.5, "ahe_deg": None, "motion_accuracy": 0.8,
         "shift_error_m": 1.25, "shift_count_accuracy": 0.5, "motion_source": motion_source,
         "shift_table": {"2S": {"P1": {"error_m": 1.0}}, "3S": {"P1": {"error_m": 1.5}, "P2": {"error_m": None}}},
         "model": model_info(get_config(variant))}
    return r


def test_tables_hold_paper_rows_and_ours():
    runs = {"ours": _run(1.234), "tf": _run(2.0, "path", "cpu/transfuser")}
    t1 = comparison_table(runs)
    assert "| SunnyParking (paper) | 1.065 | 19.282 | 1.169 | 5.5 | 1.211 | 0.974 - 1.077 | 1.083 - 1.064 - 0.817 | 1.152 |" in t1
    assert "| TransFuser (paper) | 1.077 | 19.949 | 1.154 | / | 1.528 |" in t1
    assert "| ParkingE2E (paper) | 3.505 | 40.032 | 3.760 |" in t1
    assert "| ours | 1.234 | 20.000 | 1.500 | / | 1.000 | 1.500 - / | / - / - / | 1.250 | 0.800 | 0.500 |" in t1
    assert "| tf | 2.000 |" in t1 and "1.000† | 1.500† - /" in t1
    t2 = ablation_table(runs)
    assert "| 7 | paper |  | ✓ | ✓ext | ✓ |  | 1.065 | 19.282 | 1.169 | 5.5 | 0.838 | 1.152 |" in t2
    assert "| 7 | ours |" in t2 and "| tf |" not in t2  # TransFuser is not an ablation set


def test_select_cases_round_robin_over_categories():
    q = 30
    shots = np.array([1, 1, 2, 2, 3, 3, 4])
    gm = np.ones((7, q), dtype=np.int8)
    gm[3, 10:] = -1  # sample 3: one shift
    gm[5, 5:15] = -1  # sample 5: two shifts
    data = {"shots": shots, "gt_motion": gm, "valid": np.ones((7, q), bool), "episode": np.array([0, 0, 1, 1, 2, 2, 3])}
    # category 1: one episode -> sample 0; category 2: the window with a shift first -> 3; category 3 -> 5
    np.testing.assert_array_equal(select_cases(data, 6), [0, 3, 5, 6])


def test_write_report_files(tmp_path):
    rng = np.random.default_rng(0)
    n, q = 8, 30
    gt = np.cumsum(rng.uniform(0.1, 0.5, (n, q, 2)), axis=1).astype(np.float32)
    gm = np.where(np.arange(q) < 15, 1, -1).astype(np.int8)[None].repeat(n, 0)
    arrays = {"pred_xy": gt + 0.3, "gt_xy": gt, "pred_yaw": np.zeros((n, q), np.float32),
              "gt_yaw": np.zeros((n, q), np.float32), "pred_motion": gm, "gt_motion": gm,
              "valid": np.ones((n, q), bool), "shots": np.arange(n) % 4 + 1, "episode": np.arange(n),
              "target": np.tile(np.float32([6.0, -3.0, 1.5]), (n, 1))}
    res = M.summarize(*(arrays[k] for k in ("pred_xy", "gt_xy", "pred_yaw", "gt_yaw", "pred_motion", "gt_motion",
                                           "valid", "shots")))
    res["model"] = model_info(get_config("cpu"))
    for name in ("a", "b"):
        save_run(tmp_path, name, res)
        dump_predictions(tmp_path / "predictions" / f"{name}.npz", arrays)
    md = write_report(tmp_path).read_text()
    assert "## Comparison (paper Table I)" in md and "| a |" in md and "| b |" in md
    for png in ("a_trajectories.png", "b_trajectories.png", "comparison_trajectories.png"):
        assert (tmp_path / png).stat().st_size > 10_000
        assert f"]({png})" in md
    assert json.loads((tmp_path / "results" / "a.json").read_text())["l2_m"] == pytest.approx(res["l2_m"])
