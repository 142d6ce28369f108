"""``ModelConfig.output_frame``: the trajectory tokens in the target's frame (variant ``closed_loop_goal``) or
in frames blended from the car to the target along the horizon (``closed_loop_blend``).
The frame change is exact and invertible, the labels at the target become the zero bins, and a planner in
the target frame predicts, in ``base_link``, what the same weights in ``base_link`` tokens predict, moved by
the target's pose."""

import math
from dataclasses import replace

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from model.configs import ModelConfig
from model.data.synthetic import synthetic_batch
from model.nets.factory import build_model
from model.nets.tokens import value_to_token
from model.nets.yukui import from_frame, to_frame, token_frames
from model.presets import get_config
from model.training.losses import compute_losses

pytestmark = pytest.mark.usefixtures("one_torch_thread")

poses = st.tuples(st.floats(-10, 10), st.floats(-10, 10), st.floats(-math.pi, math.pi))


@settings(max_examples=60, deadline=None)
@given(st.lists(poses, min_size=1, max_size=6), poses)
def test_to_frame_and_from_frame_invert_each_other(wps, frame):
    wp = torch.tensor([wps], dtype=torch.float64)
    fr = torch.tensor([frame], dtype=torch.float64)
    back = from_frame(to_frame(wp, fr), fr)
    assert torch.allclose(back[..., :2], wp[..., :2], atol=1e-9)
    d = torch.remainder(back[..., 2] - wp[..., 2] + math.pi, 2 * math.pi) - math.pi
    assert d.abs().max() < 1e-9
    assert to_frame(fr[:, None], fr).abs().max() < 1e-9  # the frame's own pose is its origin
    inner = to_frame(wp, fr)[..., 2]
    assert (inner >= -math.pi).all() and (inner < math.pi).all()


def test_to_frame_golden():
    # a point 1 m ahead of a target at (2, 1) facing +y (90 deg) lies at (1, 0) in the target's frame
    out = to_frame(torch.tensor([[[2.0, 2.0, math.pi / 2]]]), torch.tensor([[2.0, 1.0, math.pi / 2]]))
    assert torch.allclose(out, torch.tensor([[[1.0, 0.0, 0.0]]]), atol=1e-6)


def test_the_variant_and_the_check():
    c = get_config("cpu/closed_loop_goal")
    assert c.model.output_frame == "target" and c.data.reflect_left
    assert get_config("cpu/closed_loop_reflect").model.output_frame == "base_link"
    assert get_config("cpu").model.output_frame == "base_link"  # the paper's
    with pytest.raises(ValueError, match="output frame"):
        ModelConfig(output_frame="map")
    with pytest.raises(ValueError, match="token planner"):
        ModelConfig(kind="transfuser", motion_branch=False, output_frame="target")


def test_labels_at_the_target_are_the_zero_bins():
    c = get_config("tiny/closed_loop_goal")
    torch.manual_seed(0)
    net = build_model(c)
    b = synthetic_batch(c, 2)
    b["waypoints"] = b["target"][:, None].expand(-1, b["waypoints"].shape[1], -1).clone()
    out = net(b)
    zero = int(value_to_token(torch.tensor(0.0), c.tokens.range_xy, c.tokens.n_bins))
    tgt = out["token_targets"][:, :-1]  # the waypoints' tokens (then EOS / PAD where invalid)
    valid = b["valid"].bool()
    assert (tgt[..., 0][valid] == zero).all() and (tgt[..., 1][valid] == zero).all()
    loss, parts = compute_losses(out, b, c)
    assert torch.isfinite(loss)


def twin_predictions(cfg, seed: int):
    """The predictions of a planner of ``cfg`` and of its ``base_link`` twin (the same weights) on one
    synthetic batch: ``(framed, base_link, batch, framed net)``; their valid masks must agree."""
    base = replace(cfg, model=replace(cfg.model, output_frame="base_link"))
    torch.manual_seed(seed)
    net = build_model(cfg).eval()
    net_base = build_model(base).eval()
    net_base.load_state_dict(net.state_dict())
    b = synthetic_batch(cfg, 3, rng=np.random.default_rng(seed + 2))
    pg, pb = net.predict(b), net_base.predict(b)
    assert torch.equal(pg["valid"], pb["valid"])
    return pg, pb, b, net


def test_a_target_frame_planner_predicts_the_base_link_one_moved_by_the_target():
    """Same weights, same inputs: the decoder's tokens are the same, only their frame differs."""
    pg, pb, b, _ = twin_predictions(get_config("tiny/closed_loop_goal"), 3)
    want = from_frame(pb["waypoints"], b["target"].to(pb["waypoints"].dtype))
    assert torch.allclose(pg["waypoints"], want, atol=1e-5)
    assert not torch.allclose(pg["waypoints"], pb["waypoints"], atol=1e-2)


@settings(max_examples=40, deadline=None)
@given(st.lists(poses, min_size=2, max_size=6), poses)
def test_blend_frames_run_from_the_car_to_the_target_and_invert(wps, target):
    wp = torch.tensor([wps], dtype=torch.float64)
    tg = torch.tensor([target], dtype=torch.float64)
    q = wp.shape[1]
    frames = token_frames("blend", tg, q)
    assert frames.shape == (1, q, 3)
    assert torch.allclose(frames[0, -1], tg[0]) and torch.allclose(frames[0, 0], tg[0] / q)
    back = from_frame(to_frame(wp, frames), frames)
    assert torch.allclose(back[..., :2], wp[..., :2], atol=1e-9)
    d = torch.remainder(back[..., 2] - wp[..., 2] + math.pi, 2 * math.pi) - math.pi
    assert d.abs().max() < 1e-9
    per_sample = to_frame(wp, tg)  # a (B, Q, 3) frame stack of the one target is the (B, 3) target frame
    assert torch.allclose(to_frame(wp, tg[:, None].expand(-1, q, -1)), per_sample, atol=1e-12)
    assert token_frames("base_link", tg, q) is None and token_frames("target", tg, q) is tg


def test_a_blend_planner_predicts_the_base_link_one_moved_waypoint_by_waypoint():
    blend = get_config("tiny/closed_loop_blend")
    assert blend.model.output_frame == "blend" and blend.data.reflect_left
    pg, pb, b, net_blend = twin_predictions(blend, 4)
    q = pb["waypoints"].shape[1]
    want = from_frame(pb["waypoints"], token_frames("blend", b["target"].to(pb["waypoints"].dtype), q))
    assert torch.allclose(pg["waypoints"], want, atol=1e-5)
    # the labels: a waypoint at the target is the zero bins at the horizon's end only
    b["waypoints"] = b["target"][:, None].expand(-1, q, -1).clone()
    b["valid"] = torch.ones_like(b["valid"])
    out = net_blend.train()(b)
    zero = int(value_to_token(torch.tensor(0.0), blend.tokens.range_xy, blend.tokens.n_bins))
    last = out["token_targets"][:, q - 1]
    assert (last[..., 0] == zero).all() and (last[..., 1] == zero).all()
    assert torch.isfinite(compute_losses(out, b, blend)[0])
