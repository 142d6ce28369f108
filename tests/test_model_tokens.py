"""Waypoint / motion serialization (model.nets.tokens)."""

import math

import numpy as np
import pytest
import torch

from model.configs import TokenConfig
from model.nets.tokens import (
    BACKWARD,
    FORWARD,
    IGNORE,
    deserialize_waypoints,
    motion_classes,
    serialize_motion_prob,
    serialize_waypoints,
    token_to_value,
    value_to_token,
)

T = TokenConfig()


def test_value_token_round_trip_within_half_a_bin():
    v = torch.linspace(-12, 12, 1001)
    back = token_to_value(value_to_token(v, 12.0, 1200), 12.0, 1200)
    assert float((back - v).abs().max()) <= 12.0 / 1199 + 1e-6  # half of a 24/1199 m bin
    assert value_to_token(torch.tensor([-12.0, 0.0, 12.0]), 12.0, 1200).tolist() == [0, 600, 1199]


def test_values_outside_the_range_clip_to_the_end_bins():
    assert value_to_token(torch.tensor([-30.0, 30.0]), 12.0, 1200).tolist() == [0, 1199]


def test_special_tokens_follow_parking_e2e():
    assert (T.bos, T.eos, T.pad, T.vocab) == (1200, 1201, 1202, 1203)


def test_serialize_layout_with_padding():
    q = 4
    wp = torch.tensor([[[1.0, -2.0, 0.5]] * q])
    valid = torch.tensor([[True, True, False, False]])
    inp, tgt = serialize_waypoints(wp, valid, T, heading=True)
    assert inp.shape == tgt.shape == (1, q + 1, 3)
    t1 = value_to_token(torch.tensor([1.0, -2.0]), 12.0, 1200).tolist() + [
        int(value_to_token(torch.tensor(0.5), math.pi, 1200))]
    assert tgt[0, :, 0].tolist() == [t1[0], t1[0], T.eos, T.pad, T.pad]
    assert tgt[0, 1].tolist() == t1
    assert inp[0, :, 1].tolist() == [T.bos, t1[1], t1[1], T.eos, T.pad]


def test_serialize_full_window_ends_with_eos_and_xy_only():
    wp = torch.zeros(2, 3, 3)
    inp, tgt = serialize_waypoints(wp, torch.ones(2, 3, dtype=torch.bool), T, heading=False)
    assert tgt.shape == (2, 4, 2)
    assert tgt[:, -1].eq(T.eos).all() and inp[:, 0].eq(T.bos).all()


def test_deserialize_stops_at_eos_and_repeats_the_last_waypoint():
    x = value_to_token(torch.tensor([1.0, 2.0, 3.0]), 12.0, 1200)
    tok = torch.stack([torch.cat([x, torch.tensor([T.eos, 5])]), torch.full((5,), 600)], -1)[None]
    wp, valid = deserialize_waypoints(tok, T, heading=False)
    assert valid[0].tolist() == [True, True, True, False, False]
    assert np.allclose(wp[0, :, 0].numpy(), [1, 2, 3, 3, 3], atol=0.011)
    assert torch.isnan(wp[..., 2]).all()


def test_deserialize_with_no_valid_waypoint_is_the_origin():
    tok = torch.full((1, 3, 3), T.eos)
    wp, valid = deserialize_waypoints(tok, T, heading=True)
    assert not valid.any() and torch.equal(wp, torch.zeros(1, 3, 3))


def test_motion_classes_ignore_stationary_and_padding():
    m = torch.tensor([[1, 0, -1, -1]])
    v = torch.tensor([[True, True, True, False]])
    assert motion_classes(m, v).tolist() == [[FORWARD, IGNORE, BACKWARD, IGNORE]]


@pytest.mark.parametrize("p,expect", [(1.0, [100, 0]), (0.0, [0, 100]), (0.337, [33, 66])])
def test_motion_probability_serialization(p, expect):
    assert serialize_motion_prob(torch.tensor(p), T).tolist() == expect
