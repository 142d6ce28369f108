"""``ParkingEnv``: the simulator behind the gymnasium API.

Observation (``Dict``):
  * ``ego`` (7,) float32: speed [m/s], road-wheel steer [rad], accel [m/s^2], yaw rate [rad/s],
    gear (0 P, 1 R, 2 N, 3 D), position error [m], heading error [rad] to the goal;
  * ``target`` (3,) float32: the goal rear-axle pose in ``base_link`` (x, y [m], yaw [rad]);
  * ``pose`` (3,) float32: the ego's rear-axle pose in ``map``;
  * ``clearance`` (1,) float32: distance to the nearest obstacle [m], capped at 50;
  * ``cameras`` (only with ``cameras=True``): ``front/left/right/rear`` RGB (300, 400, 3) uint8.

Action (``Dict``): ``throttle``, ``brake`` in [0, 1], ``steer`` in [-1, 1] (fraction of the 30 deg
limit, + left), ``gear`` in {0 P, 1 R, 2 N, 3 D}. One ``step`` is one control period
(``physics_hz / control_hz`` physics steps with the same controls).

The env runs on the rollout loop (:mod:`parksim.rollout`, a policy with the control period): episodes
end (``terminated``) by its rules on success, collision or leaving the lot -- at the physics step it
happens, which is then the step's last -- and are ``truncated`` after ``max_steps`` (its time limit).
``info`` carries ``success``, ``collided``, ``contact_ids``, ``clearance`` (the smallest over the
step's physics steps), ``out_of_bounds``, ``pos_err``, ``yaw_err``, ``gear_refused`` and the
``task``. Registered with gymnasium as ``ParkSim/Parking-v0`` (see :mod:`parksim`).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import replace
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from parksim.config import LotConfig, SimConfig
from parksim.errors import UserError
from parksim.geometry import pose_to_frame
from parksim.layouts import with_lot
from parksim.lot import build_lot
from parksim.rollout import EndRules, Rollout, RolloutState
from parksim.sim import SimState, Simulator
from parksim.tasks import Task, make_scene
from parksim.vehicle import Controls, Gear
from parksim.visual import check_look_name


class ParkingEnv(gym.Env):
    """Park the ego in a target slot. ``lot``: the layout (a preset name, ``"random:SEED"`` or a
    :class:`parksim.config.LotConfig`; default ``config``'s lot); ``visual``: the look the cameras
    draw (a name of :data:`parksim.visual.LOOKS`; default ``config``'s, ``plain``); ``slots``: slot labels to draw tasks
    from (default the lot's targets); ``reset(options={"slot", "spawn", "task_seed", "reverse_in"})``
    fixes a task (``reverse_in`` defaults to the lot's way: head-in for angled slots)."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(self, config: SimConfig | None = None, slots: Sequence[str] | None = None,
                 max_steps: int = 1200, cameras: bool = False, render_mode: str | None = None,
                 reward_success: float = 10.0, reward_collision: float = -10.0, step_cost: float = 0.01,
                 lot: str | LotConfig | None = None, visual: str | None = None):
        self.config = with_lot(config, lot)
        if visual is not None:
            self.config = replace(self.config, visual=check_look_name(visual))
        self.lot = build_lot(self.config.lot)
        self.slots = tuple(slots) if slots is not None else tuple(s.label for s in self.lot.target_slots)
        if not self.slots:
            raise UserError("ParkingEnv needs at least one slot")
        for s in self.slots:
            self.lot.slot_by_label(s)
        if int(max_steps) != max_steps or max_steps < 1:
            raise UserError(f"ParkingEnv max_steps must be a positive whole number, got {max_steps}")
        self.max_steps = int(max_steps)
        self.cameras = cameras
        self.render_mode = render_mode
        self.rewards = (reward_success, reward_collision, step_cost)
        obs = {
            "ego": spaces.Box(-np.inf, np.inf, (7,), np.float32),
            "target": spaces.Box(-np.inf, np.inf, (3,), np.float32),
            "pose": spaces.Box(-np.inf, np.inf, (3,), np.float32),
            "clearance": spaces.Box(0.0, 50.0, (1,), np.float32),
        }
        if cameras:
            from parksim.render.rig import IMAGE_HEIGHT, IMAGE_WIDTH

            obs["cameras"] = spaces.Dict({n: spaces.Box(0, 255, (IMAGE_HEIGHT, IMAGE_WIDTH, 3), np.uint8)
                                          for n in ("front", "left", "right", "rear")})
        self.observation_space = spaces.Dict(obs)
        self.action_space = spaces.Dict({
            "throttle": spaces.Box(0.0, 1.0, (1,), np.float32),
            "brake": spaces.Box(0.0, 1.0, (1,), np.float32),
            "steer": spaces.Box(-1.0, 1.0, (1,), np.float32),
            "gear": spaces.Discrete(4),
        })
        self._sim: Simulator | None = None
        self._rollout: Rollout | None = None
        self._renderer = None
        self._steps = 0
        self._period_min = (float("inf"), "")  # smallest clearance [m] of this step and its obstacle

    @property
    def _state(self) -> SimState:
        return self._rollout.state.sim

    # -- helpers -----------------------------------------------------------------------------
    def _observe(self, info) -> dict[str, Any]:
        v = self._state.vehicle
        goal = self._sim.scene.goal.as_array()
        obs = {
            "ego": np.array([v.v, v.steer, v.accel, v.yaw_rate, int(v.gear), info.pos_err, info.yaw_err], np.float32),
            "target": pose_to_frame(goal, v.pose).astype(np.float32),
            "pose": v.pose.astype(np.float32),
            "clearance": np.array([min(info.clearance, 50.0)], np.float32),
        }
        if self.cameras:
            views = self._camera_views()
            obs["cameras"] = {n: views[n].rgb for n in ("front", "left", "right", "rear")}
        return obs

    def _camera_views(self) -> dict:
        """The four views at the current tick (name -> a view with ``rgb``, and ``depth`` / ``semantic``)."""
        return self._rollout.observe(cameras=True).cameras

    def _track_clearance(self, before: RolloutState, c: Controls, after: RolloutState) -> None:
        if after.info.clearance < self._period_min[0]:
            self._period_min = (after.info.clearance, after.info.nearest)

    def _info(self, info, gear_refused: bool = False) -> dict[str, Any]:
        t = self._sim.scene.task
        return {"success": info.success, "collided": info.collided, "contact_ids": info.contact_ids,
                "clearance": info.clearance, "out_of_bounds": info.out_of_bounds, "pos_err": info.pos_err,
                "yaw_err": info.yaw_err, "gear_refused": gear_refused,
                "task": {"slot": t.slot, "spawn": t.spawn, "seed": t.seed}}

    # -- gym API -------------------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        options = dict(options or {})
        for _ in range(100):
            slot = str(options.get("slot", self.slots[int(self.np_random.integers(len(self.slots)))]))
            spawn = int(options.get("spawn", self.np_random.integers(self.config.spawn.n_cells)))
            tseed = int(options.get("task_seed", self.np_random.integers(2**31 - 1)))
            scene = make_scene(Task(slot, spawn, tseed, bool(options.get("reverse_in", self.lot.reverse_in))), self.config, self.lot)
            if scene.spawn_issue is None:
                break
            if {"slot", "spawn", "task_seed"} <= options.keys():
                raise UserError(f"task slot {slot} spawn {spawn} seed {tseed}: {scene.spawn_issue}")
        else:
            raise RuntimeError("no valid spawn found in 100 draws")
        self._sim = Simulator(scene)
        self._steps = 0
        if self.cameras:
            if self._renderer is not None:
                self._renderer.close()
            from parksim.render import Renderer

            self._renderer = Renderer(scene)
        cfg = self.config
        period = cfg.substeps
        # truncation after max_steps control periods: the time limit half a period before the next one
        rules = EndRules(max_time=(self.max_steps - 0.5) * period * cfg.physics_dt, success=True)
        self._rollout = Rollout(self._sim, rules, period, state=self._sim.initial_state(Gear.P),
                                on_physics=[self._track_clearance], renderer=self._renderer)
        info = self._rollout.state.info
        return self._observe(info), self._info(info)

    def step(self, action):
        if self._sim is None:
            raise RuntimeError("call reset() before step()")
        if not self._rollout.needs_action():
            raise RuntimeError("the episode has ended: call reset()")
        c = Controls(float(np.clip(np.asarray(action["throttle"]).reshape(-1)[0], 0, 1)),
                     float(np.clip(np.asarray(action["brake"]).reshape(-1)[0], 0, 1)),
                     float(np.clip(np.asarray(action["steer"]).reshape(-1)[0], -1, 1)),
                     Gear(int(action["gear"])))
        return self._advance(c, c.gear)

    def _advance(self, act, gear: Gear | None):
        """One step of the rollout loop with ``act`` (:class:`Controls`, or an actuator asked at every physics
        step); ``gear``: the gear the action asked for (None: no request to refuse). Returns the step's
        ``(obs, reward, terminated, truncated, info)``."""
        self._period_min = (float("inf"), "")
        end = self._rollout.step(act)
        info = self._rollout.state.info
        info = replace(info, clearance=self._period_min[0], nearest=self._period_min[1])
        self._steps += 1
        gear_refused = gear is not None and self._state.vehicle.gear != gear
        terminated = bool(info.success or info.collided or info.out_of_bounds)
        truncated = bool(end is not None and not terminated)
        r_ok, r_col, cost = self.rewards
        reward = -cost + (r_ok if info.success else 0.0) + (r_col if (info.collided or info.out_of_bounds) else 0.0)
        return self._observe(info), float(reward), terminated, truncated, self._info(info, gear_refused)

    def render(self):
        if self.render_mode != "rgb_array" or self._sim is None:
            return None
        import matplotlib.pyplot as plt

        from parksim.viz import draw_ego, draw_scene

        fig, ax = plt.subplots(figsize=(8, 4.5), dpi=80)
        draw_scene(ax, self._sim.scene)
        draw_ego(ax, self._state.vehicle.pose, self._sim.scene, color="#d62728")
        fig.canvas.draw()
        img = np.asarray(fig.canvas.buffer_rgba())[..., :3].copy()
        plt.close(fig)
        return img

    def close(self):
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
