"""The follower's configuration (model.closed_loop.follower_config): presets, overrides, files, refusals, and
the pipeline each preset builds (model.closed_loop.follower)."""

import json
import subprocess
import sys

import numpy as np
import pytest

from model.closed_loop.config import ClosedLoopConfig
from model.closed_loop.control import TrackerState, tracking_profile
from model.closed_loop.follower import Follower, GoalHoldRule, SafetyLayer, Tracker, Unstick
from model.closed_loop.follower_config import PRESETS, RULES, FollowerConfig, from_dict, keys, parse_override
from model.dagger.config import DaggerConfig
from parksim.config import VehicleConfig
from parksim.errors import UserError
from parksim.vehicle import Gear

V = VehicleConfig()


def _follower(cfg: FollowerConfig) -> Follower:
    tracker = Tracker(TrackerState(gear=Gear.P), tracking_profile(cfg.tracker.profile), V, 0.02,
                      np.random.default_rng(0), cfg.tracker)
    return Follower(cfg, tracker, V, np.zeros(3), calibration={})


def test_presets_default_has_every_rule_basic_expert_and_dagger_none():
    d = PRESETS["default"]
    assert all(getattr(d, r).enabled for r in RULES)
    for name in ("basic", "expert", "dagger"):
        p = PRESETS[name]
        assert p.name == name and not any(getattr(p, r).enabled for r in RULES)
        assert (p.path, p.policy_hz) == (d.path, d.policy_hz)  # the same path layer and rate
    assert FollowerConfig() == d and FollowerConfig.preset("basic") is PRESETS["basic"]
    # the tuning values of the default, as the closed loop's figures were made with them
    assert (d.goal_rest.radius, d.goal_rest.yaw_deg, d.goal_hold.after, d.goal_hold.release) == (0.5, 10.0, 6, 1.5)
    assert (d.guard.margin, d.guard.stride, d.guard.memory, d.retrace.after, d.retrace.dist) == (0.1, 4, 25, 3, 1.5)
    assert (d.path.reach_tol, d.path.savgol_window, d.tracker.shift_pause, d.tracker.profile) == (0.05, 9, 0.4, "steady")


def test_each_preset_builds_its_layers_and_basic_is_path_and_tracker_alone():
    f = _follower(PRESETS["default"])
    assert len(f.plan_rules) == 1
    assert [type(r) for r in f.segment_rules] == [Unstick, GoalHoldRule, SafetyLayer]
    assert f.safety is not None and f.safety.retrace is not None
    b = _follower(PRESETS["basic"])
    assert b.plan_rules == [] and b.segment_rules == [] and b.safety is None and b.guard_stops == 0
    g = _follower(PRESETS["basic"].with_overrides(["guard=on"]))
    assert [type(r) for r in g.segment_rules] == [SafetyLayer] and g.safety.retrace is None


def test_overrides_set_layers_and_settings_and_are_recorded():
    cfg = FollowerConfig.resolve("default", ["guard.margin=0.15", "retrace=off", "tracker.profile=precise",
                                             "policy_hz=2.5", "goal_hold.after=4"])
    assert cfg.guard.margin == 0.15 and not cfg.retrace.enabled and cfg.tracker.profile == "precise"
    assert cfg.policy_hz == 2.5 and cfg.goal_hold.after == 4 and cfg.name == "default"
    assert cfg.overrides == ("guard.margin=0.15", "retrace=off", "tracker.profile=precise", "policy_hz=2.5",
                             "goal_hold.after=4")
    d = cfg.to_dict()
    assert json.loads(json.dumps(d)) == d and from_dict(d) == cfg  # JSON data, and back
    assert d["guard"]["margin"] == 0.15 and d["overrides"][1] == "retrace=off"
    assert parse_override("unstick=no") == ("unstick.enabled", False)
    assert parse_override("guard.stride=2") == ("guard.stride", 2)
    assert "guard.margin" in keys() and "goal_rest" in keys() and "policy_hz" in keys()


@pytest.mark.parametrize("overrides, match", [
    (["goal_rest=off"], "goal_hold holds the runs goal_rest bends"),  # goal hold would do nothing
    (["guard=off"], "retrace is the guard's recovery"),  # retrace would do nothing
    (["guard.margin=-1"], "guard.margin must be a finite number >= 0"),
    (["guard.margin=abc"], "expected a number"),
    (["guard=maybe"], "expected on or off"),
    (["guard.stride=0"], "guard.stride must be at least 1"),
    (["guard.stride=1.5"], "expected a whole number"),
    (["path.savgol_window=8"], "odd whole number"),
    (["policy_hz=0"], "policy_hz must be a positive number"),
    (["tracker.profile=racer"], "unknown driver profile 'racer'"),
    (["bogus=1"], "unknown follower setting 'bogus'"),
    (["guard.nope=1"], "unknown follower setting 'guard.nope'"),
    (["guard"], "write KEY=VALUE"),
])
def test_a_bad_or_idle_combination_is_a_one_line_error(overrides, match):
    with pytest.raises(UserError, match=match):
        FollowerConfig.resolve("default", overrides)


def test_unknown_preset_names_the_choices():
    with pytest.raises(UserError, match="unknown follower 'fancy': use one of default, basic, expert, dagger"):
        FollowerConfig.resolve("fancy")


def test_a_follower_file_json_and_toml(tmp_path):
    j = tmp_path / "f.json"
    j.write_text(json.dumps({"preset": "basic", "guard": True, "guard.margin": 0.2, "tracker": {"shift_pause": 0.5}}))
    cfg = FollowerConfig.resolve(str(j), ["unstick=on"])
    assert cfg.name == "f.json" and cfg.guard.enabled and cfg.guard.margin == 0.2 and cfg.tracker.shift_pause == 0.5
    assert cfg.unstick.enabled and not cfg.goal_rest.enabled and cfg.overrides == ("unstick=on",)
    t = tmp_path / "f.toml"
    t.write_text('preset = "default"\nretrace = false\n[guard]\nmargin = 0.12\n')
    cfg = FollowerConfig.resolve(str(t))
    assert not cfg.retrace.enabled and cfg.guard.margin == 0.12 and cfg.goal_hold.enabled
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    with pytest.raises(UserError, match="not a follower file"):
        FollowerConfig.resolve(str(bad))
    with pytest.raises(UserError, match="no such follower file"):
        FollowerConfig.resolve(str(tmp_path / "missing.toml"))
    idle = tmp_path / "idle.json"
    idle.write_text(json.dumps({"guard": False}))
    with pytest.raises(UserError, match="retrace is the guard's recovery"):
        FollowerConfig.resolve(str(idle))


def test_the_expert_drives_with_no_rule_and_its_own_profile():
    cfg = ClosedLoopConfig(follower=PRESETS["default"].with_overrides(["tracker.shift_pause=0.5"]), driver="cautious")
    e = cfg.expert_follower()
    assert e.name == "expert" and not any(getattr(e, r).enabled for r in RULES)
    assert e.tracker.profile == "cautious" and e.tracker.shift_pause == 0.5  # the loop's tracker settings
    assert ClosedLoopConfig().expert_follower() == PRESETS["expert"]


def test_dagger_collects_through_the_dagger_preset_and_keeps_the_follower_in_its_settings():
    cfg = DaggerConfig()
    assert cfg.loop_config().follower == PRESETS["dagger"]
    d = cfg.to_dict()
    again = DaggerConfig(**{**d, "probe": tuple(tuple(p) for p in d["probe"])})  # a worker's copy
    assert again == cfg
    dflt = DaggerConfig(follower=PRESETS["default"])
    assert dflt.loop_config().follower.guard.enabled


def test_policy_hz_must_divide_the_physics_rate():
    with pytest.raises(UserError, match="must divide the physics rate"):
        ClosedLoopConfig(follower=FollowerConfig.resolve("default", ["policy_hz=3"]))


def test_closed_loop_help_lists_at_most_15_options_and_the_follower():
    out = subprocess.run([sys.executable, "-m", "parksim.cli", "closed-loop", "--help"], capture_output=True,
                         text=True, check=True).stdout
    opts = [ln for ln in out.splitlines() if ln.lstrip().startswith("-")]
    assert len(opts) <= 15, opts
    assert any("--follower NAME|FILE" in ln for ln in opts) and any("--follower-set" in ln for ln in opts)


def test_a_bad_follower_flag_is_one_line_and_exit_2():
    r = subprocess.run([sys.executable, "-m", "parksim.cli", "closed-loop", "--checkpoint", "expert", "--slots", "0",
                        "--spawns", "0", "--follower-set", "goal_rest=off"], capture_output=True, text=True)
    assert r.returncode == 2 and r.stderr.strip().count("\n") == 0
    assert r.stderr.startswith("parksim: error: follower: goal_hold holds the runs")


def test_the_commands_defaults_are_the_configs():
    """One place for each default: ``closed-loop`` and ``dagger`` parse to their configs' defaults."""
    from model.dagger.config import lot_train_slots, parse_probe, parse_slots
    from parksim.cli import build_parser

    p = build_parser()
    a = p.parse_args(["closed-loop", "--checkpoint", "oracle"])
    cl = ClosedLoopConfig()
    assert a.batch == cl.batch and FollowerConfig.resolve(a.follower, a.follower_set) == cl.follower
    assert a.visual == cl.visual == "plain" and a.lot == cl.lot
    d = p.parse_args(["dagger", "--checkpoint", "c.pt", "--data", "d", "--out", "o"])
    dc = DaggerConfig()
    b0, decay = (float(x) for x in d.beta.split(","))
    assert (d.rounds, d.tasks_per_round, b0, decay, d.epochs_per_round, d.max_time, d.seed, d.procs,
            d.onpolicy_repeat) == (dc.rounds, dc.tasks_per_round, dc.beta0, dc.beta_decay, dc.epochs_per_round,
                                   dc.max_time, dc.seed, dc.procs, dc.onpolicy_repeat)
    assert parse_probe(d.probe) == dc.probe and d.slots is None and lot_train_slots(d.lot) == dc.slots
    assert parse_slots("0-15") == dc.slots and d.visual == dc.visual == "plain" and d.lot == dc.lot
    assert FollowerConfig.resolve(d.follower, d.follower_set) == dc.follower
