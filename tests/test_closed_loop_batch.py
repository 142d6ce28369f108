"""Batched closed loop: a chunk of tasks driven in lockstep with one batched planner call per tick gives
each task exactly what driving it alone gives; batched inference is bitwise the one-frame pass or is not
used."""

import numpy as np
import pytest

from model.closed_loop.runner import ClosedLoopConfig, run_closed_loop
from model.configs import get_config
from model.data.features import CameraModel
from model.nets.factory import build_model
from model.predict import Planner
from parksim.config import SimConfig
from parksim.errors import UserError
from parksim.render import e2e_parking_rig
from parksim.tasks import Task


def _rig():
    return {c.name: CameraModel(c.width, c.height, c.K, c.T_base_cam)
            for c in e2e_parking_rig(SimConfig.preset("default").vehicle)}


def _frames(n, seed=0):
    rng = np.random.default_rng(seed)
    return [({name: rng.integers(0, 256, (300, 400, 3), dtype=np.uint8) for name in _rig()},
             np.array([rng.uniform(-8, 8), rng.uniform(-8, 8), rng.uniform(-3, 3)]), None) for _ in range(n)]


@pytest.mark.parametrize("name", ["tiny", "cpu/transfuser"])
def test_predict_frames_is_the_one_frame_prediction_bit_for_bit(name):
    """Whatever the kernels do at batch 3 (``cpu/transfuser``'s BEV encoder convolution is not bitwise
    batch-invariant on oneDNN), each frame's prediction is the one ``predict`` gives alone."""
    import torch

    torch.set_num_threads(1)
    c = get_config(name)
    torch.manual_seed(0)
    planner = Planner(build_model(c), c, _rig(), device="cpu")
    frames = _frames(3)
    alone = [planner.predict(*f) for f in frames]
    for _ in range(2):  # the probing first call and a decided one
        together = planner.predict_frames(frames)
        assert planner.batch_invariant(3) is not None
        for a, b in zip(alone, together):
            assert np.array_equal(a.waypoints, b.waypoints, equal_nan=True)
            assert np.array_equal(a.motion, b.motion) and np.array_equal(a.valid, b.valid)


def test_results_do_not_depend_on_the_batch(tiny_checkpoint, needs_renderer):
    tasks = [Task("15", 16, 100), Task("3", 10, 100), Task("H2", 20, 100)]
    runs = {}
    for b in (1, 3):
        cfg = ClosedLoopConfig(max_time=8.0, settle_time=2.0, compare_expert=False, batch=b)
        runs[b] = run_closed_loop(str(tiny_checkpoint), tasks, cfg, workers=1, progress=False)
    assert [(r["slot"], r["spawn"]) for r in runs[3]] == [(t.slot, t.spawn) for t in tasks]
    for one, three in zip(runs[1], runs[3]):
        assert one["policy_calls"] >= 1
        for k in ("outcome", "reason", "time_s", "final_pose", "final_speed", "gear_shifts", "n_shots",
                  "policy_calls", "pos_err_m", "yaw_err_deg"):
            assert one[k] == three[k], k  # exact


def test_batch_must_be_positive():
    with pytest.raises(UserError):
        ClosedLoopConfig(batch=0)
