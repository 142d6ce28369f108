"""Sample building (model.data.samples): future waypoints in the ego frame, padding, target noise."""

import math

import numpy as np
import pytest

from model.data.samples import (
    episode_shots,
    future_targets,
    noisy_target,
    sample_frames,
    shift_points,
    target_in_ego,
    valid_slice,
)


def _line(n=10, yaw=math.pi / 2):
    """Poses moving 1 m per frame along heading ``yaw`` from (5, 5)."""
    s = np.arange(n, dtype=float)
    return np.stack([5 + s * math.cos(yaw), 5 + s * math.sin(yaw), np.full(n, yaw)], 1)


def test_future_waypoints_are_in_the_ego_frame_of_frame_j():
    poses = _line()
    valid = np.ones(10, bool)
    ft = future_targets(poses, np.ones(10, np.int8), valid, j=2, horizon=4)
    assert np.allclose(ft.waypoints, [[1, 0, 0], [2, 0, 0], [3, 0, 0], [4, 0, 0]], atol=1e-6)
    assert ft.valid.all() and ft.motion.tolist() == [1, 1, 1, 1]


def test_padding_past_the_valid_slice_repeats_the_last_pose_and_is_invalid():
    poses = _line()
    valid = np.zeros(10, bool)
    valid[1:7] = True  # slice = frames 1..6
    motion = np.array([0, 1, 1, -1, -1, 0, -1, 1, 1, 1], np.int8)
    ft = future_targets(poses, motion, valid, j=4, horizon=4)
    assert ft.valid.tolist() == [True, True, False, False]
    assert np.allclose(ft.waypoints[:, 0], [1, 2, 2, 2], atol=1e-6)
    assert ft.motion.tolist() == [0, -1, 0, 0]


def test_turned_trajectory_gets_relative_headings():
    poses = np.array([[0, 0, 0.0], [1, 0, 0.3], [2, 1, -3.0]])
    ft = future_targets(poses, np.ones(3), np.ones(3, bool), j=1, horizon=2)
    assert ft.waypoints[0, 2] == pytest.approx(-3.3 + 2 * math.pi, abs=1e-6)  # wrapped to [-pi, pi)
    assert ft.valid.tolist() == [True, False]


def test_frame_outside_the_slice_is_refused():
    valid = np.array([False, True, True, False])
    with pytest.raises(ValueError):
        future_targets(_line(4), np.ones(4), valid, j=3, horizon=2)


def test_sample_frames_and_slice_checks():
    valid = np.array([0, 1, 1, 1, 1, 1, 0], bool)
    assert valid_slice(valid) == (1, 5)
    assert sample_frames(valid).tolist() == [1, 2, 3, 4]
    assert sample_frames(valid, 2).tolist() == [1, 3]
    with pytest.raises(ValueError, match="contiguous"):
        valid_slice(np.array([1, 0, 1], bool))
    with pytest.raises(ValueError, match="no valid"):
        valid_slice(np.zeros(3, bool))


def test_target_in_ego():
    t = target_in_ego(np.array([3.0, 4.0, math.pi / 2]), np.array([3.0, 2.0, math.pi / 2]))
    assert np.allclose(t, [2.0, 0.0, 0.0], atol=1e-6)


def test_target_noise_is_uniform_within_bounds_and_seeded():
    base = np.array([1.0, 2.0, 3.1], np.float32)
    rng = np.random.default_rng(0)
    out = np.stack([noisy_target(base, rng, 0.3, math.radians(2)) for _ in range(2000)])
    d = out - base
    d[:, 2] = (d[:, 2] + math.pi) % (2 * math.pi) - math.pi
    assert np.abs(d[:, :2]).max() <= 0.3 + 1e-6 and np.abs(d[:, 2]).max() <= math.radians(2) + 1e-6
    assert np.abs(d[:, :2]).max() > 0.28  # uses the range
    assert np.all(out[:, 2] < math.pi)  # wrapped
    a = noisy_target(base, np.random.default_rng(5), 0.3, 0.1)
    b = noisy_target(base, np.random.default_rng(5), 0.3, 0.1)
    assert np.array_equal(a, b)


def test_shift_points_skip_stationary_and_count_shots():
    m = np.array([1, 1, 0, 0, -1, -1, 0, -1, 1])
    v = np.ones(9, bool)
    assert np.flatnonzero(shift_points(m, v)).tolist() == [4, 8]
    assert episode_shots(m, v) == 3
