"""``PlannerParkingEnv``: the simulator behind the gymnasium API with a planner's plan as the action.

``gymnasium.make("ParkSim/PlannerParking-v0", follower="basic", follower_set=["guard=on"])``. One ``step`` is
one policy tick (``FollowerConfig.policy_hz``, 5 Hz by default): the action is a plan in the planners' output
format, and the follower (:mod:`model.closed_loop.follower`, the same pipeline ``parksim closed-loop``
drives with) follows it at every physics step until the next tick.

Action (``Dict``): ``waypoints`` (30, 3) float32 x, y [m], yaw [rad, NaN = unknown] in ``base_link`` of the
tick, waypoint ``i`` where the car should be ``0.2 (i + 1)`` s later (the planners' 5 Hz future); ``motion`` (30,) int8 +1
forward / -1 reverse; ``valid`` (30,) int8 1 / 0 (the valid prefix is the plan). Observation, ending rules,
rewards and ``info`` are those of :class:`parksim.env.ParkingEnv` with ``cameras=True`` (the four RGB
views); the tracker is seeded from the task as in the closed loop (``[task seed, slot index, spawn, 77]``),
so a task and a sequence of plans give the same episode as :func:`model.closed_loop.drive.drive`.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import replace

import numpy as np
from gymnasium import spaces

from model.closed_loop.control import TrackerState, plan_from_prediction, tracking_profile
from model.closed_loop.follower import Follower, Tracker
from model.closed_loop.follower_config import FollowerConfig
from model.closed_loop.oracle import HORIZON
from model.closed_loop.policies import CameraRig
from parksim.config import SimConfig
from parksim.env import ParkingEnv
from parksim.rollout import EndRules, Rollout
from parksim.vehicle import Gear

ENV_ID = "ParkSim/PlannerParking-v0"  # registered through the ``parksim.envs`` entry point (pyproject.toml)


class PlannerParkingEnv(ParkingEnv):
    """See the module docstring. ``follower``: a preset name, a ``.json`` / ``.toml`` file or a
    :class:`FollowerConfig`; ``follower_set``: ``KEY=VALUE`` overrides; ``max_steps``: policy ticks before the
    episode is truncated (300 at 5 Hz: the closed loop's 60 s); the other arguments as :class:`ParkingEnv`'s."""

    def __init__(self, follower: str | FollowerConfig = "default", follower_set: Sequence[str] = (),
                 config: SimConfig | None = None, slots: Sequence[str] | None = None, max_steps: int = 300,
                 render_mode: str | None = None, reward_success: float = 10.0, reward_collision: float = -10.0,
                 step_cost: float = 0.01):
        fcfg = follower if isinstance(follower, FollowerConfig) else FollowerConfig.resolve(str(follower), ())
        self.follower_config = fcfg.with_overrides(follower_set)
        cfg = replace(config or SimConfig(), control_hz=self.follower_config.policy_hz)  # one step, one tick
        super().__init__(cfg, slots, max_steps, True, render_mode, reward_success, reward_collision, step_cost)
        self.action_space = spaces.Dict({
            "waypoints": spaces.Box(-np.inf, np.inf, (HORIZON, 3), np.float32),
            "motion": spaces.Box(-1, 1, (HORIZON,), np.int8),
            "valid": spaces.MultiBinary(HORIZON),
        })
        self.follower: Follower | None = None
        self._rig: CameraRig | None = None
        self._tick = None  # the observation of this tick (the views the follower's guard reads)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        self.cameras = False  # ParkingEnv.reset draws the task; the cameras are this env's rig
        try:
            super().reset(seed=seed, options=options)
        finally:
            self.cameras = True
        scene = self._sim.scene
        if self._rig is not None:
            self._rig.close()
        self._rig = CameraRig(scene, depth=self.follower_config.guard.enabled)
        cfg = self.config
        rules = EndRules(max_time=(self.max_steps - 0.5) * cfg.substeps * cfg.physics_dt, success=True)
        self._rollout = Rollout(self._sim, rules, cfg.substeps, state=self._sim.initial_state(Gear.P),
                                on_physics=[self._track_clearance], renderer=self._rig)
        fcfg, vcfg = self.follower_config, cfg.vehicle
        rng = np.random.default_rng([scene.task.seed, scene.slot.index, scene.task.spawn, 77])
        tracker = Tracker(TrackerState(gear=Gear.P), tracking_profile(fcfg.tracker.profile), vcfg, cfg.physics_dt,
                          rng, fcfg.tracker)
        self.follower = Follower(fcfg, tracker, vcfg, scene.goal.as_array(), self._rig.calibration)
        info = self._rollout.state.info
        return self._observe(info), self._info(info)

    def _observe(self, info) -> dict:
        obs = super()._observe(info)
        if "cameras" in obs:  # (not while ParkingEnv.reset draws the task)
            obs["cameras"] = {n: np.array(im) for n, im in obs["cameras"].items()}  # the rig's views are shared
        return obs

    def _camera_views(self) -> dict:
        self._tick = self._rollout.observe(cameras=True)
        return self._tick.cameras

    def step(self, action):
        if self._sim is None or self.follower is None:
            raise RuntimeError("call reset() before step()")
        if not self._rollout.needs_action():
            raise RuntimeError("the episode has ended: call reset()")
        wp = np.asarray(action["waypoints"], dtype=np.float64).reshape(HORIZON, 3)
        motion = np.where(np.asarray(action["motion"]).reshape(HORIZON) < 0, -1, 1).astype(np.int8)
        valid = np.asarray(action["valid"]).reshape(HORIZON).astype(bool)
        plan = plan_from_prediction(wp, motion, valid)  # timed: the planners' 5 Hz waypoints
        return self._advance(self.follower.follow(self._tick, plan), None)

    def close(self):
        if self._rig is not None:
            self._rig.close()
            self._rig = None
        super().close()
