"""The rollout loop (parksim.rollout): its ending rules, at the step they happen, its hooks and lockstep runs."""

import dataclasses
import math
import subprocess
import sys

import pytest

from parksim.lot import Obstacle
from parksim.rollout import TIME_TOL, Ending, EndRules, PolicyEnd, Rollout, run, run_batch, run_pool
from parksim.sim import SimState, Simulator
from parksim.tasks import Task, make_scene
from parksim.vehicle import Controls, Gear, VehicleState

SCENE = make_scene(Task("5", 8, 0))
DRIVE = Controls(throttle=0.4, brake=0.0, steer=0.0, gear=Gear.D)
STAND = Controls(throttle=0.0, brake=1.0, steer=0.0, gear=Gear.P)


class Hold:
    """Holds the same controls at every tick."""

    cameras = False

    def __init__(self, c: Controls, period: int = 5):
        self.c, self.period = c, period

    def act(self, obs):
        return self.c


def _open_ground(scene, *obstacles):
    """The scene with only ``obstacles`` (the lot's bounds stay)."""
    return dataclasses.replace(scene, obstacles=tuple(obstacles))


def test_driving_into_a_parked_car_ends_at_the_physics_step_of_contact():
    s = SCENE.start
    ahead = 6.0  # m from the rear axle to the parked car's near end
    c, sn = math.cos(s.yaw), math.sin(s.yaw)
    car = Obstacle("parked", "car", s.x + (ahead + 2.25) * c, s.y + (ahead + 2.25) * sn, s.yaw, 4.5, 1.8, 1.5)
    sim = Simulator(_open_ground(SCENE, car))
    steps = []
    ro = Rollout(sim, EndRules(max_time=60.0), 5, on_physics=[lambda b, ctl, a: steps.append(a.sim.step)])
    res = run(ro, Hold(DRIVE))
    assert res.ending is Ending.COLLISION and "parked" in res.reason and res.info.collided
    # the front bumper (wheelbase + front overhang ahead of the rear axle) reached the car at that step
    v = sim.cfg.vehicle
    front = v.length - v.rear_overhang

    def reach(st: SimState) -> float:
        return (st.vehicle.x - s.x) * c + (st.vehicle.y - s.y) * sn + front

    assert reach(res.sim) >= ahead - 1e-6
    # replay the same controls: no contact one physics step earlier, and the loop stopped right there
    st = sim.initial_state()
    for _ in range(res.sim.step - 1):
        st, info = sim.step_physics(st, DRIVE)
        assert not info.collided
    assert reach(st) < ahead
    assert steps[-1] == res.sim.step and len(steps) == res.sim.step
    assert res.state.ticks == math.ceil(res.sim.step / 5)  # it ended inside the tick's period


def test_standing_still_ends_by_settle_at_the_first_tick_after_settle_time():
    sim = Simulator(SCENE)
    res = run(Rollout(sim, EndRules(max_time=30.0, settle_time=1.0), 5), Hold(STAND))
    assert res.ending is Ending.SETTLED and res.reason.startswith("stood still")
    # still counts from the first physics step: 50 steps of 0.02 s, checked at ticks (every 5 steps)
    assert res.state.still >= 1.0 and res.sim.step == 50 and res.state.ticks == 10


def test_time_limit_ends_at_max_time_and_success_only_when_asked_for():
    sim = Simulator(SCENE)
    res = run(Rollout(sim, EndRules(max_time=2.0), 5), Hold(STAND))
    assert res.ending is Ending.TIME_LIMIT and res.t == pytest.approx(2.0) and res.t >= 2.0 - TIME_TOL
    assert res.state.ticks == 20 and res.sim.step == 100
    # standing on the goal: success at the first physics step, unless the rules leave success to the policy
    g = SCENE.goal
    at_goal = SimState(VehicleState(g.x, g.y, g.yaw, gear=Gear.P))
    res = run(Rollout(sim, EndRules(max_time=2.0), 5, state=at_goal), Hold(STAND))
    assert res.ending is Ending.SUCCESS and res.sim.step == 1 and res.info.success
    res = run(Rollout(sim, EndRules(max_time=2.0, success=False), 5, state=at_goal), Hold(STAND))
    assert res.ending is Ending.TIME_LIMIT


def test_leaving_the_area_is_outbound_and_a_policy_can_end_the_episode():
    sim = Simulator(_open_ground(SCENE))
    ro = Rollout(sim, EndRules(max_time=60.0, outbound_radius=25.0), 1)
    d0 = ro._centre_distance()
    res = run(ro, Hold(DRIVE, period=1))
    assert res.ending is Ending.OUTBOUND and d0 < 25.0
    assert ro._centre_distance() > 25.0 or res.info.out_of_bounds

    class Quits:
        period, cameras = 5, False

        def act(self, obs):
            return PolicyEnd("planner_failure", "no path") if obs.state.t >= 0.5 - 1e-9 else DRIVE

    res = run(Rollout(sim, EndRules(max_time=60.0), 5), Quits())
    assert res.ending is Ending.POLICY and res.label == "planner_failure" and res.reason == "no path"
    assert res.sim.step == 25 and res.state.last_controls == DRIVE


def test_an_actuator_is_asked_every_physics_step_and_hooks_see_every_step():
    calls, ticks, phys = [], [], []

    class Ramp:
        def __init__(self, k):
            self.k = k

        def controls(self, st):
            calls.append((self.k, st.step))
            return Controls(throttle=min(1.0, 0.1 * len(calls)), gear=Gear.D)

    class P:
        period, cameras = 10, False

        def act(self, obs):
            return Ramp(obs.state.step)

    sim = Simulator(_open_ground(SCENE))
    res = run(Rollout(sim, EndRules(max_time=1.0, success=False), 10,
                      on_tick=[lambda s, a: ticks.append(s.sim.step)],
                      on_physics=[lambda b, c, a: phys.append((b.sim.step, a.sim.step, c.throttle))]), P())
    assert res.ending is Ending.TIME_LIMIT and ticks == list(range(0, 50, 10))
    assert [k for k, _ in calls] == [k for k in range(0, 50, 10) for _ in range(10)]
    assert [st for _, st in calls] == list(range(50))
    assert phys == [(i, i + 1, pytest.approx(min(1.0, 0.1 * (i + 1)))) for i in range(50)]


def test_lockstep_batch_gives_the_same_results_as_one_by_one():
    scenes = [make_scene(Task(s, 8, 0)) for s in ("3", "5", "H2")]
    policies = [Hold(DRIVE), Hold(STAND), Hold(Controls(throttle=0.3, steer=0.5, gear=Gear.D))]
    rules = EndRules(max_time=8.0, settle_time=2.0)
    alone = [run(Rollout(Simulator(sc), rules, 5), p) for sc, p in zip(scenes, policies)]
    sizes = []
    ros = [Rollout(Simulator(sc), rules, 5) for sc in scenes]

    def act(observations):
        sizes.append(len(observations))
        live = [p for ro, p in zip(ros, policies) if ro.needs_action()]
        return [p.act(o) for p, o in zip(live, observations)]

    together = run_batch(ros, act)
    assert [r.ending for r in together] == [r.ending for r in alone]
    assert [r.state for r in together] == [r.state for r in alone]
    assert sizes[0] == 3 and sizes == sorted(sizes, reverse=True)  # one call per round, finished ones drop out
    with pytest.raises(RuntimeError, match="ended"):
        ros[0].step(STAND)


def test_a_pool_refills_as_rollouts_end_and_gives_the_same_results():
    scenes = [make_scene(Task(s, 8, 0)) for s in ("3", "5", "H2", "7")]
    policies = [Hold(STAND), Hold(DRIVE), Hold(STAND), Hold(Controls(throttle=0.3, steer=0.5, gear=Gear.D))]
    rules = [EndRules(max_time=t, settle_time=None) for t in (1.0, 3.0, 2.0, 1.6)]
    alone = [run(Rollout(Simulator(sc), r, 5), p) for sc, r, p in zip(scenes, rules, policies)]
    started, rounds, ended = [], [], {}

    def source():
        for k, (sc, r) in enumerate(zip(scenes, rules)):
            started.append(k)
            yield k, Rollout(Simulator(sc), r, 5)

    def act(keys, observations):
        rounds.append(list(keys))
        return [policies[k].act(o) for k, o in zip(keys, observations)]

    run_pool(source(), act, 2, lambda k, res: ended.__setitem__(k, res))
    assert [ended[k].ending for k in range(4)] == [r.ending for r in alone]
    assert [ended[k].state for k in range(4)] == [r.state for r in alone]
    assert max(len(r) for r in rounds) == 2 and rounds[0] == [0, 1]
    for k in (2, 3):  # a task starts the round after one ends, in its place
        i = next(i for i, r in enumerate(rounds) if k in r)
        assert len(rounds[i - 1]) == 2 and set(rounds[i - 1]) - set(rounds[i]) and rounds[i][-1] == k
    assert sum(len(r) for r in rounds) == sum(r.state.ticks for r in alone)  # one call per live tick
    with pytest.raises(ValueError):
        run_pool(iter(()), act, 0, lambda k, r: None)


def test_bad_rules_and_periods_are_refused():
    with pytest.raises(ValueError):
        EndRules(max_time=0.0)
    with pytest.raises(ValueError):
        EndRules(max_time=1.0, settle_time=-1.0)
    with pytest.raises(ValueError):
        Rollout(Simulator(SCENE), EndRules(max_time=1.0), 0)
    with pytest.raises(ValueError, match="acts every"):
        run(Rollout(Simulator(SCENE), EndRules(max_time=1.0), 5), Hold(STAND, period=10))


def test_the_gym_env_is_registered_without_importing_gymnasium():
    code = ("import sys, parksim; assert 'gymnasium' not in sys.modules and 'numpy' not in sys.modules; "
            "import gymnasium; from gymnasium.utils.env_checker import check_env; "
            "env = gymnasium.make(parksim.ENV_ID); check_env(env.unwrapped, skip_render_check=True); print('ok')")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert r.returncode == 0 and r.stdout.strip() == "ok", r.stderr
