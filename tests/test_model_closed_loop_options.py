"""The closed-loop options: standstill samples, ego speed and gear inputs, the near-weighted loss
and the near-goal target noise — each off by default (the paper-faithful configuration), all on in the
``closed_loop`` variant."""

import math
from dataclasses import fields, replace

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from model.configs import DataConfig, ExperimentConfig, LossConfig
from model.data.dataset import EpisodeCache, EpisodeDataset
from model.data.features import ego_features, inputs_from_frame
from model.data.samples import (
    PAUSE_EPS,
    FutureTargets,
    future_targets,
    noise_widths,
    noisy_target,
    sample_frames,
    without_pauses,
)
from model.data.synthetic import NpzEpisodeReader, e2e_rig, synthetic_batch, write_synthetic_episode
from model.nets.factory import build_model
from model.presets import CLOSED_LOOP_OPTIONS, get_config
from model.training.losses import compute_losses, near_weights
from parksim.config import SimConfig
from parksim.geometry import pose_to_frame
from parksim.vehicle import Gear

pytestmark = pytest.mark.usefixtures("one_torch_thread")

TINY = get_config("tiny")
TINY_CL = replace(TINY, data=replace(TINY.data, **CLOSED_LOOP_OPTIONS["data"]),
                  loss=replace(TINY.loss, **CLOSED_LOOP_OPTIONS["loss"]))
NEW_FIELDS = {"data": ("standstill_samples", "ego_inputs", "goal_noise_radius", "goal_noise_xy", "goal_noise_yaw",
                       "drop_pauses", "mirror_prob", "speed_dropout"),
              "loss": ("near_halflife",)}


# ----------------------------------------------------------------------------- configs

def test_options_are_off_by_default_and_the_variant_turns_them_on():
    for name in ("cpu", "paper", "tiny", "cpu/transfuser", "cpu/parking_e2e", "cpu/set8"):
        c = get_config(name)
        assert c.data.standstill_samples == 0 and not c.data.ego_inputs and c.data.goal_noise_radius == 0
        assert c.loss.near_halflife == 0 and not c.data.drop_pauses
    cl, sp = get_config("cpu/closed_loop"), get_config("cpu")
    assert not cl.data.drop_pauses
    nop = get_config("cpu/closed_loop_nopause")
    assert nop.data == replace(cl.data, drop_pauses=True) and nop.model == cl.model and nop.loss == cl.loss
    assert nop.data.cache_dict() == cl.data.cache_dict()  # labels only: the same preprocessed cache
    exact = get_config("cpu/closed_loop_exact")  # the near-goal noise everywhere, below the success tolerance
    assert exact.data == replace(nop.data, target_noise_xy=0.05, target_noise_yaw=math.radians(0.5))
    assert exact.model == nop.model and exact.loss == nop.loss and exact.data.cache_dict() == nop.data.cache_dict()
    assert exact.data.target_noise_xy < 0.25 and exact.data.target_noise_yaw < math.radians(2.5)
    assert cl.variant == "closed_loop" and cl.model == sp.model and cl.train == sp.train
    assert cl.data == replace(sp.data, **CLOSED_LOOP_OPTIONS["data"])
    assert cl.loss == replace(sp.loss, **CLOSED_LOOP_OPTIONS["loss"])
    assert ExperimentConfig.from_dict(cl.to_dict()) == cl  # stored with the checkpoint


def test_old_config_dicts_without_the_new_fields_load_as_before():
    for name in ("cpu", "tiny/transfuser"):
        d = get_config(name).to_dict()
        for sec, keys in NEW_FIELDS.items():
            for k in keys:
                del d[sec][k]
        assert ExperimentConfig.from_dict(d) == get_config(name)
    # the default config's preprocessing cache key holds none of the options
    assert set(DataConfig().cache_dict()) == {"image_width", "image_height", "feature_stride", "depth_min",
                                              "depth_max", "depth_step", "frame_stride", "cameras"}
    assert DataConfig().cache_dict() != replace(DataConfig(), ego_inputs=True).cache_dict()
    assert {f.name for f in fields(DataConfig)} >= set(NEW_FIELDS["data"])


@pytest.mark.parametrize("bad", [dict(standstill_samples=-1), dict(standstill_samples=1.5), dict(ego_inputs=1),
                                 dict(goal_noise_radius=-0.1), dict(goal_noise_xy=-1.0), dict(drop_pauses=1)])
def test_bad_data_options_are_refused(bad):
    with pytest.raises(ValueError):
        DataConfig(**bad)


def test_bad_near_halflife_is_refused():
    with pytest.raises(ValueError):
        LossConfig(near_halflife=-1.0)


# ----------------------------------------------------------------------------- (a) standstill samples

def _episode():
    rng = np.random.default_rng(3)
    n = 40
    poses = np.cumsum(rng.normal(0, 0.2, (n, 3)), 0)
    valid = np.zeros(n, bool)
    valid[2:34] = True  # slice 2 .. 33, then 6 recorded frames of the final standstill
    poses[34:] = poses[33] + rng.normal(0, 1e-4, (6, 3))
    motion = np.where(np.arange(n) < 20, 1, -1).astype(np.int8)
    return poses, motion, valid


def test_off_the_padding_is_invalid_as_before():
    poses, motion, valid = _episode()
    assert sample_frames(valid, 1).tolist() == list(range(2, 33))
    f = future_targets(poses, motion, valid, 30, 5)
    assert f.valid.tolist() == [True, True, True, False, False]
    with pytest.raises(ValueError):
        future_targets(poses, motion, valid, 34, 5)


def test_standstill_samples_have_valid_waypoints_that_all_equal_the_final_pose():
    poses, motion, valid = _episode()
    frames = sample_frames(valid, 2, standstill=3)
    assert frames.tolist() == list(range(2, 33, 2)) + [33, 34, 35]
    assert sample_frames(valid, 1, standstill=50).tolist()[-7:] == list(range(33, 40))  # clipped to the recording
    for j in (33, 34, 35):
        f = future_targets(poses, motion, valid, j, 6, standstill=True)
        assert f.valid.all() and (f.motion == 0).all()
        final = pose_to_frame(poses[33], poses[j]).astype(np.float32)
        np.testing.assert_array_equal(f.waypoints, np.repeat(final[None], 6, 0))
    assert np.abs(future_targets(poses, motion, valid, 33, 6, standstill=True).waypoints).max() == 0.0
    # a frame near the end: its own future, then the final pose repeated (the paper's min(j + b, N_i)), valid
    f = future_targets(poses, motion, valid, 31, 5, standstill=True)
    off = future_targets(poses, motion, valid, 31, 5)
    assert f.valid.all() and off.valid.tolist() == [True, True, False, False, False]
    np.testing.assert_array_equal(f.waypoints[:2], off.waypoints[:2])
    np.testing.assert_array_equal(f.waypoints[2:], np.repeat(pose_to_frame(poses[33], poses[31])[None], 3, 0)
                                  .astype(np.float32))
    assert f.motion.tolist() == [-1, -1, 0, 0, 0]


def test_the_dataset_makes_standstill_samples(tmp_path):
    write_synthetic_episode(tmp_path / "ep0.npz", 0, shots=2, split="train")
    cfg = replace(TINY, data=replace(TINY.data, standstill_samples=2))
    (ep,) = EpisodeCache(tmp_path / "cache", cfg, NpzEpisodeReader).episodes([tmp_path / "ep0.npz"])
    (ep0,) = EpisodeCache(tmp_path / "cache", TINY, NpzEpisodeReader).episodes([tmp_path / "ep0.npz"])
    assert ep.n_samples == ep0.n_samples + 2
    ds = EpisodeDataset([ep], cfg)
    tl = NpzEpisodeReader(tmp_path / "ep0.npz").timeline()
    last = int(np.flatnonzero(tl.valid)[-1])
    for i in (len(ds) - 2, len(ds) - 1):
        item = ds[i]
        assert item["frame"] >= last and item["valid"].all() and (item["motion"] == 0).all()
        want = pose_to_frame(tl.pose[last], tl.pose[item["frame"]]).astype(np.float32)
        np.testing.assert_allclose(item["waypoints"], np.repeat(want[None], cfg.data.horizon, 0), atol=1e-6)


# ----------------------------------------------------------------------------- (b) ego speed and gear

def test_ego_features():
    np.testing.assert_array_equal(ego_features(-0.7, Gear.R), np.array([-0.7, 0, 1], np.float32))
    np.testing.assert_array_equal(ego_features(1.5, int(Gear.D)), np.array([1.5, 1, 0], np.float32))
    np.testing.assert_array_equal(ego_features(0.0, Gear.P), np.zeros(3, np.float32))
    with pytest.raises(ValueError):
        ego_features(float("nan"), Gear.D)
    with pytest.raises(ValueError):
        ego_features(0.0, 7)


def test_the_ego_input_is_in_the_items_and_changes_the_model_output(tmp_path):
    write_synthetic_episode(tmp_path / "ep0.npz", 1, shots=2, split="train")
    cfg = replace(TINY, data=replace(TINY.data, ego_inputs=True))
    (ep,) = EpisodeCache(tmp_path / "cache", cfg, NpzEpisodeReader).episodes([tmp_path / "ep0.npz"])
    ds = EpisodeDataset([ep], cfg)
    tl = NpzEpisodeReader(tmp_path / "ep0.npz").timeline()
    for i in range(len(ds)):
        item = ds[i]
        np.testing.assert_array_equal(item["ego"], ego_features(tl.speed[item["frame"]], tl.gear[item["frame"]]))
    assert "ego" not in EpisodeDataset(EpisodeCache(tmp_path / "c0", TINY, NpzEpisodeReader).episodes(
        [tmp_path / "ep0.npz"]), TINY)[0]
    # the input builder of the closed loop: the same features, required with the option
    rgb = {c: np.zeros((300, 400, 3), np.uint8) for c in cfg.data.cameras}
    inp = inputs_from_frame(rgb, np.zeros(3), e2e_rig(), cfg.data, cfg.bev, (0.8, int(Gear.R)))
    np.testing.assert_array_equal(inp["ego"], ego_features(0.8, Gear.R))
    with pytest.raises(ValueError, match="ego"):
        inputs_from_frame(rgb, np.zeros(3), e2e_rig(), cfg.data, cfg.bev)
    assert "ego" not in inputs_from_frame(rgb, np.zeros(3), e2e_rig(), TINY.data, TINY.bev, (0.8, int(Gear.R)))
    # the net reads it: another speed / gear, another output
    torch.manual_seed(0)
    for variant in ("tiny", "tiny/transfuser"):
        c = get_config(variant)
        c = replace(c, data=replace(c.data, ego_inputs=True))
        model = build_model(c).eval()
        b = synthetic_batch(c, 1)
        with torch.no_grad():
            a = model(b)
            b2 = dict(b, ego=torch.tensor([[-1.0, 0.0, 1.0]]))
            z = model(b2)
        key = "token_logits" if "token_logits" in a else "xy"
        assert not torch.equal(a[key], z[key])




def test_speed_dropout_shows_moving_training_samples_standing_and_keeps_everything_else(tmp_path):
    from parksim.vehicle import MOTION_THRESHOLD

    write_synthetic_episode(tmp_path / "ep0.npz", 1, shots=2, split="train")
    ego = replace(TINY, data=replace(TINY.data, ego_inputs=True))
    (ep,) = EpisodeCache(tmp_path / "cache", ego, NpzEpisodeReader).episodes([tmp_path / "ep0.npz"])
    tl = NpzEpisodeReader(tmp_path / "ep0.npz").timeline()
    base = EpisodeDataset([ep], ego, train=True, seed=3)
    for p in (0.0, 0.5, 1.0):
        cfg = replace(ego, data=replace(ego.data, speed_dropout=p))
        ds, ev = EpisodeDataset([ep], cfg, train=True, seed=3), EpisodeDataset([ep], cfg)
        dropped = moving = 0
        for i in range(len(ds)):
            item, ref = ds[(1, i)], base[(1, i)]
            f = item["frame"]
            for k in ("waypoints", "motion", "valid", "target", "images"):  # the label and the rest kept
                np.testing.assert_array_equal(item[k], ref[k])
            want = ego_features(tl.speed[f], tl.gear[f])
            np.testing.assert_array_equal(item["ego"][1:], want[1:])  # the gear kept
            np.testing.assert_array_equal(ev[i]["ego"], want)  # evaluation never drops
            if abs(tl.speed[f]) > MOTION_THRESHOLD:
                moving += 1
                dropped += item["ego"][0] == 0.0
            else:
                assert item["ego"][0] == want[0]
        assert moving > 20
        if p == 0.0:
            assert dropped == 0
        elif p == 1.0:
            assert dropped == moving
        else:
            assert 0.25 * moving < dropped < 0.75 * moving
    with pytest.raises(ValueError, match="speed_dropout"):
        DataConfig(speed_dropout=0.3)  # without the speed input there is nothing to drop
    with pytest.raises(ValueError, match="speed_dropout"):
        DataConfig(ego_inputs=True, speed_dropout=1.5)
    sd, refl = get_config("cpu/closed_loop_speeddrop"), get_config("cpu/closed_loop_reflect")
    assert sd.data == replace(refl.data, speed_dropout=0.3) and sd.model == refl.model and sd.loss == refl.loss
    assert sd.data.cache_dict() == refl.data.cache_dict()  # inputs only: the same preprocessed cache


def test_a_tiny_closed_loop_planner_drives_one_task_with_the_cars_speed_and_gear(tmp_path, monkeypatch,
                                                                                  needs_renderer):
    from model import predict
    from model.closed_loop.runner import OUTCOMES, ClosedLoopConfig, run_closed_loop
    from model.training.train import train
    from parksim.tasks import Task

    eps = tmp_path / "eps"
    eps.mkdir()
    for s in range(2):
        write_synthetic_episode(eps / f"ep{s}.npz", s, shots=2, split="train")
    cfg = replace(TINY_CL, name="tiny/closed_loop", variant="closed_loop")
    summary = train(cfg, eps, tmp_path / "run", opener=NpzEpisodeReader, pattern="*.npz", max_steps=2,
                    progress=False, log=lambda *_: None)
    assert summary["steps"] == 2
    ck = tmp_path / "run" / "checkpoint_last.pt"
    assert ExperimentConfig.from_dict(predict.load_checkpoint(ck)["config"]) == cfg
    seen = []
    real = predict.inputs_from_frame

    def spy(rgb, target, calibration, data, bev, ego=None):
        seen.append(ego)
        return real(rgb, target, calibration, data, bev, ego)

    monkeypatch.setattr(predict, "inputs_from_frame", spy)
    (res,) = run_closed_loop(str(ck), [Task("15", 16, 100)], ClosedLoopConfig(max_time=20.0, settle_time=2.0),
                             workers=1, progress=False)
    assert res["policy"] == "closed_loop" and res["outcome"] in OUTCOMES
    assert res["outcome"] not in ("crash", "planner_failure") and res["policy_calls"] >= 1
    # one input built per planner call (a standing car's repeated frame makes none)
    assert len(seen) == res["planner_calls"] <= res["policy_calls"] and all(e is not None for e in seen)
    speeds, gears = np.array([e[0] for e in seen]), [e[1] for e in seen]
    assert speeds[0] == 0.0 and np.isfinite(speeds).all() and set(gears) <= set(map(int, Gear))
    if res["policy_calls"] > 1:
        assert np.abs(speeds).max() > 0  # the observed speed of a moving car, not a constant


# ----------------------------------------------------------------------------- (c) near-weighted loss

def test_near_weights_golden():
    np.testing.assert_allclose(near_weights(4, 1.0).numpy(), [1.0, 0.5, 0.25, 0.125])
    np.testing.assert_allclose(near_weights(3, 2.0).numpy(), [1.0, 2 ** -0.5, 0.5], rtol=1e-6)
    assert near_weights(5, 0.0) is None


def _gru_case(halflife):
    cfg = get_config("tiny/transfuser")
    cfg = replace(cfg, loss=replace(cfg.loss, near_halflife=halflife, depth=0.0))
    gt = torch.zeros(1, 4, 3)
    xy = torch.tensor([[[1.0, 1.0], [0.0, 4.0], [3.0, -3.0], [50.0, 50.0]]])  # per-waypoint |dx| + |dy|: 2, 4, 6, 100
    batch = {"waypoints": gt, "valid": torch.tensor([[True, True, True, False]]),
             "depth_labels": torch.zeros(1, 1, 1, 1, dtype=torch.uint8)}
    out = {"xy": xy, "depth_logits": torch.zeros(1, 1, 2, 1, 1)}
    return compute_losses(out, batch, cfg)[1]["waypoint"]


def test_near_weighted_waypoint_loss_golden():
    # L1 per waypoint (mean over x, y): 1, 2, 3 (the 4th is padding); weights 1, 1/2, 1/4
    assert _gru_case(0.0) == pytest.approx(2.0)
    assert _gru_case(1.0) == pytest.approx((1 * 1 + 0.5 * 2 + 0.25 * 3) / 1.75)


def test_near_weighted_token_losses_weigh_the_near_waypoints():
    cfg = get_config("tiny")
    model = build_model(cfg).eval()
    b = synthetic_batch(cfg, 2)
    torch.manual_seed(0)
    with torch.no_grad():
        out = model(b)
    plain = compute_losses(out, b, cfg)[1]
    same = compute_losses(out, b, replace(cfg, loss=replace(cfg.loss, near_halflife=1e9)))[1]
    near = compute_losses(out, b, replace(cfg, loss=replace(cfg.loss, near_halflife=1.0)))[1]
    assert same["token_ce"] == pytest.approx(plain["token_ce"], rel=1e-5)
    assert same["waypoint"] == pytest.approx(plain["waypoint"], rel=1e-5)
    assert near["token_ce"] != pytest.approx(plain["token_ce"], rel=1e-4)
    assert near["depth"] == plain["depth"] and near["motion_ce"] == plain["motion_ce"]


# ----------------------------------------------------------------------------- (d) near-goal target noise

def test_near_goal_noise_stays_below_the_success_tolerance():
    d = get_config("cpu/closed_loop").data
    sim = SimConfig()
    assert d.goal_noise_radius > 0
    assert d.goal_noise_xy * math.sqrt(2) < sim.success_pos_tol and d.goal_noise_yaw < sim.success_yaw_tol
    # the paper's noise does not (this is why the option exists)
    assert d.target_noise_xy > sim.success_pos_tol


@settings(max_examples=200, deadline=None)
@given(st.floats(-3, 3), st.floats(-3, 3), st.floats(-3.1, 3.1), st.integers(0, 2 ** 31))
def test_noise_near_the_goal_is_the_small_one_and_far_from_it_the_paper_one(x, y, yaw, seed):
    d = get_config("cpu/closed_loop").data
    sim = SimConfig()
    t = np.array([x, y, yaw], np.float32)
    args = (d.target_noise_xy, d.target_noise_yaw, d.goal_noise_radius, d.goal_noise_xy, d.goal_noise_yaw)
    out = noisy_target(t, np.random.default_rng(seed), *args)
    dyaw = abs((float(out[2]) - yaw + math.pi) % (2 * math.pi) - math.pi)
    if math.hypot(x, y) < d.goal_noise_radius:
        assert noise_widths(t, *args) == (d.goal_noise_xy, d.goal_noise_yaw)
        assert math.hypot(out[0] - x, out[1] - y) < sim.success_pos_tol and dyaw < sim.success_yaw_tol
    else:
        assert noise_widths(t, *args) == (d.target_noise_xy, d.target_noise_yaw)
    # off (radius 0): the same draw as the plain target noise
    np.testing.assert_array_equal(noisy_target(t, np.random.default_rng(seed), d.target_noise_xy, d.target_noise_yaw),
                                  noisy_target(t, np.random.default_rng(seed), *args[:2], 0.0, 0.0, 0.0))


# ----------------------------------------------------------------------------- drop_pauses

def _fut(xs, motion, valid=None):
    xs = np.asarray(xs, float)
    wp = np.column_stack([xs, np.zeros_like(xs), np.zeros_like(xs)]).astype(np.float32)
    v = np.ones(len(xs), bool) if valid is None else np.asarray(valid, bool)
    return FutureTargets(wp, np.asarray(motion, np.int8), v)


def test_a_shift_pause_is_dropped_and_the_final_standstill_kept():
    # forward 0.2 m steps, a 3-waypoint shift pause, reverse, then the final standstill (valid copies)
    xs = [0.2, 0.4, 0.6, 0.6, 0.6, 0.6, 0.4, 0.2, 0.1, 0.1, 0.1]
    mo = [1, 1, 1, 0, 0, 0, -1, -1, -1, 0, 0]
    out = without_pauses(_fut(xs, mo), horizon=8)
    np.testing.assert_allclose(out.waypoints[:, 0], [0.2, 0.4, 0.6, 0.4, 0.2, 0.1, 0.1, 0.1], atol=1e-6)
    assert out.motion.tolist() == [1, 1, 1, -1, -1, -1, 0, 0] and out.valid.all()
    # a standing start: the waypoints on the car are dropped too
    out = without_pauses(_fut([0.0, 0.0, 0.02, 0.1, 0.3], [0, 0, 1, 1, 1]), horizon=3)
    np.testing.assert_allclose(out.waypoints[:, 0], [0.02, 0.1, 0.3], atol=1e-6)
    # fewer than the horizon left (fixed-length on-policy labels): invalid copies of the last one after them
    out = without_pauses(_fut([0.2, 0.2, 0.2, 0.4], [1, 0, 0, 1]), horizon=4)
    assert out.valid.tolist() == [True, True, False, False]
    np.testing.assert_allclose(out.waypoints[:, 0], [0.2, 0.4, 0.4, 0.4], atol=1e-6)
    # the paper's padding (invalid) stays padding
    out = without_pauses(_fut([0.2, 0.4, 0.4, 0.4], [1, 1, 0, 0], [True, True, False, False]), horizon=4)
    assert out.valid.tolist() == [True, True, False, False]


@settings(max_examples=200, deadline=None)
@given(st.lists(st.sampled_from([0.0, 0.0, 0.004, 0.05, 0.3, -0.2]), min_size=2, max_size=40),
       st.integers(0, 40), st.integers(2, 30))
def test_without_pauses_keeps_an_ordered_subsequence_with_no_interior_pause(steps, n_valid, horizon):
    xs = np.cumsum(steps)
    n_valid = min(n_valid, len(xs))
    valid = np.arange(len(xs)) < n_valid
    fut = _fut(xs, np.sign(steps).astype(int), valid)
    out = without_pauses(fut, horizon)
    assert out.waypoints.shape == (horizon, 3) and out.motion.shape == out.valid.shape == (horizon,)
    v = out.valid
    assert not (v[1:] & ~v[:-1]).any()  # still a prefix mask
    kept = out.waypoints[v, 0]
    src = list(fut.waypoints[fut.valid, 0])
    pos = 0
    for x in kept:  # an ordered subsequence of the valid input
        pos = src.index(x, pos) + 1
    # no waypoint within PAUSE_EPS of the one before it, except in the trailing standstill
    gaps = np.abs(np.diff(np.concatenate([[0.0], kept])))
    still = gaps <= PAUSE_EPS
    if still.any():
        assert still[int(np.argmax(still)):].all()


def test_the_dataset_drops_the_pauses_of_its_targets(tmp_path):
    write_synthetic_episode(tmp_path / "ep0.npz", 0, shots=3, split="train")
    cfg = replace(TINY_CL, data=replace(TINY_CL.data, drop_pauses=True))
    (ep,) = EpisodeCache(tmp_path / "cache", cfg, NpzEpisodeReader).episodes([tmp_path / "ep0.npz"])
    ds, ds0 = EpisodeDataset([ep], cfg), EpisodeDataset([ep], TINY_CL)
    changed = 0
    for i in range(len(ds)):
        a, b = ds[i], ds0[i]
        wp = a["waypoints"][a["valid"]]
        gaps = np.hypot(*np.diff(np.vstack([[0.0, 0.0], wp[:, :2]]), axis=0).T)
        still = gaps <= PAUSE_EPS
        if still.any():
            assert still[int(np.argmax(still)):].all()  # only the final standstill stands
        changed += not np.array_equal(a["waypoints"], b["waypoints"])
    assert changed > 0  # the synthetic episode pauses at its gear changes
