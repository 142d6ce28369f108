"""``ParkSim/PlannerParking-v0`` (model.closed_loop.planner_env): a plan as the action, the follower drives it."""

import gymnasium as gym
import numpy as np
import pytest

import parksim  # noqa: F401 (registers the envs)
from model.closed_loop.control import tracking_profile
from model.closed_loop.follower_config import FollowerConfig
from model.closed_loop.oracle import OraclePolicy, OracleSpec
from parksim.errors import UserError

TASK = {"slot": "10", "spawn": 16, "task_seed": 100}


def test_registered_with_its_follower_and_spaces():
    env = gym.make("ParkSim/PlannerParking-v0", follower="basic", follower_set=["unstick=on"])
    try:
        inner = env.unwrapped
        assert inner.follower_config.name == "basic" and inner.follower_config.unstick.enabled
        assert inner.follower_config.overrides == ("unstick=on",)
        assert env.action_space["waypoints"].shape == (30, 3) and env.action_space["valid"].n == 30
        obs, info = env.reset(options=TASK)
        assert set(obs["cameras"]) == {"front", "left", "right", "rear"} and info["task"]["slot"] == "10"
        stand = {"waypoints": np.zeros((30, 3), np.float32), "motion": np.ones(30, np.int8),
                 "valid": np.zeros(30, np.int8)}
        obs, reward, term, trunc, info = env.step(stand)  # an empty plan: the car stands
        assert not term and not trunc and abs(float(obs["ego"][0])) == 0.0
    finally:
        env.close()
    with pytest.raises(UserError, match="retrace is the guard's recovery"):
        gym.make("ParkSim/PlannerParking-v0", follower="default", follower_set=["guard=off"])


@pytest.mark.slow
def test_the_oracles_plans_as_actions_park_as_in_the_closed_loop(needs_renderer):
    """The oracle's plans fed through the env (the default follower, its guard on the env's cameras) park the
    car where ``parksim closed-loop --checkpoint oracle`` parks it: the same follower, the same tracker seed."""
    from model.closed_loop.config import ClosedLoopConfig
    from model.closed_loop.task import evaluate_task

    ref = evaluate_task("oracle", (TASK["slot"], TASK["spawn"], TASK["task_seed"]),
                        ClosedLoopConfig(compare_expert=False)).to_dict()
    env = gym.make("ParkSim/PlannerParking-v0", follower=FollowerConfig())
    try:
        env.reset(options=TASK)
        inner = env.unwrapped
        oracle = OraclePolicy(inner._sim.scene, OracleSpec(), tracking_profile("steady"), TASK["task_seed"])
        for _ in range(300):
            vs = inner._state.vehicle
            oracle.advance(vs)
            wp, motion, valid = oracle.predict(np.asarray(vs.pose, dtype=np.float64))
            _, _, term, trunc, info = env.step({"waypoints": wp, "motion": motion, "valid": valid})
            if term or trunc:
                break
        assert info["success"] and ref["outcome"] == "success", ref
        np.testing.assert_allclose(inner._state.vehicle.pose, ref["final_pose"], atol=1e-9)
    finally:
        env.close()
