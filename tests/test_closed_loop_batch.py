"""Batched closed loop: a chunk of tasks driven in lockstep with one batched planner call per tick gives
each task exactly what driving it alone gives; batched inference is bitwise the one-frame pass or is not
used."""

import numpy as np
import pytest
from planner_inputs import planner_frames, planner_rig

from model.closed_loop.batch import evaluate_tasks
from model.closed_loop.runner import ClosedLoopConfig, chunk_size, run_closed_loop
from model.nets.factory import build_model
from model.predict import Planner
from model.presets import get_config
from parksim.errors import UserError
from parksim.tasks import Task


@pytest.mark.parametrize("name", ["tiny", "cpu/transfuser"])
def test_predict_frames_is_the_one_frame_prediction_bit_for_bit(name):
    """Whatever the kernels do at batch 3 (``cpu/transfuser``'s BEV encoder convolution is not bitwise
    batch-invariant on oneDNN), each frame's prediction is the one ``predict`` gives alone."""
    import torch

    torch.set_num_threads(1)
    c = get_config(name)
    torch.manual_seed(0)
    planner = Planner(build_model(c), c, planner_rig(), device="cpu")
    frames = planner_frames(3)
    alone = [planner.predict(*f) for f in frames]
    for _ in range(2):  # the probing first call and a decided one
        together = planner.predict_frames(frames)
        assert planner.batch_invariant(3) is not None
        for a, b in zip(alone, together):
            assert np.array_equal(a.waypoints, b.waypoints, equal_nan=True)
            assert np.array_equal(a.motion, b.motion) and np.array_equal(a.valid, b.valid)


@pytest.mark.parametrize("name", ["cpu/closed_loop_nopause", "cpu/parking_e2e", "tiny/set8"])
def test_the_yukui_planners_batch_for_real(name):
    """SunnyParking and the ParkingE2E-style planner are batch-invariant by construction (per-sample
    perception and motion branch, row-wise decoder steps): the batched pass is taken, not the per-frame
    fallback, and every output -- the motion probabilities too -- is bitwise the one-frame pass."""
    import torch

    torch.set_num_threads(1)
    c = get_config(name)
    torch.manual_seed(1)
    planner = Planner(build_model(c), c, planner_rig(), device="cpu")
    frames = [f + ((0.3 * i, 1),) for i, f in enumerate(planner_frames(4, seed=2))]
    alone = [planner.predict(*f) for f in frames]
    together = planner.predict_frames(frames)
    assert planner.batch_invariant(4) is True
    for a, b in zip(alone, together):
        for k in ("waypoints", "motion", "valid", "motion_prob"):
            x, y = getattr(a, k), getattr(b, k)
            assert (x is None and y is None) or np.array_equal(x, y, equal_nan=True), k


def test_results_do_not_depend_on_the_batch(tiny_checkpoint, needs_renderer):
    tasks = [Task("15", 16, 100), Task("3", 10, 100), Task("H2", 20, 100), Task("7", 4, 100)]
    runs = {}
    for b in (1, 3):
        cfg = ClosedLoopConfig(max_time=8.0, settle_time=2.0, compare_expert=False, batch=b)
        runs[b] = run_closed_loop(str(tiny_checkpoint), tasks, cfg, workers=1, progress=False)
    # one work item of all four at batch 2: the third and fourth start as others end
    cfg = ClosedLoopConfig(max_time=8.0, settle_time=2.0, compare_expert=False, batch=2)
    runs["pool"] = [r.to_dict() for r in evaluate_tasks(str(tiny_checkpoint), tuple((t.slot, t.spawn, t.seed)
                                                                                     for t in tasks), cfg)]
    assert [(r["slot"], r["spawn"]) for r in runs[3]] == [(t.slot, t.spawn) for t in tasks]
    for one, three, pool in zip(runs[1], runs[3], runs["pool"]):
        assert one["policy_calls"] >= 1
        for k in ("outcome", "reason", "time_s", "final_pose", "final_speed", "gear_shifts", "n_shots",
                  "policy_calls", "pos_err_m", "yaw_err_deg"):
            assert one[k] == three[k] == pool[k], k  # exact


def test_work_items_keep_the_batch_full_and_the_workers_even():
    assert chunk_size(100, 1, 2) == 1
    assert chunk_size(1056, 8, 2) == 32  # at most 4 batches
    assert chunk_size(80, 8, 2) == 20  # two items per worker
    assert chunk_size(5, 8, 2) == 8  # never under a batch


def test_batch_must_be_positive():
    with pytest.raises(UserError):
        ClosedLoopConfig(batch=0)


def test_a_standing_cars_repeated_frame_gives_the_same_drive(tiny_checkpoint, needs_renderer, monkeypatch):
    """A tick whose pose, speed and gear repeat the last one's reuses its views and its prediction
    (``CameraRig.repeat_frames``): the drives are those that render and call the planner at every tick,
    exactly, alone and in a batch; the repeats happen (the untrained planner stands) and cost no call."""
    from model.closed_loop.runner import CameraRig, ModelPolicy

    tasks = [Task("15", 16, 100), Task("H2", 20, 100)]
    counted = []
    recall = ModelPolicy.recall

    def counting(self, frame):
        pred = recall(self, frame)
        counted.append(pred is not None)
        return pred

    runs = {}
    for repeat in (True, False):
        monkeypatch.setattr(CameraRig, "repeat_frames", repeat)
        monkeypatch.setattr(ModelPolicy, "recall", counting)
        counted.clear()
        for b in (1, 2):
            cfg = ClosedLoopConfig(max_time=8.0, settle_time=2.0, compare_expert=False, batch=b)
            runs[repeat, b] = run_closed_loop(str(tiny_checkpoint), tasks, cfg, workers=1, progress=False)
        runs[repeat, "hits"] = sum(counted)
    assert runs[True, "hits"] > 0 and runs[False, "hits"] == 0
    for k in ("outcome", "reason", "time_s", "final_pose", "final_speed", "gear_shifts", "policy_calls", "pos_err_m"):
        for i in range(len(tasks)):
            assert runs[True, 1][i][k] == runs[False, 1][i][k] == runs[True, 2][i][k] == runs[False, 2][i][k], k
