"""DAgger's data collection: the current planner drives a training task, the expert labels every state.

:func:`collect_episode` runs one task on the one rollout loop (:mod:`parksim.rollout`) exactly as the
closed loop does (:func:`model.closed_loop.runner.drive`: the four cameras at 5 Hz, the planner, the
tracker at 50 Hz, the same ending rules), with :class:`MixedPolicy` as the planner. At every policy tick
it

1. renders the cameras and asks the planner for its prediction (kept for the on-policy ``l2_1s_m``);
2. labels the state with the expert's own future from there (every ``label_stride``-th tick -- the planner's
   ``frame_stride``: the loader makes samples of those ticks only -- and every tick the expert acts on),
   :func:`model.closed_loop.oracle.expert_targets` -- the datagen expert driving from the car's
   rear-axle pose at rest, recorded and labelled by the dataset's functions: the dataset's target
   format, made by the code the dataset labels come from;
3. mixes **per tick**: with probability ``beta`` (one uniform draw per tick from a generator seeded by
   the run's seed, the round and the task) the expert's future is the plan, else the planner's. A tick
   whose expert label has no valid waypoint (the expert cannot plan from there, or stands in the goal)
   is always the planner's.

:func:`write_on_policy_episode` then writes the recorded ticks as an MCAP episode of the dataset's
schema (:mod:`datagen.dataset.writer`: the cameras re-rendered at the recorded poses, as
``datagen.generation.job`` does, depth, BEV, ego state, the episode's own motion labels and valid slice
from its physics-rate trace), plus the per-frame ``/label/expert_future`` topic and the metadata
``source = on_policy``, ``dagger_round``, ``dagger_beta`` and ``label_seed`` (schema 2.1). Everything is a
function of the task, the seeds and the checkpoint: no wall clock enters the file.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from datagen.dataset import recording as R
from datagen.dataset import schema as S
from datagen.driving.drivers import DriverProfile
from model.closed_loop.control import LocalPlan, plan_from_prediction, tracking_profile
from model.closed_loop.drive import drive_setup, end_outcome
from model.closed_loop.expert import ExpertPlanningFailed
from model.closed_loop.oracle import HORIZON, OraclePolicy, OracleSpec, driving_motion, expert_targets, label_motion
from model.closed_loop.runner import ClosedLoopConfig
from model.data.samples import FutureTargets
from parksim.errors import InvalidSpawn
from parksim.rollout import Ending, Observation, run
from parksim.tasks import Scene

NEAR_1S = 5  # waypoints of the first second at 5 Hz (l2_1s_m, as model.evaluation.metrics)


@dataclass
class Tick:
    """One recorded policy tick: sim time ``t`` [s], the vehicle state (x, y, yaw, v, steer, accel,
    yaw_rate) in map, ``gear``, ``clearance`` [m], the expert ``label`` (:class:`FutureTargets`), the
    planner's predicted waypoints ``pred`` (Q, 3) in base_link, whether the expert acted, the
    controls of the first physics step after the tick (throttle, brake, steer command, gear) and the
    prediction's valid mask ``pred_valid`` (Q,)."""

    t: float
    state: tuple
    gear: int
    clearance: float
    label: FutureTargets
    pred: np.ndarray
    expert_acted: bool
    controls: tuple | None = None
    pred_valid: np.ndarray | None = None


@dataclass
class Recording:
    """A driven task: its ticks, the physics-rate trace (``t``, ``xy`` (M, 2), ``v``, throttle into each
    sample, ``gear``) and how it ended (``outcome``, final ``pos_err_m`` [m], ``yaw_err_deg`` [deg])."""

    ticks: list = field(default_factory=list)
    t: list = field(default_factory=list)
    xy: list = field(default_factory=list)
    v: list = field(default_factory=list)
    throttle: list = field(default_factory=list)
    gear: list = field(default_factory=list)
    outcome: str = ""
    reason: str = ""
    pos_err_m: float = math.nan
    yaw_err_deg: float = math.nan

    def on_physics(self, before, c, after) -> None:
        vs = after.sim.vehicle
        self.t.append(after.sim.t)
        self.xy.append((vs.x, vs.y))
        self.v.append(vs.v)
        self.throttle.append(c.throttle)
        self.gear.append(int(vs.gear))
        if self.ticks and self.ticks[-1].controls is None:
            self.ticks[-1].controls = (c.throttle, c.brake, c.steer, int(c.gear))

    def l2_1s(self) -> np.ndarray:
        """(K,) on-policy L2 [m] over the first second of each labelled tick's prediction against the expert
        label (its valid waypoints among the first 5); ticks without a valid label are left out."""
        out = []
        for tk in self.ticks:
            ok = tk.label.valid[:NEAR_1S]
            if ok.any():
                d = np.hypot(*(tk.pred[:NEAR_1S, :2] - tk.label.waypoints[:NEAR_1S, :2]).T)
                out.append(float(d[ok].mean()))
        return np.asarray(out)


    def false_stands(self) -> tuple[int, int]:
        """On-policy ``(moving, stands)`` counts over the labelled ticks (:func:`model.evaluation.metrics.
        false_stands`: the expert label moves 0.5 m or more, the prediction -- its waypoints past its end held
        at its last one -- stays within 0.1 m of the car): the closed loop's standing failure, which the
        dataset's expert states hardly show."""
        from model.evaluation.metrics import false_stands

        rows = [tk for tk in self.ticks if tk.label.valid.any()]
        if not rows:
            return 0, 0
        pred = np.stack([_held(tk.pred[:, :2], tk.pred_valid) for tk in rows])
        label = np.stack([tk.label.waypoints[:, :2] for tk in rows]).astype(np.float64)
        moving, stands = false_stands(pred, label, np.stack([tk.label.valid for tk in rows]))
        return int(moving.sum()), int(stands.sum())


def _held(xy: np.ndarray, valid: np.ndarray | None) -> np.ndarray:
    """(Q, 2) predicted waypoints with those past the prediction's end held at its last valid one (at the car,
    the origin, when none is valid)."""
    if valid is None:
        return xy
    n = int(np.asarray(valid, bool).sum())
    if n == 0:
        return np.zeros_like(xy)
    out = xy.copy()
    out[n:] = xy[n - 1]
    return out


def no_label() -> FutureTargets:
    """A label with no valid waypoint: the frame makes no sample."""
    return FutureTargets(np.zeros((HORIZON, 3), np.float32), np.zeros(HORIZON, np.int8), np.zeros(HORIZON, bool))


def safe_expert_targets(scene: Scene, pose, profile: DriverProfile, seed: int, motion: tuple | None = None
                        ) -> FutureTargets:
    """:func:`expert_targets` (from rest, or in ``motion``: :func:`label_motion`), with a state the expert
    cannot start from (a footprint in contact, no plan) labelled as nothing valid: such a state makes no
    sample. A wrapper here, so the oracle module stays as it is."""
    try:
        return expert_targets(scene, pose, profile, seed, motion=motion)
    except (InvalidSpawn, ExpertPlanningFailed):
        return no_label()


class MixedPolicy:
    """The planner with the expert in the loop (see the module docstring); a closed-loop planner
    (``plan(obs) -> LocalPlan``, ``cameras = True``, ``render(pose)``) for :class:`PlannerDriver`.
    ``rng``: the mixing draws; ``label_seed``: the expert's driver seed for every label; ``moving_labels``: :func:`label_motion`
    starts a moving car's label in its motion; ``label_stride``:
    label tick k when k % label_stride == 0 or the expert acts there (the others get an empty label);
    ``committed_labels``: label with one expert episode kept while the car stays on it (a new one, in the
    car's motion, once it is 0.25 m / 5 deg off it or stands at its end off the goal: the default
    oracle's rule, :meth:`model.closed_loop.oracle.OraclePolicy.advance`) instead of a new one from every
    state -- the memoryless expert (``oracle:memoryless=1``) rocks in front of the slot as the planners do."""

    cameras = True

    def __init__(self, planner, scene: Scene, beta: float, rng: np.random.Generator, label_seed: int,
                 profile: DriverProfile, rec: Recording, label_stride: int = 1, moving_labels: bool = True,
                 committed_labels: bool = False):
        from model.closed_loop.runner import ModelPolicy

        self.model = ModelPolicy(planner, scene)
        self.scene, self.beta, self.rng, self.label_seed, self.profile, self.rec = \
            scene, float(beta), rng, int(label_seed), profile, rec
        self.label_stride = max(1, int(label_stride))
        self.moving_labels = bool(moving_labels)
        self.committed_labels = bool(committed_labels)
        self._labeler: OraclePolicy | None = None
        self.name = f"dagger[{planner.name}]"
        self.render_s = self.model.render_s
        self.calibration = self.model.calibration  # the cameras' (the follower's guard senses with them)

    def render(self, pose) -> dict:
        return self.model.render(pose)

    def committed_label(self, vs) -> FutureTargets:
        """The committed label of the car in state ``vs`` (see the class docstring); a state the expert
        cannot start from or plan from gets no label (the episode kept is tried again next tick)."""
        pose = np.asarray(vs.pose, dtype=np.float64)
        try:
            if self._labeler is None:
                self._labeler = OraclePolicy(self.scene, OracleSpec(), self.profile, self.label_seed,
                                             max_replans=10**6, start=pose, moving_replans=self.moving_labels)
            else:
                self._labeler.advance(vs)
        except (InvalidSpawn, ExpertPlanningFailed):
            return no_label()
        return self._labeler.future(pose)

    def plan(self, obs: Observation) -> LocalPlan:
        vs = obs.state.vehicle
        pose = np.asarray(vs.pose, dtype=np.float64)
        if self.committed_labels:  # the kept episode follows the car at every tick, labelled or not
            committed = self.committed_label(vs)
        # the closed loop's own frame (images, target, calibration, and the ego speed and gear that a planner
        # trained with DataConfig.ego_inputs takes)
        pred = self.model.predict(self.model.frame(obs))  # a standing car's repeated frame: the last prediction
        u = self.rng.random()  # drawn every tick, so the draws do not depend on the labels
        if u < self.beta or len(self.rec.ticks) % self.label_stride == 0:
            label = committed if self.committed_labels else safe_expert_targets(
                self.scene, pose, self.profile, self.label_seed, label_motion(vs) if self.moving_labels else None)
        else:  # a tick that makes no sample and where the planner acts: no expert solve
            label = no_label()
        expert = bool(u < self.beta and label.valid[0])
        self.rec.ticks.append(Tick(float(obs.state.t), tuple(float(a) for a in (vs.x, vs.y, vs.yaw, vs.v, vs.steer,
                                   vs.accel, vs.yaw_rate)), int(vs.gear), float(obs.info.clearance), label,
                                   np.asarray(pred.waypoints, np.float64), expert,
                                   pred_valid=np.asarray(pred.valid, bool)))
        if expert:
            current = int(R.motion_labels(np.array([vs.v]))[0])
            valid = np.asarray(label.valid, bool)
            return plan_from_prediction(np.asarray(label.waypoints, np.float64),
                                        driving_motion(label.motion, valid, current), valid)
        return plan_from_prediction(pred.waypoints, pred.motion, pred.valid)

    def close(self) -> None:
        self.model.close()


def collect_episode(scene: Scene, planner, cfg: ClosedLoopConfig, beta: float, mix_seed, label_seed: int,
                    moving_labels: bool = True, committed_labels: bool = False) -> Recording:
    """Drive ``scene`` with the planner and the expert mixed at ``beta`` (see the module docstring), on the
    loop of :func:`model.closed_loop.runner.drive` (same tracker seed rule, ending rules and outcomes);
    ``mix_seed``: the mixing generator's seed (a sequence of ints); ``moving_labels``: a moving car's label
    starts in its motion (:func:`label_motion`; False: every label from rest);
    ``committed_labels``: :class:`MixedPolicy`'s.
    Returns the :class:`Recording`."""
    prof = tracking_profile(cfg.driver)
    rec = Recording()
    policy = MixedPolicy(planner, scene, beta, np.random.default_rng(list(mix_seed)), label_seed, prof, rec,
                         label_stride=planner.cfg.data.frame_stride, moving_labels=moving_labels,
                         committed_labels=committed_labels)
    # the expert's labels (and its acting plans) drive as ``cfg.driver``; the follower tracks as its own tracker
    try:
        rollout, driver = drive_setup(scene, policy, cfg, int(label_seed), on_physics=[rec.on_physics])
        st = rollout.state.sim
        rec.t.append(st.t)
        rec.xy.append((st.vehicle.x, st.vehicle.y))
        rec.v.append(st.vehicle.v)
        rec.throttle.append(0.0)
        rec.gear.append(int(st.vehicle.gear))
        end = run(rollout, driver)
    finally:
        policy.close()
    v = end.sim.vehicle
    if end.ending in (Ending.SETTLED, Ending.TIME_LIMIT):
        rec.outcome = end_outcome(scene, v.pose, v.v)
    elif end.ending is Ending.POLICY:
        rec.outcome = end.label
    else:
        rec.outcome = end.ending.value
    rec.reason = end.reason
    rec.pos_err_m, rec.yaw_err_deg = float(end.info.pos_err), math.degrees(end.info.yaw_err)
    for tk in rec.ticks:  # the last tick's step may not have run (an ending at the tick itself)
        if tk.controls is None:
            tk.controls = (0.0, 0.0, 0.0, tk.gear)
    return rec


# ---------------------------------------------------------------------------------------------- writing
@dataclass(frozen=True)
class OnPolicyInfo:
    """Who an on-policy episode is: ``episode_id``, DAgger ``round`` and ``beta``, the ``label_seed`` (the
    expert's driver seed of every label), the planner ``checkpoint`` text and the ``driver`` (tracking
    profile name of the expert's labels), the follower's ``tracker`` profile name."""

    episode_id: str
    round: int
    beta: float
    label_seed: int
    checkpoint: str
    driver: str
    sim_preset: str = "default"
    record_hz: float = 5.0
    moving_labels: bool = True
    committed_labels: bool = False
    tracker: str = "steady"


def write_on_policy_episode(path, scene: Scene, rec: Recording, info: OnPolicyInfo) -> int:
    """Write ``rec`` as an on-policy episode at ``path`` (atomic: the writer's ``.tmp`` + rename). Returns the
    number of frames. The episode's own labels (motion, valid slice, shots, gear shifts, speed and length
    statistics) come from its physics-rate trace by :mod:`datagen.dataset.recording`, as the dataset's."""
    from dataclasses import asdict

    from datagen.dataset.proto import parksim_episode_pb2 as pb
    from datagen.dataset.writer import EpisodeHeader, EpisodeWriter, FrameRecord, ObstacleBox
    from datagen.generation.job import _bev_layout
    from parksim.render import Renderer
    from parksim.render.bev import BevRasterizer
    from parksim.sensors import gnss, imu
    from parksim.tasks import scenario_dict
    from parksim.vehicle import Gear, VehicleState

    n = len(rec.ticks)
    if n == 0:
        raise ValueError("an episode needs at least one tick")
    v = np.asarray(rec.v)
    steps = R.frame_steps(len(rec.t), scene.config.physics_hz, info.record_hz)[:n]
    stats = R.slice_stats(np.asarray(rec.t), np.asarray(rec.xy), v, np.asarray(rec.throttle), np.asarray(rec.gear),
                          steps)
    lab = R.frame_labels(v, np.asarray(rec.gear), steps, stats)
    s, task = scene.slot, scene.task
    tid = S.task_id(task.slot, task.spawn, task.seed)
    labelled = np.flatnonzero([tk.label.valid[0] for tk in rec.ticks])
    pbtask = pb.Task(episode_id=info.episode_id, task_id=tid, slot=task.slot, slot_name=s.name, spawn=task.spawn,
                     seed=task.seed, reverse_in=task.reverse_in, driver=info.driver,
                     start=pb.Pose2D(**scene.start.as_dict()), goal=pb.Pose2D(**scene.goal.as_dict()),
                     slot_pose=pb.Pose2D(x=s.x, y=s.y, yaw=s.yaw), slot_width=s.width, slot_depth=s.depth,
                     slot_corners=[pb.Point2(x=float(a), y=float(b)) for a, b in s.corners()], shots=stats.shots,
                     valid_start=stats.frame_start, valid_end=stats.frame_end, split="train")
    bev_spec, grid = _bev_layout()
    config = {"sim": scene.config.to_dict(), "sim_preset": info.sim_preset, "record_hz": info.record_hz,
              "driver_profile": asdict(tracking_profile(info.driver)),
              "tracker_profile": asdict(tracking_profile(info.tracker)), "checkpoint": info.checkpoint,
              "labelled_frames": int(len(labelled)), "expert_ticks": int(sum(tk.expert_acted for tk in rec.ticks)),
              "label": "model.closed_loop.oracle.expert_targets(scene, pose, tracking_profile(driver), label_seed"
                       + (", motion=model.closed_loop.oracle.label_motion(vehicle))" if info.moving_labels else ")"),
              "label_start": "motion" if info.moving_labels else "rest",
              "label_episodes": "committed" if info.committed_labels else "every state"}
    meta = {"episode_id": info.episode_id, "task": tid, "slot": task.slot, "spawn": task.spawn, "seed": task.seed,
            "reverse_in": task.reverse_in, "driver": info.driver, "shots": stats.shots,
            "gear_shifts": stats.gear_shifts, "config": config, "schema_version": S.SCHEMA_VERSION,
            "code_version": S.code_version(), "split": "train", "record_hz": info.record_hz,
            "physics_hz": scene.config.physics_hz, "rendered": True, "outcome": rec.outcome,
            "valid_start": stats.frame_start, "valid_end": stats.frame_end, "slice_frames": stats.slice_frames,
            "avg_speed_kmh": stats.avg_speed_kmh, "traj_len_m": stats.traj_len_m, "pos_err_m": rec.pos_err_m,
            "yaw_err_deg": rec.yaw_err_deg, "source": S.SOURCE_ON_POLICY, "dagger_round": info.round,
            "dagger_beta": info.beta, "label_seed": info.label_seed,
            "bev": {"size": bev_spec.size, "resolution": bev_spec.resolution, "forward_offset": bev_spec.forward_offset,
                    "include_ego": bev_spec.include_ego, "classes": list(grid.classes)},
            "lot": scene.lot.config.to_dict(), "visual": scene.visual.to_dict()}
    obs = [ObstacleBox(o.id, o.kind, o.model, o.x, o.y, o.yaw, o.length, o.width, o.height, tuple(o.color))
           for o in scene.obstacles]
    vc = scene.config.vehicle
    bev = BevRasterizer(scene, bev_spec)
    renderer = Renderer(scene)
    try:
        cal = {c.name: S.CameraCalibration(c.width, c.height, c.K, c.T_base_cam) for c in renderer.rig}
        header = EpisodeHeader(meta, scenario_dict(scene), pbtask, obs, (vc.center_offset, vc.length, vc.width,
                               vc.height), cal, grid, expert_future=True)
        with EpisodeWriter(path, header) as w:
            for k, tk in enumerate(rec.ticks):
                x, y, yaw, sp, steer, accel, yaw_rate = tk.state
                vs = VehicleState(x, y, yaw, sp, steer, accel, yaw_rate, Gear(tk.gear))
                im, gn = imu(vs), gnss(vs, scene.config)
                views = renderer.render((x, y, yaw))
                thr, brk, stc, gc = tk.controls
                w.write_frame(FrameRecord(
                    index=k, t=tk.t, x=x, y=y, yaw=yaw, speed=sp, accel=accel, steer=steer, yaw_rate=yaw_rate,
                    gear=tk.gear, clearance=tk.clearance, throttle=float(thr), brake=float(brk),
                    steer_command=float(stc), gear_command=int(gc), imu_accel=tuple(float(a) for a in im.accel),
                    imu_gyro=tuple(float(a) for a in im.gyro), compass=float(im.compass), latitude=gn.latitude,
                    longitude=gn.longitude, altitude=gn.altitude, motion=int(lab.motion[k]), valid=bool(lab.valid[k]),
                    shot=int(lab.shot[k]), gear_clean=int(lab.gear_clean[k]), shift=bool(lab.shift[k]),
                    rgb={c: im_.rgb for c, im_ in views.items()}, depth={c: im_.depth for c, im_ in views.items()},
                    bev=bev((x, y, yaw)), expert_future=(tk.label.waypoints, tk.label.motion, tk.label.valid)))
    finally:
        renderer.close()
    return n
