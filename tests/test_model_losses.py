"""Training losses (model.training.losses)."""

import math

import pytest
import torch

from model.data.features import DEPTH_IGNORE
from model.nets.tokens import serialize_waypoints
from model.presets import get_config
from model.training.losses import depth_loss, motion_losses, near_shift, token_losses


def test_near_shift_window_around_true_shift_points():
    m = torch.tensor([[1, 1, 1, 0, -1, -1, -1, -1, 1, 1]])
    v = torch.ones(1, 10, dtype=torch.bool)
    assert near_shift(m, v, 0)[0].nonzero()[:, 0].tolist() == [4, 8]
    assert near_shift(m, v, 1)[0].nonzero()[:, 0].tolist() == [3, 4, 5, 7, 8, 9]


def _logits_for(p_fwd):
    p = torch.tensor(p_fwd, dtype=torch.float64)
    return torch.stack([torch.log(p), torch.log1p(-p)], -1)[None]


def test_smoothness_is_off_at_a_sharp_true_shift_and_on_elsewhere():
    m = torch.tensor([[1, 1, 1, 1, -1, -1, -1, -1]])
    v = torch.ones(1, 8, dtype=torch.bool)
    sharp = _logits_for([0.99, 0.99, 0.99, 0.99, 0.01, 0.01, 0.01, 0.01])
    ce, smooth = motion_losses(sharp, m, v, window=1)
    assert smooth.item() == pytest.approx(0.0, abs=1e-6)  # the flip lies inside the tolerance window
    jitter = _logits_for([0.99, 0.2, 0.99, 0.99, 0.01, 0.01, 0.01, 0.01])
    _, smooth_j = motion_losses(jitter, m, v, window=1)
    # the window of the shift at 4 covers waypoints 3..5: the free pairs are (0,1), (1,2), (6,7)
    assert smooth_j.item() == pytest.approx((0.79 + 0.79 + 0.0) / 3, abs=1e-6)
    assert ce.item() == pytest.approx(-math.log(0.99), abs=1e-6)


def test_motion_ce_ignores_stationary_and_padding():
    m = torch.tensor([[1, 0, 0, -1]])
    v = torch.tensor([[True, True, True, False]])
    lg = _logits_for([0.9, 0.001, 0.999, 0.999])  # waypoints 1, 2 stationary, 3 padding: not scored
    ce, _ = motion_losses(lg, m, v, window=0)
    assert ce.item() == pytest.approx(-math.log(0.9), abs=1e-6)


def test_depth_loss_ignores_pixels_without_depth():
    logits = torch.zeros(1, 1, 4, 1, 2)
    logits[0, 0, 2, 0, 0] = 10.0
    labels = torch.tensor([[[[2, DEPTH_IGNORE]]]], dtype=torch.uint8)
    assert depth_loss(logits, labels).item() == pytest.approx(-torch.log_softmax(logits[0, 0, :, 0, 0], 0)[2].item())
    assert depth_loss(logits, torch.full_like(labels, DEPTH_IGNORE)).item() == 0.0


def test_token_losses_ignore_pad_and_the_expected_value_term_is_in_metres():
    from dataclasses import replace

    cfg = get_config("tiny")
    cfg = replace(cfg, loss=replace(cfg.loss, token_sigma=0.0))  # hard labels
    t = cfg.tokens
    wp = torch.tensor([[[1.0, -1.0, 0.0], [2.0, -1.0, 0.0], [0.0, 0.0, 0.0]]])
    valid = torch.tensor([[True, True, False]])
    inp, tgt = serialize_waypoints(wp, valid, t, heading=True)
    logits = torch.full((1, 4, 3, t.vocab), -30.0)
    logits.scatter_(-1, tgt.clamp(max=t.vocab - 1)[..., None], 30.0)  # certain of the right tokens
    ce, mse = token_losses(logits, tgt, wp, valid, cfg)
    assert ce.item() < 1e-6 and mse.item() < 1e-3  # bins are 2 cm: the expectation is within a bin
    shifted = torch.roll(logits, 50, dims=-1)  # every component 50 bins off (~1 m in x, y)
    ce2, mse2 = token_losses(shifted, tgt, wp, valid, cfg)
    step = 24 / 1199
    assert ce2.item() > 10
    assert mse2.item() == pytest.approx(2 * (50 * step) ** 2 + (50 * 2 * math.pi / 1199) ** 2, rel=0.02)


def test_soft_token_ce_tends_to_the_hard_one_and_spreads_with_sigma():
    from model.training.losses import soft_token_ce

    t = get_config("tiny").tokens
    torch.manual_seed(0)
    logits = torch.randn(2, 5, 3, t.vocab)
    targets = torch.randint(0, t.n_bins, (2, 5, 3))
    targets[0, 4] = t.eos
    targets[1, 3:] = t.pad
    labels = torch.where(targets == t.pad, -100, targets).flatten()
    hard = torch.nn.functional.cross_entropy(logits.flatten(0, 2), labels)
    assert soft_token_ce(logits, targets, t.n_bins, t.pad, 0.05).item() == pytest.approx(hard.item(), rel=1e-5)
    # the target is a Gaussian of sigma bins: predicting exactly it costs its entropy, 0.5 ln(2 pi e sigma^2)
    bins = torch.arange(t.vocab, dtype=torch.float64)
    def gauss(c):
        return torch.where(bins < t.n_bins, -0.5 * ((bins - c) / 4.0) ** 2, torch.tensor(-1e4, dtype=torch.float64))

    tgt = torch.tensor([[[500]]])
    best = soft_token_ce(gauss(500.0).view(1, 1, 1, -1), tgt, t.n_bins, t.pad, 4.0)
    assert best.item() == pytest.approx(0.5 * math.log(2 * math.pi * math.e * 16), rel=1e-3)
    assert soft_token_ce(gauss(510.0).view(1, 1, 1, -1), tgt, t.n_bins, t.pad, 4.0) > best + 1.0
