"""The oracle planner: the expert's own future from the current state, in the model's output format.

``parksim closed-loop --checkpoint oracle`` drives a perfect planner through exactly the path a learned
planner takes: at each policy tick it produces the arrays of a :class:`model.predict.Prediction`
(30 waypoints x, y, yaw in ``base_link`` at the recording rate, motion states, valid mask), and the
loop turns them into a path with :func:`model.closed_loop.control.plan_from_prediction` and follows it
with the same tracking controller. It renders no cameras.

How the future is made -- by the code the dataset labels come from:

1. :func:`expert_episode_from` drives the expert (the datagen driver and its planner,
   :func:`datagen.driving.episode.run_episode`, with the loop's tracking profile: no human noise) from
   a rear-axle pose, at rest, in a scratch simulation of the task's scene;
2. :func:`future_from_episode` samples that episode's future from a physics step on at the recording
   rate and labels it as the dataset's target builder does (:mod:`datagen.dataset.recording`'s valid
   slice and motion labels, :func:`model.data.samples.future_targets`), expressed in ``base_link`` of
   a given pose. DAgger can label any visited state with these two functions (:func:`expert_targets`).

:class:`OraclePolicy` re-uses one such episode while the car stays on it: each tick it finds the car on
the episode (nearest point, progress never going back) and hands out the future from there in the
car's frame; it drives a new episode from the car (at most ``max_replans`` times) when the car is more
than ``replan_pos_dev`` / ``replan_yaw_dev`` off the episode, or stands at its end outside the success
tolerance. Everything is a function of the task and its seed.

Perturbations (:class:`OracleSpec`, the ``--checkpoint`` text ``oracle:key=value,...``):
``offset=D`` shifts every waypoint D metres sideways (+ left) in ``base_link``; ``noise=S`` adds
independent N(0, S^2) metres to x and y of every waypoint (yaw untouched), redrawn each tick from a
generator seeded by the task; ``horizon=K`` keeps only the first K waypoints, as a planner that
predicts K waypoints (still moving at the K-th, its plan is open there, not a stop); ``memoryless=1``
drives a new expert episode from the car's state at every tick (at rest, or in its motion:
:func:`label_motion`) and hands out its future from the start -- exactly the label DAgger gives that
state, so the policy a planner that imitated DAgger's labels perfectly would be (it keeps nothing from
one tick to the next, as a planner does; the default oracle keeps its episode while the car stays on it).
"""

from __future__ import annotations

import dataclasses
import math
import re
from dataclasses import dataclass

import numpy as np

from datagen.dataset import recording as R
from datagen.driving.drivers import DriverProfile
from datagen.driving.episode import EpisodeConfig, EpisodeResult, run_episode
from model.closed_loop.control import LocalPlan, plan_from_prediction
from model.closed_loop.expert import ExpertPlanningFailed
from model.data.samples import FutureTargets, future_targets
from parksim.errors import UserError
from parksim.geometry import pose_to_frame, wrap_angle_f
from parksim.rollout import Observation
from parksim.tasks import Pose, Scene, success_errors, success_from_errors
from parksim.vehicle import MOTION_THRESHOLD, Gear, VehicleState

ORACLE = "oracle"
HORIZON = 30  # waypoints of the model's output (the training targets)
RECORD_HZ = 5.0


# ---------------------------------------------------------------------------------------------- the spec
@dataclass(frozen=True)
class OracleSpec:
    """Perturbations of the oracle: ``offset`` [m, + left in base_link] on every waypoint, ``noise`` [m]
    standard deviation of independent normal noise on x and y per waypoint and tick, ``horizon``: the
    number of leading waypoints marked valid (1 .. 30), ``memoryless``: a new expert episode from the
    car's state at every tick (DAgger's label of that state) instead of one kept while the car is on it."""

    offset: float = 0.0
    noise: float = 0.0
    horizon: int = HORIZON
    memoryless: bool = False

    def __post_init__(self) -> None:
        if not math.isfinite(self.offset):
            raise UserError(f"oracle offset must be a finite number of metres, got {self.offset}")
        if not (math.isfinite(self.noise) and self.noise >= 0):
            raise UserError(f"oracle noise must be a non-negative number of metres, got {self.noise}")
        if not 1 <= self.horizon <= HORIZON:
            raise UserError(f"oracle horizon must be 1 to {HORIZON} waypoints, got {self.horizon}")

    @classmethod
    def parse(cls, text: str) -> OracleSpec:
        """``oracle`` or ``oracle:offset=0.15,noise=0.1,horizon=10,memoryless=1`` -> the spec (UserError
        otherwise)."""
        text = str(text).strip()
        head, sep, opts = text.partition(":")
        if head != ORACLE:
            raise UserError(f"{text!r} is not an oracle spec (oracle or oracle:offset=D,noise=S,horizon=K,memoryless=1)")
        if not sep:
            return cls()
        kw: dict = {}
        for part in opts.split(","):
            m = re.fullmatch(r"\s*(\w+)\s*=\s*(\S+)\s*", part)
            if not m:
                raise UserError(f"oracle option {part.strip()!r}: write key=value (offset, noise, horizon, memoryless)")
            key, val = m.group(1), m.group(2)
            if key not in ("offset", "noise", "horizon", "memoryless"):
                raise UserError(f"unknown oracle option {key!r}: use offset, noise, horizon or memoryless")
            if key in kw:
                raise UserError(f"oracle option {key!r} given twice")
            if key == "memoryless":
                if val not in ("0", "1"):
                    raise UserError(f"oracle option memoryless={val!r}: write memoryless=1 (or 0)")
                kw[key] = val == "1"
                continue
            try:
                kw[key] = int(val) if key == "horizon" else float(val)
            except ValueError:
                what = "a whole number of waypoints" if key == "horizon" else "a number of metres"
                raise UserError(f"oracle option {key}={val!r}: not {what}") from None
        return cls(**kw)

    @property
    def name(self) -> str:
        parts = [f"offset={self.offset:g}"] if self.offset else []
        parts += [f"noise={self.noise:g}"] if self.noise else []
        parts += [f"horizon={self.horizon}"] if self.horizon != HORIZON else []
        parts += ["memoryless=1"] if self.memoryless else []
        return ORACLE + (":" + ",".join(parts) if parts else "")


def is_oracle(checkpoint: str) -> bool:
    """True for ``oracle`` and ``oracle:...`` checkpoint texts."""
    return str(checkpoint) == ORACLE or str(checkpoint).startswith(ORACLE + ":")


# ---------------------------------------------------------------------------------------------- labels
def label_motion(vs) -> tuple | None:
    """The motion a label starts in: ``(v, steer, gear)`` of a car that moves (``|v|`` above the motion
    threshold), None at rest (the expert then starts at rest in P, as every dataset episode does). A label
    from rest for a moving car begins with the expert's standing start -- its first waypoint ~1 cm ahead
    at any speed, against ``v * 0.2 s`` in the dataset -- and teaches the planner to slow down and stand."""
    return (float(vs.v), float(vs.steer), int(vs.gear)) if abs(vs.v) > MOTION_THRESHOLD else None


def expert_episode_from(scene: Scene, pose, profile: DriverProfile, seed: int,
                        ep: EpisodeConfig | None = None, motion: tuple | None = None) -> EpisodeResult:
    """The expert (datagen driver + planner, :func:`datagen.driving.episode.run_episode`) driving
    ``scene`` from rear-axle ``pose`` (3,) in ``map``, in a scratch simulation: at rest in P, or with
    ``motion = (v [m/s, signed], steer [rad], gear)`` in that motion (the car's own state: the expert drives
    on from its speed where its plan goes the way the car moves, else brakes and shifts first)."""
    x, y, yaw = (float(v) for v in pose)
    start = None
    if motion is not None:
        v, steer, gear = motion
        start = VehicleState(x, y, yaw, v=float(v), steer=float(steer), gear=Gear(int(gear)))
    return run_episode(dataclasses.replace(scene, start=Pose(x, y, yaw)), profile, int(seed), ep=ep, start=start)


def future_from_episode(res: EpisodeResult, step: int, pose, horizon: int = HORIZON,
                        record_hz: float = RECORD_HZ) -> FutureTargets:
    """The training target of the state at physics ``step`` of ``res``: the episode's poses at
    ``step + k, step + 2k, ...`` (``k = physics_hz / record_hz``) in ``base_link`` of ``pose`` (3,)
    (map; the car's own pose, which may differ a little from the episode's), their motion labels and the
    valid mask, made by the dataset's functions (:func:`datagen.dataset.recording.slice_stats`,
    :func:`~datagen.dataset.recording.frame_labels`, :func:`model.data.samples.future_targets`). The
    valid slice ends where the dataset's does (the final standstill); a state before the slice starts
    (standing at the very start) counts as inside it. From the slice's end on nothing is valid."""
    physics_hz = 1.0 / res.dt
    v = res.state[:, 3]
    thr_in = np.concatenate([[0.0], res.controls[:-1, 0]])  # as datagen.generation.job: the pedal into sample i
    all_steps = R.frame_steps(len(res.t), physics_hz, record_hz)
    stats = R.slice_stats(res.t, res.state[:, :2], v, thr_in, res.gear, all_steps)
    step = int(step)
    steps = step + R.frame_steps(len(res.t) - step, physics_hz, record_hz)
    lab = R.frame_labels(v, res.gear, steps, stats)
    poses = np.array(res.state[steps, :3], dtype=np.float64)
    poses[0] = np.asarray(pose, dtype=np.float64)
    valid = steps <= stats.end
    if step >= stats.end or len(steps) < 2:  # nothing left to drive
        end = pose_to_frame(res.state[-1, :3], np.asarray(pose, dtype=np.float64)).astype(np.float32)
        return FutureTargets(np.repeat(end[None], horizon, 0), np.zeros(horizon, np.int8), np.zeros(horizon, bool))
    return future_targets(poses, lab.motion, valid, 0, horizon)


def expert_targets(scene: Scene, pose, profile: DriverProfile, seed: int, horizon: int = HORIZON,
                   ep: EpisodeConfig | None = None, motion: tuple | None = None) -> FutureTargets:
    """The expert's future from rear-axle ``pose`` (map), at rest or in ``motion`` ((v, steer, gear), see
    :func:`expert_episode_from`), as a training target (DAgger's label)."""
    return future_from_episode(expert_episode_from(scene, pose, profile, seed, ep, motion), 0, pose, horizon)


def driving_motion(motion: np.ndarray, valid: np.ndarray, current: int = 0) -> np.ndarray:
    """Training motion labels (+1, -1, 0 stationary) -> the model's output (+1 / -1): a stationary
    waypoint keeps the direction of the motion before it (the previous moving valid waypoint, or
    ``current``, the state's own label, for the leading ones: the car stops at the end of the run it is
    on), and where there is none the next moving one's (the gear it waits in); all stationary and no
    ``current`` -> +1. (Q,) int8."""
    m = np.where(np.asarray(valid, dtype=bool), np.asarray(motion), 0).astype(np.int8)
    seq = np.concatenate([[int(np.sign(current))], m]).astype(np.int8)
    moving = np.flatnonzero(seq != 0)
    if len(moving) == 0:
        return np.ones(len(m), np.int8)
    idx = np.arange(len(seq))
    prev = np.maximum.accumulate(np.where(seq != 0, idx, -1))
    nxt = moving[np.minimum(np.searchsorted(moving, idx), len(moving) - 1)]
    return seq[np.where(prev >= 0, prev, nxt)][1:].astype(np.int8)


def perturbed(fut: FutureTargets, spec: OracleSpec, rng: np.random.Generator, current: int = 0
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A target in the model's output format with ``spec``'s perturbations: ``(waypoints (Q, 3) float64,
    motion (Q,) int8 +1/-1 (:func:`driving_motion` with ``current``), valid (Q,) bool)``. The noise is
    drawn for every waypoint, valid or not."""
    wp = np.array(fut.waypoints, dtype=np.float64)
    q = len(wp)
    if spec.offset:
        wp[:, 1] += spec.offset
    noise = rng.normal(0.0, 1.0, size=(q, 2))
    if spec.noise:
        wp[:, :2] += spec.noise * noise
    valid = np.asarray(fut.valid, dtype=bool) & (np.arange(q) < spec.horizon)
    return wp, driving_motion(fut.motion, valid, current), valid


# ---------------------------------------------------------------------------------------------- policy
class OraclePolicy:
    """See the module docstring. ``profile``: the expert's driver profile (the loop's tracking profile);
    ``seed``: the task's seed (episodes and noise); ``start``: the rear-axle pose (map) of the first
    episode, the car at rest there (default: the task's spawn); ``moving_replans``: a new episode for a
    moving car starts in its motion (:func:`label_motion`; off: at rest, as the oracle always has).
    :meth:`advance` and :meth:`future` are the same episode as a labeller (DAgger's committed labels)."""

    def __init__(self, scene: Scene, spec: OracleSpec, profile: DriverProfile, seed: int,
                 replan_pos_dev: float = 0.25, replan_yaw_dev: float = math.radians(5.0), max_replans: int = 40,
                 window_s: float = 3.0, start=None, moving_replans: bool = False):
        self.scene, self.spec, self.profile, self.seed = scene, spec, profile, int(seed)
        self.moving_replans = bool(moving_replans)
        self.name = spec.name
        self.replan_pos_dev, self.replan_yaw_dev, self.max_replans = replan_pos_dev, replan_yaw_dev, max_replans
        self.window = int(round(window_s / scene.config.physics_dt))
        self.rng = np.random.default_rng([self.seed, scene.slot.index, scene.task.spawn, 12])
        self.replans = 0
        self.episodes = 0
        self._rollout(scene.start.as_array() if start is None else np.asarray(start, dtype=np.float64))

    def _rollout(self, pose, motion: tuple | None = None) -> None:
        res = expert_episode_from(self.scene, pose, self.profile, self.seed, motion=motion)
        self.episodes += 1
        if res.outcome == "planner_failure":
            raise ExpertPlanningFailed(f"oracle episode {self.episodes}: {res.reason}")
        self.res, self.i = res, 0
        thr_in = np.concatenate([[0.0], res.controls[:-1, 0]])
        self.end = R.valid_slice(res.state[:, 3], thr_in, res.gear)[1]

    def _match(self, pose, speed: float) -> tuple[int, float, float]:
        """The car's step on the episode: the first step (from the last match on, within the window; for a
        moving car one where the episode stands or moves the same way) within 3 cm of the nearest one;
        ``(step, distance [m], heading difference [rad])``."""
        st = self.res.state
        hi = min(len(st), self.i + self.window + 1)
        d = np.hypot(st[self.i:hi, 0] - pose[0], st[self.i:hi, 1] - pose[1])
        if abs(speed) > 0.02:
            same = st[self.i:hi, 3] * math.copysign(1.0, speed) > -0.02
            if same.any():
                d = np.where(same, d, np.inf)
        j = self.i + int(np.flatnonzero(d <= d.min() + 0.03)[0])
        dyaw = abs(wrap_angle_f(float(pose[2] - st[j, 2])))
        return j, float(d[j - self.i]), float(dyaw)

    def advance(self, vs: VehicleState) -> None:
        """Bring the episode up to the car in state ``vs``: find the car on it, or drive a new one from the car
        (at most ``max_replans`` times) when it is off the episode or stands at its end outside the success
        tolerance (a ``memoryless`` spec: a new one at every call). A new episode starts at rest, or in the
        car's motion with ``moving_replans`` (:func:`label_motion`)."""
        pose, speed = np.asarray(vs.pose, dtype=np.float64), float(vs.v)
        motion = label_motion(vs) if self.moving_replans else None
        if self.spec.memoryless:  # DAgger's label of this state, nothing kept from the last call
            self._rollout(pose, label_motion(vs))
            return
        j, dev, dyaw = self._match(pose, speed)
        stand_off_goal = False
        if j >= self.end and abs(speed) < 0.02:
            pe, ye = success_errors(pose, self.scene.goal)
            stand_off_goal = not success_from_errors(pe, ye, 0.0, self.scene.config)
        if (dev > self.replan_pos_dev or dyaw > self.replan_yaw_dev or stand_off_goal) \
                and self.replans < self.max_replans:
            self.replans += 1
            self._rollout(pose, motion)
            j = 0
        self.i = j

    def plan(self, obs: Observation) -> LocalPlan:
        """The loop's policy call (:class:`parksim.rollout.Observation`: the state alone, no cameras): the
        future from the car's rear-axle pose (map) through ``plan_from_prediction``."""
        vs = obs.state.vehicle
        self.advance(vs)
        wp, motion, valid = self.predict(np.asarray(vs.pose, dtype=np.float64))
        k = self.spec.horizon  # a planner with a K-waypoint horizon: its plan is open at K when still moving
        return plan_from_prediction(wp[:k], motion[:k], valid[:k])

    def future(self, pose) -> FutureTargets:
        """The episode's future at the current match in ``base_link`` of the car at ``pose`` (map), as a
        training target (:func:`future_from_episode`; the committed label of DAgger's ``--committed-labels``)."""
        return future_from_episode(self.res, self.i, pose, HORIZON)

    def predict(self, pose) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The prediction arrays at the current match for the car at ``pose`` (map): see :func:`perturbed`."""
        current = int(R.motion_labels(self.res.state[self.i:self.i + 1, 3])[0])
        return perturbed(future_from_episode(self.res, self.i, pose, HORIZON), self.spec, self.rng, current)
