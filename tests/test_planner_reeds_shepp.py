"""Reeds-Shepp words: shortest length equals OMPL's, every word ends at the goal and respects the
turning radius (checked through parksim's own inverse kinematics)."""

import math

import numpy as np
import pytest

from datagen.planning import reeds_shepp as rs
from parksim.vehicle import inverse_kinematics

R = 2.875 / math.tan(math.radians(30))


def _random_pairs(n, seed=0):
    rng = np.random.default_rng(seed)
    for _ in range(n):
        yield (np.array([*rng.uniform(-12, 12, 2), rng.uniform(-math.pi, math.pi)]),
               np.array([*rng.uniform(-12, 12, 2), rng.uniform(-math.pi, math.pi)]))


def test_shortest_length_matches_ompl():
    ob = pytest.importorskip("ompl.base", reason="OMPL is a benchmark reference: pip install -e '.[bench]'")
    space = ob.ReedsSheppStateSpace(R)
    a, b = space.allocState(), space.allocState()
    for s, g in _random_pairs(400):
        a.setX(s[0]); a.setY(s[1]); a.setYaw(s[2])
        b.setX(g[0]); b.setY(g[1]); b.setYaw(g[2])
        assert rs.rs_length(s, g, R) == pytest.approx(space.distance(a, b), abs=1e-7)


def test_every_word_ends_at_goal_within_turning_radius():
    n_words = 0
    for s, g in _random_pairs(150, seed=1):
        words, lens = rs.all_words(s, g, R)
        assert len(words) >= 1
        for w, ln in zip(words, lens):
            p = rs.rs_sample(s, R, int(w), ln.copy(), 0.1)
            n_words += 1
            assert np.allclose(p[0, :3], s)
            assert math.hypot(*(p[-1, :2] - g[:2])) < 1e-6
            assert abs((p[-1, 2] - g[2] + math.pi) % (2 * math.pi) - math.pi) < 1e-6
            step = np.hypot(*np.diff(p[:, :2], axis=0).T)
            assert step.max() <= 0.1 + 1e-9
            assert np.all(np.abs(p[:, 4]) <= 1 / R + 1e-12)
            assert set(np.unique(p[:, 3])) <= {-1.0, 1.0}
            # the samples are drivable: the bicycle's inverse gives |steer| <= 30 deg and the sign of
            # the motion matches the recorded direction
            v, steer = inverse_kinematics(p[:, :3], 1.0, 2.875)
            moving = np.abs(v) > 1e-9
            assert np.all(np.abs(steer[moving]) <= math.radians(30) + 1e-6)
            assert np.all(np.sign(v[moving]) == p[1:, 3][moving])
            assert np.abs(v).sum() == pytest.approx(np.abs(ln).sum(), rel=1e-3)
    assert n_words > 500


def test_straight_goal_is_a_straight_line():
    p = rs.shortest_path(np.zeros(3), np.array([5.0, 0.0, 0.0]), R, 0.1)
    assert np.allclose(p[:, 1], 0) and np.allclose(p[:, 2], 0)
    assert p[-1, 0] == pytest.approx(5.0)
    back = rs.shortest_path(np.zeros(3), np.array([-3.0, 0.0, 0.0]), R, 0.1)
    assert np.all(back[:, 3] == -1) and back[-1, 0] == pytest.approx(-3.0)
