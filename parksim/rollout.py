"""The rollout loop: a policy drives :class:`parksim.sim.Simulator` until one ending rule fires.

Every user of the simulator runs on this one loop: the expert's episodes
(:func:`datagen.driving.episode.run_episode`, a driver acting every physics step), the closed loop
(:func:`model.closed_loop.runner.drive`, a planner at 5 Hz with a tracking controller at the physics
rate) and :class:`parksim.env.ParkingEnv` (one gymnasium step per control period).

**Policy.** A policy acts every ``period`` physics steps (a *tick*). At a tick it is given an
:class:`Observation` -- the :class:`~parksim.sim.SimState` and the :class:`~parksim.sim.StepInfo` of
that moment, and the four camera views when it asks for them (``cameras = True``; rendered through
``renderer.render(pose)``, a :class:`parksim.render.Renderer` by default) -- and answers with an action:

* :class:`~parksim.vehicle.Controls`, held for the ``period`` physics steps;
* an :class:`Actuator`, asked for the controls at every physics step until the next tick (a tracking
  controller following the tick's plan);
* a :class:`PolicyEnd` (the policy ends the episode itself: its planner failed, it parked, it gave up).

**Ending rules** (:class:`EndRules`, one set for every user; outcomes typed as :class:`Ending`).
After every physics step, in this order: ``COLLISION`` (the footprint overlaps an obstacle),
``OUTBOUND`` (the footprint left the lot's walls, or -- with ``outbound_radius`` -- the body centre is
farther than that from the target slot's centre), ``SUCCESS`` (with ``success``: the sim's success
test -- stopped, within the tolerance, no contact). At every tick, before the policy acts: ``SETTLED``
(with ``settle_time``: the car has stood still, ``|v| <`` ``stop_speed``, that long) and ``TIME_LIMIT``
(sim time ``>= max_time``, up to :data:`TIME_TOL` for time summed from physics steps).

**Hooks** see everything without a loop of their own: ``on_tick(state, action)`` after the policy
acted (not for a :class:`PolicyEnd`), ``on_physics(before, controls, after)`` for every physics step
(:class:`RolloutState` before and after it).

**Lockstep.** :class:`Rollout` is a stepwise object: ``needs_action()`` says it waits at a tick,
``observe()`` gives the observation, ``step(action)`` runs the physics up to the next tick or the end.
:func:`run_batch` advances many rollouts together with one batched policy call per round (:func:`run_pool`:
at most so many at a time, refilled from a queue as they end);
:func:`run` is that loop for one rollout and one policy.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from enum import Enum
from typing import Any, Protocol

import numpy as np

from parksim.footprint import body_centre
from parksim.sim import SimState, Simulator, StepInfo
from parksim.vehicle import Controls

TIME_TOL = 1e-9  # s: the time limit holds at max_time - TIME_TOL (time is a sum of physics steps)


class Ending(Enum):
    """How a rollout ended (see the module docstring)."""

    SUCCESS = "success"
    COLLISION = "collision"
    OUTBOUND = "outbound"
    SETTLED = "settled"
    TIME_LIMIT = "time_limit"
    POLICY = "policy"


@dataclass(frozen=True)
class EndRules:
    """The ending rules. ``max_time`` [s] sim time; ``success``: end at the physics step the success
    test passes; ``settle_time`` [s] or None: end at a tick once the car has stood still this long;
    ``outbound_radius`` [m] or None: the body centre's farthest distance from the target slot centre.
    Contact and leaving the lot always end a rollout."""

    max_time: float
    success: bool = True
    settle_time: float | None = None
    outbound_radius: float | None = None

    def __post_init__(self) -> None:
        if not self.max_time > 0:
            raise ValueError(f"max_time must be positive, got {self.max_time}")
        if self.settle_time is not None and not self.settle_time > 0:
            raise ValueError(f"settle_time must be positive, got {self.settle_time}")
        if self.outbound_radius is not None and not self.outbound_radius > 0:
            raise ValueError(f"outbound_radius must be positive, got {self.outbound_radius}")


@dataclass(frozen=True)
class PolicyEnd:
    """A policy's own end of the episode: ``label`` (e.g. ``planner_failure``, ``success``) and why."""

    label: str
    reason: str = ""


@dataclass(frozen=True)
class Observation:
    """What a policy sees at a tick: the state, its step info and (when asked for) the camera views
    (name -> :class:`parksim.render.View`, rendered at the rear-axle pose of ``state``)."""

    state: SimState
    info: StepInfo
    cameras: dict | None = None


class Actuator(Protocol):
    """Controls at every physics step until the next tick (e.g. a tracking controller)."""

    def controls(self, state: SimState) -> Controls: ...


Action = Controls | Actuator | PolicyEnd


class Policy(Protocol):
    """Acts every ``period`` physics steps on the :class:`Observation` it asks for (``cameras``)."""

    period: int
    cameras: bool

    def act(self, obs: Observation) -> Action: ...


@dataclass(frozen=True)
class RolloutState:
    """The loop's state: the world, what the last step saw, how long the car has stood still [s],
    the ticks so far and the controls of the last physics step (None before the first)."""

    sim: SimState
    info: StepInfo
    still: float = 0.0
    ticks: int = 0
    last_controls: Controls | None = None


@dataclass(frozen=True)
class RolloutResult:
    """How and where a rollout ended. ``label``: the :class:`PolicyEnd` label (``POLICY`` only);
    ``state``: the final :class:`RolloutState` (the world at the end and what its last step saw)."""

    ending: Ending
    reason: str
    state: RolloutState
    label: str | None = None

    @property
    def sim(self) -> SimState:
        return self.state.sim

    @property
    def info(self) -> StepInfo:
        return self.state.info

    @property
    def t(self) -> float:
        return self.state.sim.t


PhysicsHook = Callable[[RolloutState, Controls, RolloutState], None]
TickHook = Callable[[RolloutState, Any], None]


class Rollout:
    """One episode on the loop, advanced tick by tick (see the module docstring). ``period``: physics
    steps per tick; ``state``: the start (default: the task's start at rest in P); ``renderer``: an
    object with ``render(pose) -> views`` for camera observations (default: a
    :class:`parksim.render.Renderer` made on first use and closed by :meth:`close`)."""

    def __init__(self, sim: Simulator, rules: EndRules, period: int = 1, *, state: SimState | None = None,
                 on_physics: Sequence[PhysicsHook] = (), on_tick: Sequence[TickHook] = (), renderer=None):
        if int(period) != period or period < 1:
            raise ValueError(f"period must be a positive whole number of physics steps, got {period}")
        self.sim, self.rules, self.period = sim, rules, int(period)
        self.on_physics, self.on_tick = tuple(on_physics), tuple(on_tick)
        self._renderer, self._own_renderer = renderer, False
        st = state if state is not None else sim.initial_state()
        self._state = RolloutState(st, sim.observe(st))
        self._result: RolloutResult | None = None
        self._tick_rules()

    # ------------------------------------------------------------------ state
    @property
    def state(self) -> RolloutState:
        return self._state

    @property
    def result(self) -> RolloutResult | None:
        """The end (None while running)."""
        return self._result

    def needs_action(self) -> bool:
        """True while the rollout waits at a tick for the policy's action."""
        return self._result is None

    def observe(self, cameras: bool = False) -> Observation:
        """The observation of the current tick; ``cameras`` renders the four views."""
        st = self._state
        views = None
        if cameras:
            if self._renderer is None:
                from parksim.render import Renderer

                self._renderer, self._own_renderer = Renderer(self.sim.scene), True
            views = self._renderer.render(st.sim.vehicle.pose)
        return Observation(st.sim, st.info, views)

    def close(self) -> None:
        if self._own_renderer and self._renderer is not None:
            self._renderer.close()
            self._renderer, self._own_renderer = None, False

    # ------------------------------------------------------------------ advancing
    def step(self, action: Action) -> RolloutResult | None:
        """Apply the action of this tick: physics steps up to the next tick or the end. Returns the
        result once the rollout has ended, else None."""
        if self._result is not None:
            raise RuntimeError("the rollout has ended")
        if isinstance(action, PolicyEnd):
            return self._end(Ending.POLICY, action.reason, action.label)
        s = self._state
        s = RolloutState(s.sim, s.info, s.still, s.ticks + 1, s.last_controls)
        self._state = s
        for hook in self.on_tick:
            hook(s, action)
        cfg = self.sim.cfg
        dt, stop_speed = cfg.physics_dt, cfg.stop_speed
        held = action if isinstance(action, Controls) else None
        for _ in range(self.period):
            c = held if held is not None else action.controls(s.sim)
            st, info = self.sim.step_physics(s.sim, c)
            new = RolloutState(st, info, s.still + dt if abs(st.vehicle.v) < stop_speed else 0.0, s.ticks, c)
            for hook in self.on_physics:
                hook(s, c, new)
            self._state = s = new
            if self._physics_rules():
                return self._result
        self._tick_rules()
        return self._result

    def _end(self, ending: Ending, reason: str, label: str | None = None) -> RolloutResult:
        self._result = RolloutResult(ending, reason, self._state, label)
        return self._result

    def _physics_rules(self) -> bool:
        s, r = self._state, self.rules
        info, t = s.info, s.sim.t
        if info.collided:
            self._end(Ending.COLLISION, f"contact with {', '.join(info.contact_ids)} at t={t:.2f} s")
        elif info.out_of_bounds:
            self._end(Ending.OUTBOUND, f"left the lot at t={t:.2f} s")
        elif r.outbound_radius is not None and self._centre_distance() > r.outbound_radius:
            self._end(Ending.OUTBOUND, f"left the {r.outbound_radius:g} m area at t={t:.2f} s")
        elif r.success and info.success:
            self._end(Ending.SUCCESS, "")
        return self._result is not None

    def _centre_distance(self) -> float:
        """Body centre to the target slot's centre [m]."""
        v, slot = self._state.sim.vehicle, self.sim.scene.slot
        cx, cy = body_centre(v.x, v.y, v.yaw, self.sim.cfg.vehicle.center_offset)
        return float(np.hypot(cx - slot.x, cy - slot.y))

    def _tick_rules(self) -> None:
        s, r = self._state, self.rules
        if r.settle_time is not None and s.still >= r.settle_time:
            self._end(Ending.SETTLED, f"stood still {s.still:.1f} s")
        elif s.sim.t >= r.max_time - TIME_TOL:
            self._end(Ending.TIME_LIMIT, f"time limit {r.max_time:g} s")


def run_batch(rollouts: Sequence[Rollout], act: Callable[[list[Observation]], Sequence[Action]],
              cameras: bool = False) -> list[RolloutResult]:
    """Advance ``rollouts`` in lockstep: each round, one call ``act(observations)`` for every rollout
    still waiting at a tick (in order) gives their actions. Returns the results in order."""
    while True:
        live = [ro for ro in rollouts if ro.needs_action()]
        if not live:
            break
        actions = act([ro.observe(cameras) for ro in live])
        if len(actions) != len(live):
            raise ValueError(f"the batched policy gave {len(actions)} actions for {len(live)} observations")
        for ro, a in zip(live, actions):
            ro.step(a)
    return [ro.result for ro in rollouts]


def run_pool(rollouts: Iterable[tuple[Any, Rollout]], act: Callable[[list, list[Observation]], Sequence[Action]],
             size: int, on_end: Callable[[Any, RolloutResult], None], cameras: bool = False) -> None:
    """:func:`run_batch` with at most ``size`` rollouts live at a time, refilled as they end: ``rollouts``
    yields ``(key, rollout)`` pairs and is read only when there is room (a rollout is set up when it
    starts). Each round, one call ``act(keys, observations)`` for the live rollouts (in the order they
    started) gives their actions; a rollout that ends goes to ``on_end(key, result)`` and the next one takes
    its place in the following round. A rollout's course never depends on the ones beside it (as in
    :func:`run_batch`, the rounds only group the policy calls)."""
    if size < 1:
        raise ValueError(f"size must be >= 1, got {size}")
    source = iter(rollouts)
    live: list[tuple[Any, Rollout]] = []
    while True:
        while len(live) < size:
            nxt = next(source, None)
            if nxt is None:
                break
            if nxt[1].needs_action():
                live.append(nxt)
            else:  # ended before its first tick
                on_end(nxt[0], nxt[1].result)
        if not live:
            return
        actions = act([k for k, _ in live], [ro.observe(cameras) for _, ro in live])
        if len(actions) != len(live):
            raise ValueError(f"the batched policy gave {len(actions)} actions for {len(live)} observations")
        still = []
        for (k, ro), a in zip(live, actions):
            res = ro.step(a)
            if res is None:
                still.append((k, ro))
            else:
                on_end(k, res)
        live = still


def run(rollout: Rollout, policy: Policy) -> RolloutResult:
    """Drive one rollout with ``policy`` to its end (the rollout's period is the policy's)."""
    if rollout.period != policy.period:
        raise ValueError(f"the policy acts every {policy.period} physics steps, the rollout every {rollout.period}")
    (res,) = run_batch([rollout], lambda obs: [policy.act(obs[0])], bool(getattr(policy, "cameras", False)))
    return res
