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


def test_roll_in_keeps_the_manoeuvre_and_starts_straight():
    from datagen.driving.route import plan_for_driver
    from datagen.planning.collision import path_collision_free
    from datagen.planning.scenario import Scenario
    from parksim.tasks import Task, make_scene, scenario_dict

    prof = get_profile("pull_past")
    assert prof.approach > 0 and get_profile("cautious").approach < prof.approach  # a driver's character
    taken, taken_dirs = 0, set()
    for spawn in (2, 8, 19, 31, 32):
        scn = Scenario.from_dict(scenario_dict(make_scene(Task("5", spawn, 0))))
        plain = plan_for_driver(scn, prof)
        rolled = plan_for_driver(scn, prof, approach=True)
        assert plain.success and rolled.success and plain.stats["approach_m"] == 0.0
        assert rolled.path.n_shots == plain.path.n_shots  # never a different category
        assert rolled.expansions >= plain.expansions  # both plans count against the one budget
        ell = rolled.stats["approach_m"]
        if ell == 0.0:
            assert np.array_equal(rolled.path.rows(), plain.path.rows())
            continue
        taken += 1
        assert ell in (pytest.approx(prof.approach), pytest.approx(prof.approach / 2))
        taken_dirs.add(int(plain.path.direction[1]))
        rows = rolled.path.rows()
        arc = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(rows[:, :2], axis=0).T))])
        head = rows[arc < ell - 1e-6]
        # the roll-in: straight along the start heading (ahead in drive, or back in reverse), no steering
        along = (head[:, 0] - scn.start[0]) * math.cos(scn.start[2]) + (head[:, 1] - scn.start[1]) * math.sin(scn.start[2])
        d0 = plain.path.direction[1]  # the roll-in goes the way the plain route begins
        assert np.all(head[:, 3] == d0) and np.all(np.diff(along) * d0 > 0) and np.allclose(head[:, 4], 0.0)
        v = scn.vehicle
        assert path_collision_free(rows, v.car, scn.obstacles, scn.bounds, v.dims, margin=0.0)
    assert taken >= 2 and taken_dirs == {-1, 1}  # both kinds of roll-in occur
