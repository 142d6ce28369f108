"""Evaluation end to end on synthetic episodes: the JSON equals an independent recomputation from the dump.

The planners are freshly initialised tiny networks (no training needed to check the bookkeeping); the
episodes are ``model.data.synthetic`` ones read through the real dataset path.
"""

from __future__ import annotations

import argparse
import json
from dataclasses import replace

import numpy as np
import pytest
import torch
from test_metrics_reference import assert_matches_reference

from model.data.synthetic import NpzEpisodeReader, e2e_rig, write_synthetic_episode
from model.evaluation.evaluate import (
    EvalOptions,
    dump_predictions,
    evaluate,
    evaluate_planner,
    load_predictions,
    write_outputs,
)
from model.nets.factory import build_model
from model.predict import Planner
from model.presets import get_config
from parksim.errors import UserError

SPLITS = [("test", 1), ("test", 2), ("train", 3), ("test", 3), ("val", 2), ("test", 4)]


@pytest.fixture(scope="module")
def cache_dir(tmp_path_factory):
    return tmp_path_factory.mktemp("cache")


@pytest.fixture(scope="module")
def data_dir(tmp_path_factory):
    d = tmp_path_factory.mktemp("episodes")
    for i, (split, shots) in enumerate(SPLITS):
        write_synthetic_episode(d / f"ep{i:02d}.npz", seed=i, shots=shots, split=split)
    return d


def _planner(variant: str) -> Planner:
    torch.manual_seed(0)
    cfg = get_config(f"tiny/{variant}" if variant != "sunnyparking" else "tiny")
    cfg = replace(cfg, data=replace(cfg.data, frame_stride=3))  # every 3rd frame: ~40 samples, a fast test
    return Planner(build_model(cfg), cfg, e2e_rig(), device="cpu")


def _run(planner, data_dir, cache_dir, **kw):
    opts = EvalOptions(batch_size=8, progress=False, **kw)
    return evaluate_planner(planner, data_dir, "test", opts, opener=NpzEpisodeReader, pattern="ep*.npz",
                            cache_dir=cache_dir)


@pytest.mark.parametrize("variant", ["sunnyparking", "parking_e2e", "transfuser"])
def test_json_equals_recomputation_from_dump(variant, data_dir, cache_dir, tmp_path):
    result, arrays = _run(_planner(variant), data_dir, cache_dir)
    json.dumps(result, allow_nan=False)
    path = dump_predictions(tmp_path / "preds.npz", arrays)
    d = load_predictions(path)
    # the file's layout
    n, q = d["valid"].shape
    assert q == 30 and d["pred_xy"].shape == (n, q, 2) and d["shots"].shape == (n,)
    assert set(np.unique(d["gt_motion"])) <= {-1, 0, 1} and set(np.unique(d["pred_motion"])) <= {-1, 1}
    # only the test episodes, every sample of them; shots are the episodes' categories
    test_files = {f"ep{i:02d}.npz": s for i, (sp, s) in enumerate(SPLITS) if sp == "test"}
    assert set(d["episode_files"]) == set(test_files)
    assert result["episodes"] == len(test_files) and result["samples"] == n
    for e, s in zip(d["episode"], d["shots"]):
        assert test_files[str(d["episode_files"][e])] == s
    assert set(result["by_shots"]) == {str(s) for s in test_files.values()}
    # the figures, recomputed loop by loop from the file alone
    assert_matches_reference(result, d)
    for key in ("l2_m", "fourier_diff", "hausdorff_m", "motion_accuracy", "shift_count_accuracy"):
        assert result[key] is not None
    heading = variant == "sunnyparking"
    assert (result["ahe_deg"] is not None) == heading
    assert result["motion_source"] == ("head" if heading else "path")
    assert np.isnan(d["pred_yaw"]).all() != heading
    from model.evaluation.cli import _table

    lines = _table(result).splitlines()
    assert lines[1].startswith("all") and len(lines) == 2 + len(result["by_shots"])


def test_max_samples_and_report(data_dir, cache_dir, tmp_path):
    result, arrays = _run(_planner("sunnyparking"), data_dir, cache_dir, max_samples=5)
    assert arrays["valid"].shape[0] == 5 and result["samples"] <= 5
    report = tmp_path / "report"
    write_outputs(result, arrays, dump=tmp_path / "p.npz", report=report, name="tiny run")
    r2, a2 = _run(_planner("transfuser"), data_dir, cache_dir, max_samples=5)
    write_outputs(r2, a2, report=report)
    md = (report / "report.md").read_text()
    assert "| tiny_run |" in md and "| tiny_transfuser |" in md and "SunnyParking (paper)" in md
    assert (report / "tiny_run_trajectories.png").stat().st_size > 10_000
    assert (report / "comparison_trajectories.png").is_file()  # both runs share the same samples
    saved = json.loads((report / "results" / "tiny_run.json").read_text())
    assert saved["l2_m"] == result["l2_m"]
    np.testing.assert_array_equal(load_predictions(tmp_path / "p.npz")["pred_xy"], arrays["pred_xy"])


def test_evaluate_from_trained_checkpoint(data_dir, cache_dir, tmp_path):
    from model.training.train import train

    cfg = _planner("sunnyparking").cfg
    train(cfg, data_dir, tmp_path / "run", max_steps=2, cache_dir=cache_dir, device="cpu", opener=NpzEpisodeReader,
          pattern="ep*.npz", progress=False, log=lambda *a, **k: None)
    ck = tmp_path / "run" / "checkpoint_last.pt"
    opts = EvalOptions(batch_size=8, progress=False, device="cpu", max_samples=6)
    result, arrays = evaluate(ck, data_dir, "test", opts, opener=NpzEpisodeReader, pattern="ep*.npz",
                              cache_dir=cache_dir)
    assert result["checkpoint"] == str(ck) and result["training"]["step"] == 2 and result["training"]["elapsed_s"] > 0
    # the same network behind a Planner built from the checkpoint gives the same predictions and figures
    direct, darr = _run(Planner.from_checkpoint(ck, device="cpu"), data_dir, cache_dir, max_samples=6)
    np.testing.assert_array_equal(arrays["pred_xy"], darr["pred_xy"])
    assert result["l2_m"] == direct["l2_m"]
    assert_matches_reference(result, arrays)


def test_split_without_episodes_is_a_user_error(data_dir, cache_dir):
    with pytest.raises(UserError, match="no episodes"):
        evaluate_planner(_planner("sunnyparking"), data_dir, "val", EvalOptions(progress=False),
                         opener=NpzEpisodeReader, pattern="ep05*.npz", cache_dir=cache_dir)
    with pytest.raises(UserError, match="split"):
        evaluate_planner(_planner("sunnyparking"), data_dir, "dev", EvalOptions(progress=False))


def test_cli_arguments_and_errors(tmp_path):
    from model.evaluation.cli import handler, register

    parser = argparse.ArgumentParser(prog="parksim")
    register(parser.add_subparsers())
    args = parser.parse_args(["evaluate", "--checkpoint", str(tmp_path / "none.pt"), "--data", str(tmp_path),
                              "--json", "--dump-predictions", "p.npz", "--report", "rep"])
    assert args.split == "test" and args.json and args.func is handler
    with pytest.raises(UserError, match="checkpoint not found"):
        handler(args)
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"not a checkpoint")
    args = parser.parse_args(["evaluate", "--checkpoint", str(bad), "--data", str(tmp_path)])
    with pytest.raises(UserError, match="checkpoint"):
        handler(args)
    with pytest.raises(SystemExit):
        parser.parse_args(["evaluate", "--checkpoint", "x", "--data", "y", "--split", "dev"])
    with pytest.raises(UserError):
        load_predictions(bad)
