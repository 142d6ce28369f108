"""One dataset task in a worker process: simulate a raw task (phase 1) or record a chosen episode
(phase 2). Both functions are picklable top-level functions of plain-data arguments, so the local
pool and Ray run exactly the same code.

Phase 1 (:func:`simulate_raw`): build the scene, drive the episode (:func:`datagen.driving.episode.run_episode`)
at the physics rate, and reduce it to one row: outcome, the valid-slice statistics and labels
(:mod:`datagen.dataset.recording`), final errors, the start pose in the target slot's frame.

Phase 1 also returns the recorded frames' samples and labels (:func:`frame_data`, a few kB), which
``datagen.generation.generate`` keeps in ``DIR/sim/``. Phase 2 (:func:`write_episode`) takes them, renders every
recorded frame (four cameras with depth, the BEV raster) and writes the MCAP file
(:mod:`datagen.dataset.writer`). Without them (or with ``resimulate``) it drives the task again,
which must reproduce the phase-1 row exactly (:data:`DETERMINISM_KEYS`), else the episode is refused.
A worker process keeps its last renderer: episodes of one scene (same slot and scene seed, any
spawn cell) reuse it.
"""

from __future__ import annotations

import math
import os
import time
from dataclasses import asdict, dataclass, field, fields

import cv2
import numpy as np

from datagen.dataset import recording as R
from datagen.dataset import schema as S
from datagen.dataset.proto import parksim_episode_pb2 as pb
from datagen.dataset.writer import BevGrid, EpisodeHeader, EpisodeWriter, FrameRecord, ObstacleBox
from datagen.driving.drivers import PROFILES
from datagen.driving.episode import EpisodeConfig, EpisodeResult, run_episode
from parksim.config import SimConfig
from parksim.errors import InvalidSpawn
from parksim.geometry import pose_to_frame
from parksim.sensors import gnss, imu
from parksim.tasks import Scene, scenario_dict, task_scene
from parksim.vehicle import Gear, VehicleState

DETERMINISM_KEYS = ("outcome", "shots", "gear_shifts", "num_frames", "frame_start", "frame_end", "slice_frames",
                    "avg_speed_kmh", "traj_len_m", "pos_err_m", "yaw_err_deg")


@dataclass(frozen=True)
class RawSpec:
    """A raw task: raw-pool ``index``, target ``slot`` ("0"-"15" in the default lot), ``spawn`` cell, scene
    ``seed``, ``driver`` profile name, ``driver_seed`` (the episode runner's seed) and ``lot``, the layout's
    ``--lot`` name (``""``: the default lot, ``town04_opt``; then left out of the row's dict)."""

    index: int
    slot: str
    spawn: int
    seed: int
    driver: str
    driver_seed: int
    lot: str = ""

    def scene(self, sim_preset: str = "default", visual: str = "plain") -> Scene:
        """The task's scene in its lot, parked the lot's own way (head-in in angled lots, else reverse-in),
        under the look ``visual`` (a ``--visual`` name, drawn for this scene: :func:`parksim.visual.scene_look`)."""
        return task_scene(self.slot, self.spawn, self.seed, self.lot or None, cfg=SimConfig.preset(sim_preset),
                          visual=visual)

    def to_dict(self) -> dict:
        d = asdict(self)
        if not self.lot:
            del d["lot"]
        return d


@dataclass(frozen=True)
class JobConfig:
    """What every job of a generation shares; ``visual``: the look the cameras draw every scene with (a
    ``--visual`` name, :data:`parksim.visual.LOOKS`)."""

    sim_preset: str = "default"
    record_hz: float = 5.0
    render: bool = True
    visual: str = "plain"
    code_version: str = ""
    n_tasks: int = 0
    master_seed: int = 0
    episode: EpisodeConfig = field(default_factory=EpisodeConfig)


@dataclass(frozen=True)
class EpisodeSpec:
    """A chosen episode: its raw task, ``episode_id``, ``split``, output ``path`` and the phase-1
    values (``expect``) the re-simulation must reproduce."""

    raw: RawSpec
    episode_id: str
    split: str
    path: str
    expect: dict


def driver_names() -> tuple[str, ...]:
    return tuple(PROFILES)


def _simulate(spec: RawSpec, cfg: JobConfig) -> tuple[Scene, EpisodeResult | None, str]:
    scene = spec.scene(cfg.sim_preset, cfg.visual)
    if scene.spawn_issue:
        return scene, None, scene.spawn_issue
    try:
        return scene, run_episode(scene, spec.driver, spec.driver_seed, ep=cfg.episode), ""
    except InvalidSpawn as e:  # pragma: no cover - make_scene reported it already
        return scene, None, str(e)


@dataclass(frozen=True)
class DriveStats:
    """What a driven raw task measured (phase 1): the valid-slice statistics of
    :class:`datagen.dataset.recording.SliceStats` (``gear_shifts``, ``frame_start``/``frame_end``/``slice_frames``
    [frames], ``avg_speed_kmh``, ``traj_len_m`` [m], ``duration_s`` [s]), the runner's ``motion_shots``, the
    recorded ``num_frames``, ``episode_s`` [s] simulated, final ``pos_err_m`` [m] / ``yaw_err_deg`` [deg],
    ``min_clearance_m`` [m], ``replans``, ``start_rel`` (x, y, yaw of the start in the slot's frame [m, rad]),
    planner ``plan_s`` and worker ``wall_s`` [s] (wall clock: never compared) and the driver ``profile``."""

    gear_shifts: int
    motion_shots: int
    num_frames: int
    frame_start: int
    frame_end: int
    slice_frames: int
    avg_speed_kmh: float
    traj_len_m: float
    duration_s: float
    episode_s: float
    pos_err_m: float
    yaw_err_deg: float
    min_clearance_m: float
    replans: int
    start_rel: list
    plan_s: float
    wall_s: float
    profile: dict


_SPEC_KEYS = tuple(f.name for f in fields(RawSpec))
_DRIVE_KEYS = tuple(f.name for f in fields(DriveStats))


@dataclass(frozen=True)
class RawRow:
    """The phase-1 row of one raw task: its :class:`RawSpec`, the ``outcome`` and ``reason``, the
    ``shots`` of a successful episode (None otherwise) and, when it was driven, its :class:`DriveStats`.
    ``to_dict`` is the flat JSON object of ``raw.jsonl`` (what filtering, stats and the manifest read)."""

    spec: RawSpec
    outcome: str
    reason: str = ""
    shots: int | None = None
    drive: DriveStats | None = None

    def to_dict(self) -> dict:
        row = {**self.spec.to_dict(), "outcome": self.outcome, "reason": self.reason, "shots": self.shots}
        if self.drive is not None:
            row.update({k: getattr(self.drive, k) for k in _DRIVE_KEYS})
        return row

    @classmethod
    def from_dict(cls, d: dict) -> RawRow:
        drive = DriveStats(**{k: d[k] for k in _DRIVE_KEYS}) if "num_frames" in d else None
        return cls(RawSpec(**{k: d[k] for k in _SPEC_KEYS if k in d}), d["outcome"], d.get("reason", ""), d.get("shots"), drive)


@dataclass(frozen=True)
class WriteResult:
    """What phase 2 did with one episode: ``episode_id``, file ``bytes``, ``frames`` written and worker
    ``wall_s`` [s], or an ``error`` (then nothing was written)."""

    episode_id: str = ""
    bytes: int = 0
    frames: int = 0
    wall_s: float = 0.0
    error: str = ""

    def to_dict(self) -> dict:
        if self.error:
            return {"error": self.error}
        return {"episode_id": self.episode_id, "bytes": self.bytes, "frames": self.frames, "wall_s": self.wall_s}

    @classmethod
    def from_dict(cls, d: dict) -> WriteResult:
        return cls(**{f.name: d[f.name] for f in fields(cls) if f.name in d})


def failure_row(spec: RawSpec, outcome: str, reason: str = "") -> RawRow:
    """A phase-1 row for a task that produced no usable episode."""
    return RawRow(spec, outcome, reason)


def _arrays(res: EpisodeResult, record_hz: float, physics_hz: float):
    st = res.state
    v = st[:, 3]
    # controls[i] act from t[i] to t[i+1]: the pedal that brought the car to sample i is controls[i-1]
    thr_in = np.concatenate([[0.0], res.controls[:-1, 0]])
    steps = R.frame_steps(len(res.t), physics_hz, record_hz)
    stats = R.slice_stats(res.t, st[:, :2], v, thr_in, res.gear, steps)
    return steps, stats


def summarize(spec: RawSpec, scene: Scene, res: EpisodeResult, cfg: JobConfig) -> RawRow:
    """The phase-1 row of a driven episode."""
    steps, stats = _arrays(res, cfg.record_hz, scene.config.physics_hz)
    s = scene.slot
    rel = pose_to_frame(scene.start.as_array(), np.array([s.x, s.y, s.yaw]))
    drive = DriveStats(gear_shifts=stats.gear_shifts,
               motion_shots=res.n_shots, num_frames=int(len(steps)), frame_start=stats.frame_start,
               frame_end=stats.frame_end, slice_frames=stats.slice_frames, avg_speed_kmh=stats.avg_speed_kmh,
               traj_len_m=stats.traj_len_m, duration_s=stats.duration_s, episode_s=float(res.t[-1]),
               pos_err_m=float(res.final_pos_err), yaw_err_deg=math.degrees(res.final_yaw_err),
               min_clearance_m=float(res.clearance.min()), replans=max(0, len(res.plans) - 1),
               start_rel=[float(x) for x in rel], plan_s=float(sum(i["solve_time_s"] for i in res.plan_info)),
               wall_s=float(res.wall_time_s), profile=res.profile)
    return RawRow(spec, res.outcome, res.reason, stats.shots if res.success else None, drive)


FRAME_KEYS = ("t", "state", "gear", "controls", "control_gear", "clearance", "motion", "valid", "shot", "gear_clean",
              "shift")


def frame_data(res: EpisodeResult, cfg: JobConfig, physics_hz: float) -> dict[str, np.ndarray]:
    """The recorded frames of an episode: physics samples at the frame steps and their labels.

    ``t`` (N,), ``state`` (N, 7) (:data:`datagen.driving.episode.STATE_COLUMNS`), ``gear`` (N,),
    ``controls`` (N, 3), ``control_gear`` (N,), ``clearance`` (N,) and the labels of
    :class:`datagen.dataset.recording.FrameLabels`.
    """
    steps, stats = _arrays(res, cfg.record_hz, physics_hz)
    lab = R.frame_labels(res.state[:, 3], res.gear, steps, stats)
    return {"t": res.t[steps], "state": res.state[steps], "gear": res.gear[steps], "controls": res.controls[steps],
            "control_gear": res.control_gear[steps], "clearance": res.clearance[steps], "motion": lab.motion,
            "valid": lab.valid, "shot": lab.shot, "gear_clean": lab.gear_clean, "shift": lab.shift}


def simulate_raw(spec: RawSpec, cfg: JobConfig) -> tuple[RawRow, dict[str, np.ndarray] | None]:
    """Phase 1: one raw task -> ``(row, frames)`` (never raises for a bad task: the row's outcome
    says what happened; ``frames`` is ``None`` unless the episode succeeded)."""
    scene, res, issue = _simulate(spec, cfg)
    if res is None:
        return failure_row(spec, "invalid_spawn", issue), None
    row = summarize(spec, scene, res, cfg)
    return row, (frame_data(res, cfg, scene.config.physics_hz) if res.success else None)


# ------------------------------------------------------------------------------------------------ phase 2
def _bev_layout():
    from parksim.render.bev import BEV_CLASS_NAMES, BevSpec

    spec = BevSpec()
    h = spec.half_extent
    grid = BevGrid(spec.size, spec.size, spec.resolution, (spec.forward_offset + h, h), (-1.0, 0.0), (0.0, -1.0),
                   tuple(BEV_CLASS_NAMES))
    return spec, grid


def _header(espec: EpisodeSpec, scene: Scene, row: dict, cfg: JobConfig, cal, bev_spec, grid):
    s = scene.slot
    raw = espec.raw
    task = pb.Task(episode_id=espec.episode_id, task_id=S.task_id(raw.slot, raw.spawn, raw.seed), slot=raw.slot,
                   slot_name=s.name, spawn=raw.spawn, seed=raw.seed, reverse_in=scene.task.reverse_in,
                   driver=raw.driver, start=pb.Pose2D(**scene.start.as_dict()), goal=pb.Pose2D(**scene.goal.as_dict()),
                   slot_pose=pb.Pose2D(x=s.x, y=s.y, yaw=s.yaw), slot_width=s.width, slot_depth=s.depth,
                   slot_corners=[pb.Point2(x=float(a), y=float(b)) for a, b in s.corners()], shots=row["shots"],
                   valid_start=row["frame_start"], valid_end=row["frame_end"], split=espec.split)
    config = {"sim": scene.config.to_dict(), "sim_preset": cfg.sim_preset, "record_hz": cfg.record_hz,
              "episode": asdict(cfg.episode), "driver_profile": row["profile"], "driver_seed": raw.driver_seed,
              "raw_index": raw.index, "n_tasks": cfg.n_tasks, "master_seed": cfg.master_seed}
    meta = {"episode_id": espec.episode_id, "task": S.task_id(raw.slot, raw.spawn, raw.seed), "slot": raw.slot,
            "spawn": raw.spawn, "seed": raw.seed, "reverse_in": scene.task.reverse_in, "driver": raw.driver,
            "shots": row["shots"], "gear_shifts": row["gear_shifts"], "config": config,
            "schema_version": S.SCHEMA_VERSION, "code_version": cfg.code_version or S.code_version(),
            "split": espec.split, "record_hz": cfg.record_hz, "physics_hz": scene.config.physics_hz,
            "rendered": cfg.render, "outcome": row["outcome"], "valid_start": row["frame_start"],
            "valid_end": row["frame_end"], "slice_frames": row["slice_frames"], "avg_speed_kmh": row["avg_speed_kmh"],
            "traj_len_m": row["traj_len_m"], "pos_err_m": row["pos_err_m"], "yaw_err_deg": row["yaw_err_deg"],
            "bev": {"size": bev_spec.size, "resolution": bev_spec.resolution, "forward_offset": bev_spec.forward_offset,
                    "include_ego": bev_spec.include_ego, "classes": list(grid.classes)},
            "lot": scene.lot.config.to_dict(), "visual": scene.visual.to_dict()}
    obs = [ObstacleBox(o.id, o.kind, o.model, o.x, o.y, o.yaw, o.length, o.width, o.height, tuple(o.color))
           for o in scene.obstacles]
    v = scene.config.vehicle
    return EpisodeHeader(meta, scenario_dict(scene), task, obs, (v.center_offset, v.length, v.width, v.height), cal, grid)


_RENDERER: list = [None, None]  # (key, Renderer) of this worker process


def _renderer(scene: Scene, key):
    """This process's renderer for ``scene`` (rebuilt only when the lot, slot, seed, config or look change)."""
    from parksim.render import Renderer

    if _RENDERER[0] != key:
        if _RENDERER[1] is not None:
            _RENDERER[1].close()
        _RENDERER[:] = [None, None]
        _RENDERER[:] = [key, Renderer(scene)]
    return _RENDERER[1]


def write_episode(espec: EpisodeSpec, cfg: JobConfig, frames: dict[str, np.ndarray] | None = None) -> WriteResult:
    """Phase 2: render and write ``espec.path`` from phase 1's ``frames`` (or re-simulate and check
    against phase 1 when ``frames`` is ``None``)."""
    from parksim.render.bev import BevRasterizer

    t0 = time.perf_counter()
    raw = espec.raw
    scene = raw.scene(cfg.sim_preset, cfg.visual)
    row = dict(espec.expect)
    if frames is None:
        scene, res, issue = _simulate(raw, cfg)
        if res is None:
            return WriteResult(error=f"{espec.episode_id}: {issue}")
        again = summarize(raw, scene, res, cfg).to_dict()
        for k in DETERMINISM_KEYS:
            if again[k] != espec.expect[k]:
                return WriteResult(error=f"{espec.episode_id}: re-simulation differs from phase 1 ({k} {again[k]!r} != "
                                         f"{espec.expect[k]!r}): the episode is not deterministic")
        row = {**again, **espec.expect}
        frames = frame_data(res, cfg, scene.config.physics_hz)
    bev_spec, grid = _bev_layout()
    bev = BevRasterizer(scene, bev_spec)
    renderer = cal = None
    if cfg.render:
        renderer = _renderer(scene, (raw.lot, raw.slot, raw.seed, cfg.sim_preset, cfg.visual))
        cal = {c.name: S.CameraCalibration(c.width, c.height, c.K, c.T_base_cam) for c in renderer.rig}
    header = _header(espec, scene, row, cfg, cal, bev_spec, grid)
    f = frames
    if renderer is not None:  # recycled: fresh megabytes every frame cost page faults
        bgr_stack = np.empty((len(renderer.rig) * renderer.H, renderer.W, 3), np.uint8)
    with EpisodeWriter(espec.path, header) as w:
        for k in range(len(f["t"])):
            x, y, yaw, v, steer, accel, yaw_rate = (float(a) for a in f["state"][k])
            vs = VehicleState(x, y, yaw, v, steer, accel, yaw_rate, Gear(int(f["gear"][k])))
            im, gn = imu(vs), gnss(vs, scene.config)
            bgr = depth = None
            if renderer is not None:  # the stacked read-back, one colour conversion, no splitting
                rgba, z = renderer.render_stacked((x, y, yaw))
                cv2.cvtColor(rgba, cv2.COLOR_RGBA2BGR, dst=bgr_stack)
                H = renderer.H
                bgr = {n: bgr_stack[i * H:(i + 1) * H] for i, n in enumerate(renderer.names)}
                depth = {n: z[i * H:(i + 1) * H] for i, n in enumerate(renderer.names)}
            ctl = f["controls"][k]
            w.write_frame(FrameRecord(
                index=k, t=float(f["t"][k]), x=x, y=y, yaw=yaw, speed=v, accel=accel, steer=steer, yaw_rate=yaw_rate,
                gear=int(f["gear"][k]), clearance=float(f["clearance"][k]), throttle=float(ctl[0]),
                brake=float(ctl[1]), steer_command=float(ctl[2]), gear_command=int(f["control_gear"][k]),
                imu_accel=tuple(float(a) for a in im.accel), imu_gyro=tuple(float(a) for a in im.gyro),
                compass=float(im.compass), latitude=gn.latitude, longitude=gn.longitude, altitude=gn.altitude,
                motion=int(f["motion"][k]), valid=bool(f["valid"][k]), shot=int(f["shot"][k]),
                gear_clean=int(f["gear_clean"][k]), shift=bool(f["shift"][k]), bgr=bgr, depth=depth,
                bev=bev((x, y, yaw))))
    return WriteResult(espec.episode_id, os.path.getsize(espec.path), int(len(f["t"])), time.perf_counter() - t0)
