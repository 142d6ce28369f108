"""Driver profiles: at least eight documented, valid styles; per-episode sampling is seeded."""

import dataclasses
import math

import numpy as np
import pytest

from datagen.driving.drivers import PROFILES, DriverProfile, driver_for, get_profile
from datagen.driving.route import planner_config
from parksim.errors import UserError


def test_eight_distinct_documented_profiles():
    assert len(PROFILES) >= 8
    styles = set()
    for name, p in PROFILES.items():
        assert p.name == name and len(p.description) > 20
        d = p.to_dict()
        styles.add(tuple(v for k, v in d.items() if k not in ("name", "description")))
        assert p.steer_rate <= math.radians(40) + 1e-12
    assert len(styles) == len(PROFILES)
    assert {driver_for(i).name for i in range(len(PROFILES))} == set(PROFILES)


def test_sampling_is_seeded_and_stays_valid():
    p = get_profile("sloppy")
    a = p.sample(np.random.default_rng(5))
    b = p.sample(np.random.default_rng(5))
    c = p.sample(np.random.default_rng(6))
    assert a == b and a != c
    for seed in range(50):
        q = get_profile("confident").sample(np.random.default_rng(seed))
        DriverProfile(**q.to_dict())  # re-validates
        assert q.steer_rate <= math.radians(40) + 1e-12 and q.steer_limit_frac <= 1.0
        for f in ("forward_speed", "margin_car", "switch_cost"):
            base = getattr(get_profile("confident"), f)
            assert abs(getattr(q, f) - base) <= 0.1 * base + 1e-12


def test_bad_profiles_are_refused():
    with pytest.raises(ValueError):
        DriverProfile("x", "too fast a wheel", steer_rate=math.radians(60))
    with pytest.raises(ValueError):
        dataclasses.replace(get_profile("steady"), steer_limit_frac=1.2)
    with pytest.raises(UserError):
        get_profile("nobody")


def test_planning_preferences_reach_the_planner():
    p = get_profile("cautious")
    cfg = planner_config(p)
    assert cfg.margin_car == p.margin_car and cfg.switch_cost == p.switch_cost
    assert cfg.steer_limit_frac == p.steer_limit_frac and cfg.reverse_cost == p.reverse_cost
