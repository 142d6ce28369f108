"""Training, checkpoints, resume, the Planner and the `train` command (model.training.train, predict, model.training.cli)."""

import csv
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from model.data.synthetic import NpzEpisodeReader, e2e_rig, write_synthetic_episode, write_synthetic_mcap
from model.predict import Planner, load_checkpoint
from model.presets import get_config, with_overrides
from model.training.train import lr_factor, teacher_prob, train
from parksim.errors import UserError

CFG = get_config("tiny")


pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    d = tmp_path_factory.mktemp("episodes")
    for s in range(3):
        write_synthetic_episode(d / f"ep{s}.npz", s, shots=2 + s % 2, split="val" if s == 2 else "train")
    return d


def _train(data, out, **kw):
    cfg = kw.pop("cfg", CFG)
    return train(cfg, data, out, opener=NpzEpisodeReader, pattern="*.npz", progress=False, log=lambda *_: None, **kw)


def _rows(run):
    with open(run / "metrics.csv") as f:
        return list(csv.DictReader(f))


def test_train_writes_checkpoints_and_metrics_and_resumes(data, tmp_path):
    run = tmp_path / "run"
    s = _train(data, run, max_steps=3)
    assert s["steps"] == 3 and s["epochs_done"] == 0
    assert (run / "checkpoint_last.pt").exists() and (run / "checkpoint_best.pt").exists()
    assert (run / "config.json").exists() and (run / "summary.json").exists()
    rows = _rows(run)
    assert len(rows) == 1 and rows[0]["step"] == "3" and float(rows[0]["val_l2_m"]) > 0
    for k in ("train_loss", "train_depth", "train_token_ce", "val_motion_accuracy", "val_ahe_deg"):
        assert math.isfinite(float(rows[0][k])), k
    ck = load_checkpoint(run / "checkpoint_last.pt")
    assert ck["step"] == 3 and ck["epoch"] == 0 and ck["epoch_step"] == 3
    with pytest.raises(UserError, match="--resume"):
        _train(data, run, max_steps=3)
    s2 = _train(data, run, resume=True, max_steps=5)  # continues inside the first epoch
    assert s2["steps"] == 5 and [r["step"] for r in _rows(run)] == ["3", "5"]
    assert load_checkpoint(run / "checkpoint_last.pt")["optimizer"]["state"]


def test_resume_needs_a_checkpoint_and_the_same_config(data, tmp_path):
    with pytest.raises(UserError, match="no"):
        _train(data, tmp_path / "none", resume=True)
    _train(data, tmp_path / "r", max_steps=1)
    with pytest.raises(UserError, match="config"):
        _train(data, tmp_path / "r", resume=True, cfg=get_config("tiny/transfuser"))


@pytest.mark.slow
def test_resumed_run_matches_an_uninterrupted_one(data, tmp_path):
    from dataclasses import replace

    cfg = with_overrides(get_config("tiny/set8"), epochs=2)  # scheduled sampling and dropout draws repeat too
    cfg = replace(cfg, model=replace(cfg.model, dropout=0.1))
    a, b = tmp_path / "a", tmp_path / "b"
    _train(data, a, cfg=cfg, max_steps=32)  # 29 steps per epoch: crosses into the second epoch
    _train(data, b, cfg=cfg, max_steps=12)
    _train(data, b, cfg=cfg, resume=True, max_steps=32)
    wa = load_checkpoint(a / "checkpoint_last.pt")["model"]
    wb = load_checkpoint(b / "checkpoint_last.pt")["model"]
    assert all(torch.allclose(wa[k].float(), wb[k].float(), atol=1e-5) for k in wa)


def test_channels_last_trains_the_same_weights_per_seed_whatever_the_loader_workers(data, tmp_path):
    """TrainConfig.channels_last: the same weights for the same seed (repeated, 0 or 1 loader workers), the
    losses within 1e-4 of NCHW's (other kernels: other rounding), and the weights NHWC while training."""
    cl = with_overrides(CFG, channels_last=True)
    runs = {"w0": with_overrides(cl, num_workers=0), "w0b": with_overrides(cl, num_workers=0),
            "w1": with_overrides(cl, num_workers=1), "nchw": CFG}
    for name, cfg in runs.items():
        _train(data, tmp_path / name, cfg=cfg, max_steps=3)
    w = {name: load_checkpoint(tmp_path / name / "checkpoint_last.pt")["model"] for name in runs}
    for other in ("w0b", "w1"):
        assert all(torch.equal(w["w0"][k], w[other][k]) for k in w["w0"]), other
    conv = next(v for v in w["w0"].values() if v.dim() == 4 and v.shape[1] > 1 and v.shape[2] > 1)
    assert conv.is_contiguous(memory_format=torch.channels_last) and not conv.is_contiguous()
    loss = {name: float(_rows(tmp_path / name)[0]["train_loss"]) for name in ("w0", "nchw")}
    assert loss["w0"] == pytest.approx(loss["nchw"], rel=1e-4)


def test_a_learning_rate_override_sets_the_schedules_peak(data, tmp_path):
    low = with_overrides(CFG, lr=1e-7)  # below the preset's floor: the floor comes down with it
    assert (low.train.lr, low.train.min_lr) == (1e-7, 1e-7) and with_overrides(CFG).train == CFG.train
    assert with_overrides(CFG, lr=1e-3).train.min_lr == CFG.train.min_lr
    _train(data, tmp_path / "low", cfg=with_overrides(CFG, lr=1e-5), max_steps=2)
    _train(data, tmp_path / "base", max_steps=2)
    assert float(_rows(tmp_path / "low")[0]["lr"]) <= 1e-5 < float(_rows(tmp_path / "base")[0]["lr"])


def test_schedules():
    assert lr_factor(0, 100, 10, 2e-4, 1e-6) == pytest.approx(0.1)
    assert lr_factor(9, 100, 10, 2e-4, 1e-6) == pytest.approx(1.0)
    assert lr_factor(10, 100, 10, 2e-4, 1e-6) == pytest.approx(1.0)
    assert lr_factor(100, 100, 10, 2e-4, 1e-6) == pytest.approx(1e-6 / 2e-4)
    ss = get_config("paper/set8")
    assert teacher_prob(0.1, ss) == 1.0 and teacher_prob(0.9, ss) == 0.0
    assert teacher_prob(15 / 30, ss) == pytest.approx(0.5)  # epoch 15 of the paper's 5 -> 25 ramp
    assert teacher_prob(0.5, get_config("paper")) == 1.0


def test_planner_from_checkpoint_predicts_a_frame(data, tmp_path):
    _train(data, tmp_path / "p", max_steps=2)
    planner = Planner.from_checkpoint(tmp_path / "p" / "checkpoint_last.pt", device="cpu")
    assert planner.name == "sunnyparking" and planner.calibration is not None
    rng = np.random.default_rng(0)
    images = {c: rng.integers(0, 255, (300, 400, 3), dtype=np.uint8) for c in CFG.data.cameras}
    pred = planner.predict(images, np.array([3.0, -4.0, 1.2]))
    q = CFG.data.horizon
    assert pred.waypoints.shape == (q, 3) and pred.motion.shape == (q,) and pred.valid.shape == (q,)
    assert set(np.unique(pred.motion)) <= {-1, 1} and pred.motion_prob.shape == (q, 2)
    again = planner.predict(images, np.array([3.0, -4.0, 1.2]), calibration=e2e_rig())
    assert np.array_equal(pred.waypoints, again.waypoints)  # the checkpoint stores the training rig


def test_baseline_planner_motion_comes_from_the_path(data, tmp_path):
    _train(data, tmp_path / "tf", max_steps=1, cfg=get_config("tiny/transfuser"))
    planner = Planner.from_checkpoint(tmp_path / "tf" / "checkpoint_last.pt", device="cpu")
    images = {c: np.zeros((300, 400, 3), np.uint8) for c in CFG.data.cameras}
    pred = planner.predict(images, np.array([3.0, -4.0, 1.2]))
    assert np.isnan(pred.waypoints[:, 2]).all() and pred.motion_prob is None and pred.valid.all()
    assert set(np.unique(pred.motion)) <= {-1, 1}


def test_bad_checkpoints_are_user_errors(tmp_path):
    (tmp_path / "x.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(UserError, match="not a readable checkpoint"):
        load_checkpoint(tmp_path / "x.pt")
    torch.save({"format": "other"}, tmp_path / "y.pt")
    with pytest.raises(UserError, match="not a parksim model checkpoint"):
        load_checkpoint(tmp_path / "y.pt")
    with pytest.raises(UserError, match="no such checkpoint"):
        load_checkpoint(tmp_path / "z.pt")


def test_train_command_on_real_episode_files(tmp_path, run_command):
    from model.training.cli import register

    def _cli(argv):
        return run_command(register, argv)

    for s, split in ((0, "train"), (1, "val")):
        write_synthetic_mcap(tmp_path / "data" / f"ep{s}.mcap", s, shots=2, split=split, width=200, height=150)
    threads = torch.get_num_threads()
    try:
        rc = _cli(["train", "--data", str(tmp_path / "data"), "--config", "tiny/parking_e2e", "--out",
                   str(tmp_path / "run"), "--max-steps", "2", "--quiet", "--loader-workers", "0", "--threads", "1"])
    finally:
        torch.set_num_threads(threads)
    assert rc == 0 and (tmp_path / "run" / "checkpoint_best.pt").exists()
    assert Planner.from_checkpoint(tmp_path / "run" / "checkpoint_best.pt", device="cpu").name == "parking_e2e"
    with pytest.raises(UserError, match="unknown config"):
        _cli(["train", "--data", str(tmp_path / "data"), "--config", "tiny/nope", "--out", str(tmp_path / "r2")])
    with pytest.raises(UserError, match="no such data directory"):
        _cli(["train", "--data", str(tmp_path / "missing"), "--config", "tiny", "--out", str(tmp_path / "r3")])
    with pytest.raises(UserError, match="at least 1"):
        _cli(["train", "--data", str(tmp_path / "data"), "--config", "tiny", "--out", str(tmp_path / "r4"),
              "--max-steps", "0"])


DDP_SCRIPT = """
import sys, torch
torch.set_num_threads(1)
from model.presets import get_config
from model.data.synthetic import NpzEpisodeReader
from model.training.train import train
s = train(get_config("tiny"), sys.argv[1], sys.argv[2], max_steps=4, opener=NpzEpisodeReader, pattern="*.npz",
          progress=False)
sys.stdout.write(f"STEPS {s['steps']} {s['world_size']}\\n")  # one write: the two ranks share the pipe
"""


@pytest.mark.slow
def test_ddp_over_local_processes(data, tmp_path):
    from model.training.train import train_processes

    s = train_processes(2, 1, CFG, data, tmp_path / "run", max_steps=3, opener=NpzEpisodeReader, pattern="*.npz",
                        progress=False)
    assert s["steps"] == 3 and s["world_size"] == 2
    assert len(_rows(tmp_path / "run")) == 1
    with pytest.raises(UserError, match="already holds a run"):  # checked before any process starts
        train_processes(2, 1, CFG, data, tmp_path / "run", opener=NpzEpisodeReader, pattern="*.npz")


@pytest.mark.slow
def test_ddp_with_torchrun_on_cpu(data, tmp_path):
    """torchrun's ranks (the multi-GPU / multi-machine path) — the same train() as the local processes above."""
    script = tmp_path / "ddp.py"
    script.write_text(DDP_SCRIPT)
    env = dict(os.environ, OMP_NUM_THREADS="1", PYTHONPATH=str(Path(__file__).resolve().parents[1]))
    r = subprocess.run([sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node=2",
                        str(script), str(data), str(tmp_path / "run")], capture_output=True, text=True, env=env,
                       timeout=180)
    assert r.returncode == 0, r.stderr[-3000:]
    assert "STEPS 4 2" in r.stdout
    assert (tmp_path / "run" / "checkpoint_last.pt").exists()


def test_a_run_stopped_by_max_steps_ends_annealed_with_anneal_to_stop(data, tmp_path):
    tc = CFG.train
    mid = _train(data, tmp_path / "mid", max_steps=4)  # the schedule spans every epoch: stopped half-way
    end = _train(data, tmp_path / "end", max_steps=4, anneal_to_stop=True)
    lr_mid, lr_end = float(_rows(tmp_path / "mid")[-1]["lr"]), float(_rows(tmp_path / "end")[-1]["lr"])
    assert mid["steps"] == end["steps"] == 4
    assert lr_end == pytest.approx(tc.min_lr, rel=1e-6) and lr_mid > 10 * tc.min_lr
