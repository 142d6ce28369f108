"""The whole product through its command line, without external data: generate a few tasks with
cameras, replay one, train a tiny SunnyParking a few steps, evaluate it, and check the reported
metrics against an independent computation on the dumped predictions."""

import json

import numpy as np
import pytest

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def dataset(tmp_path_factory, run_parksim):
    out = tmp_path_factory.mktemp("e2e") / "data"
    run_parksim("generate", "--tasks", "2", "--out", str(out), "--workers", "2", "--quiet")
    return out


def test_generate_replay_train_evaluate(dataset, tmp_path, run_parksim):
    def _parksim(*args):
        return run_parksim(*args).stdout

    episodes = sorted((dataset / "episodes").glob("*.mcap"))
    assert len(episodes) == 2

    summary = _parksim("replay", str(episodes[0]), "--summary")
    assert "shot" in summary.lower()
    still = tmp_path / "still.png"
    _parksim("replay", str(episodes[0]), "--frame", "3", "--png", str(still))
    assert still.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"

    run = tmp_path / "run"
    _parksim("train", "--data", str(dataset), "--config", "tiny", "--out", str(run), "--max-steps", "3",
             "--loader-workers", "0", "--procs", "1", "--quiet")
    ckpt = run / "checkpoint_last.pt"  # no val split among 2 episodes, so no "best"
    assert ckpt.is_file()

    npz = tmp_path / "preds.npz"
    js = _parksim("evaluate", "--checkpoint", str(ckpt), "--data", str(dataset), "--split", "train", "--json",
                  "--dump-predictions", str(npz), "--quiet")
    metrics = json.loads(js)
    d = np.load(npz)
    valid = d["valid"]
    assert d["pred_xy"].shape == d["gt_xy"].shape and d["pred_xy"].shape[:2] == valid.shape
    # independent recomputation: per-sample mean over valid waypoints, then the mean over samples
    dist = np.linalg.norm(d["pred_xy"] - d["gt_xy"], axis=-1)
    keep = valid.any(1)
    l2 = np.mean([dist[i][valid[i]].mean() for i in np.flatnonzero(keep)])
    assert metrics["l2_m"] == pytest.approx(l2, rel=1e-6)
    moving = valid & (d["gt_motion"] != 0)
    acc = float((d["pred_motion"][moving] == d["gt_motion"][moving]).mean())
    assert metrics["motion_accuracy"] == pytest.approx(acc, rel=1e-6)
    for key in ("fourier_diff", "hausdorff_m", "ahe_deg", "shift_error_m"):
        assert key in metrics
