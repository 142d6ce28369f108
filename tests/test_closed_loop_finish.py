"""The follower option ``finish`` (outside help): the expert takes over from a car standing near the goal,
in the one-task loop and in the lockstep (batched) loop alike, and nowhere else."""

import dataclasses
import math

import pytest

from model.closed_loop.control import LocalPlan
from model.closed_loop.drive import Drive, drive
from model.closed_loop.metrics import summarize
from model.closed_loop.runner import ClosedLoopConfig
from parksim.errors import UserError
from parksim.rollout import run_batch
from parksim.tasks import Pose, Task, make_scene


class Stand:
    """A planner that never moves the car."""

    name = "stand"
    cameras = False

    def __init__(self):
        self.calls = 0

    def plan(self, obs) -> LocalPlan:
        self.calls += 1
        return LocalPlan.hold()


def _near_goal_scene(ahead: float = 0.6, side: float = 0.08, dyaw_deg: float = 3.0):
    """Slot 3's scene with the car at rest ``ahead`` m further along the goal's heading (still in the slot),
    ``side`` m to its left and turned ``dyaw_deg``: outside the success tolerance."""
    scene = make_scene(Task("3", 16, 100))
    g = scene.goal
    start = Pose(g.x + ahead * math.cos(g.yaw) - side * math.sin(g.yaw),
                 g.y + ahead * math.sin(g.yaw) + side * math.cos(g.yaw), g.yaw + math.radians(dyaw_deg))
    return dataclasses.replace(scene, start=start)


CFG = ClosedLoopConfig(max_time=30.0, settle_time=2.0, compare_expert=False, guard=False)  # camera-less policies


def test_a_planner_that_stands_near_the_goal_fails_alone_and_parks_with_the_finish():
    scene = _near_goal_scene()
    alone = drive(scene, Stand(), CFG, 100)
    assert alone.outcome == "target_fail" and alone.finish_s is None  # in the slot, outside the tolerance
    planner = Stand()
    helped = drive(scene, planner, dataclasses.replace(CFG, finish=1.0), 100)
    assert helped.outcome == "success", helped.reason
    assert helped.finish_s == 0.0 and planner.calls == 0  # the expert drives from the first tick on
    assert helped.to_dict()["finish_s"] == 0.0
    again = drive(scene, Stand(), dataclasses.replace(CFG, finish=1.0), 100)
    assert (again.outcome, again.time_s, again.final_pose) == (helped.outcome, helped.time_s, helped.final_pose)


def test_the_finish_waits_for_the_radius():
    near = _near_goal_scene()
    short = drive(near, Stand(), dataclasses.replace(CFG, finish=0.3), 100)  # 0.6 m off: out of reach
    assert short.outcome == "target_fail" and short.finish_s is None
    far = drive(make_scene(Task("3", 16, 100)), Stand(), dataclasses.replace(CFG, finish=1.0), 100)
    assert far.outcome == "timeout" and far.finish_s is None  # standing at the spawn, far from the goal


def test_the_lockstep_loop_hands_over_as_the_one_task_loop_does():
    scene = _near_goal_scene()
    cfg = dataclasses.replace(CFG, finish=1.0)
    d = Drive(scene, Stand(), cfg, 100)
    # the batched path: the planner's plan comes from outside (here: always "stand") and is replaced
    end = run_batch([d.rollout], lambda obs: [d.driver.follow(o, LocalPlan.hold(), 0.0) for o in obs])[0]
    res = d.result(end)
    one = drive(scene, Stand(), cfg, 100)
    assert (res.outcome, res.time_s, res.final_pose, res.finish_s) == (one.outcome, one.time_s, one.final_pose,
                                                                        one.finish_s)


def test_the_finish_rate_is_summarized():
    rows = [{"slot": "3", "slot_set": "train", "outcome": "success", "pos_err_m": 0.1, "yaw_err_deg": 1.0,
             "parking_time_s": 20.0, "gear_shifts": 2, "finish_s": 12.0},
            {"slot": "4", "slot_set": "train", "outcome": "timeout", "pos_err_m": 5.0, "yaw_err_deg": 9.0,
             "parking_time_s": None, "gear_shifts": 0, "finish_s": None}]
    assert summarize(rows)["expert_finish_rate"] == 0.5


@pytest.mark.parametrize("bad", [-0.5, float("nan"), float("inf")])
def test_a_bad_finish_radius_is_a_user_error(bad):
    with pytest.raises(UserError, match="finish"):
        ClosedLoopConfig(finish=bad)
