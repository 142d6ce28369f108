"""The episode file format shared by :mod:`datagen.dataset.writer` and :mod:`datagen.dataset.reader`.

One MCAP file per episode. This module names every topic, frame and metadata key, holds the
``SCHEMA_VERSION`` and the compatibility rule, and the small plain-data types both sides use.
``data_schema.md`` at the repository root documents all of it; keep the two in step.

Compatibility rule (semantic versioning of the *file format*, not of the code):

* a reader accepts any file whose schema **major** version is one it reads (``READ_MAJORS``: its
  own and the older ones it knows how to convert); a newer **minor** version only adds topics,
  fields or metadata keys, which an older reader ignores;
* a change an older reader cannot ignore (the meaning of a field or of ``log_time``) bumps the
  major version, so that older readers refuse the file rather than misread it;
* any other major version is refused with :class:`EpisodeFormatError`, whose message says how to
  get a matching file or reader.

History: 1.0.0 logged the episode's first frame at ``log_time`` 0. 2.0.0 logs it at
``TIME_ORIGIN_NS`` (2025-01-01T00:00:00Z), written in the metadata key ``time_origin_ns``: MCAP
tools and Foxglove treat time 0 as "no time". The reader reads both (a 1.x file has origin 0) and
reports times in seconds since the episode began either way. 2.1.0 adds on-policy episodes
(``parksim dagger``): the metadata keys ``source``, ``dagger_round``, ``dagger_beta``, ``label_seed`` and
the per-frame topic ``/label/expert_future`` (the expert's future from each recorded state, JSON);
an older 2.x reader ignores them (and would train on the episode's own future instead). 2.2.0 adds the
metadata key ``lot``: the episode's layout, its ``parksim.config.LotConfig`` as a dict (older files hold it
only inside ``config.sim.lot``; :meth:`datagen.dataset.reader.EpisodeReader.lot` reads either). 2.3.0 adds the
metadata key ``visual``: the look the cameras drew the episode with, its ``parksim.visual.VisualConfig`` as a
dict (older files have none and were drawn ``plain``; :meth:`datagen.dataset.reader.EpisodeReader.visual`).
2.4.0 adds clutter: the look's ``clutter`` (how many objects it tries; left out of the dict when 0, so a 2.3
look reads as a look without clutter) and, in ``/scene/obstacles`` and the scenario, obstacles of kind
``clutter`` (cones, bollards, trolleys, kerb stones; ``model`` names which); a 2.3 reader refuses such a
look (an unknown field) but reads the rest of the file.
"""

from __future__ import annotations

import hashlib
import re
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np

from parksim.errors import UserError

SCHEMA_VERSION = "2.4.0"
READ_MAJORS = (1, 2)  # the major versions this reader reads (1.x: time origin 0)
TIME_ORIGIN_NS = 1_735_689_600 * 1_000_000_000  # 2025-01-01T00:00:00Z: the log time of an episode's t = 0
PROFILE = "parksim.episode"  # the MCAP header profile
EPISODE_METADATA = "episode"  # the name of the MCAP metadata record
SCENARIO_ATTACHMENT = "scenario.json"  # parksim.scenario/1, media type application/json

CAMERAS = ("front", "left", "right", "rear")
IMAGE_WIDTH, IMAGE_HEIGHT = 400, 300
DEPTH_SCALE = 1000.0  # depth RawImage units per metre (16UC1 millimetres); 0 = no return
JPEG_QUALITY = 90

# Frames (docs/architecture.md)
FRAME_MAP = "map"
FRAME_BASE = "base_link"


def camera_frame(cam: str) -> str:
    """The optical frame of camera ``cam``: x right, y down, z forward."""
    return f"camera_{cam}_optical"


def topic_image(cam: str) -> str:
    return f"/camera/{cam}/image"  # foxglove.CompressedImage (jpeg)


def topic_depth(cam: str) -> str:
    return f"/camera/{cam}/depth"  # foxglove.RawImage (16UC1, mm)


def topic_calibration(cam: str) -> str:
    return f"/camera/{cam}/calibration"  # foxglove.CameraCalibration


TOPIC_TF = "/tf"  # foxglove.FrameTransforms: map->base_link and base_link->camera_*_optical
TOPIC_POSE = "/ego/pose"  # foxglove.PoseInFrame (rear axle in map)
TOPIC_STATE = "/ego/state"  # parksim.EgoState
TOPIC_CHASSIS = "/ego/chassis"  # parksim.Chassis
TOPIC_IMU = "/ego/imu"  # parksim.Imu
TOPIC_GNSS = "/ego/gnss"  # foxglove.LocationFix
TOPIC_MOTION = "/ego/motion"  # parksim.MotionState
TOPIC_BEV = "/bev"  # foxglove.Grid (ego-centred BEV ground truth)
TOPIC_TASK = "/task"  # parksim.Task (once, at t = 0, i.e. log time TIME_ORIGIN_NS)
TOPIC_OBSTACLES = "/scene/obstacles"  # foxglove.SceneUpdate (once, at t = 0)
TOPIC_TARGET = "/scene/target_slot"  # foxglove.SceneUpdate (once, at t = 0)
TOPIC_EGO_BOX = "/scene/ego"  # foxglove.SceneUpdate (once, frame-locked to base_link)
TOPIC_EXPERT_FUTURE = "/label/expert_future"  # JSON (EXPERT_FUTURE_SCHEMA), on-policy episodes only (2.1)
EXPERT_FUTURE_SCHEMA_NAME = "parksim.ExpertFuture"
EXPERT_FUTURE_SCHEMA = {
    "title": EXPERT_FUTURE_SCHEMA_NAME, "type": "object",
    "description": "The expert's future from this frame's state (rear axle at rest), the training target: "
                   "waypoints x, y [m], yaw [rad] in base_link at 5 Hz, motion +1/-1/0, valid prefix mask.",
    "properties": {"frame": {"type": "integer"},
                   "waypoints": {"type": "array", "items": {"type": "array", "items": {"type": "number"}}},
                   "motion": {"type": "array", "items": {"type": "integer"}},
                   "valid": {"type": "array", "items": {"type": "boolean"}}},
    "required": ["frame", "waypoints", "motion", "valid"]}
SOURCE_EXPERT, SOURCE_ON_POLICY = "expert", "on_policy"  # metadata "source" (absent: expert)

PER_FRAME_TOPICS = (TOPIC_TF, TOPIC_POSE, TOPIC_STATE, TOPIC_CHASSIS, TOPIC_IMU, TOPIC_GNSS, TOPIC_MOTION)
CAMERA_TOPICS = tuple(t for c in CAMERAS for t in (topic_image(c), topic_depth(c), topic_calibration(c)))
STATIC_TOPICS = (TOPIC_TASK, TOPIC_OBSTACLES, TOPIC_TARGET, TOPIC_EGO_BOX)

METADATA_KEYS = ("episode_id", "task", "slot", "spawn", "seed", "reverse_in", "driver", "shots", "config",
                 "schema_version", "code_version", "split", "record_hz", "num_frames", "rendered", "outcome",
                 "valid_start", "valid_end", "avg_speed_kmh", "slice_frames", "traj_len_m", "gear_shifts",
                 "foxglove_sdk", "bev", "physics_hz", "pos_err_m", "yaw_err_deg", "time_origin_ns",
                 "source", "dagger_round", "dagger_beta", "label_seed", "lot", "visual")
INT_KEYS = ("spawn", "seed", "shots", "num_frames", "valid_start", "valid_end", "slice_frames", "gear_shifts",
            "time_origin_ns", "dagger_round", "label_seed")
FLOAT_KEYS = ("record_hz", "avg_speed_kmh", "traj_len_m", "physics_hz", "pos_err_m", "yaw_err_deg", "dagger_beta")
BOOL_KEYS = ("reverse_in", "rendered")
JSON_KEYS = ("config", "bev", "lot", "visual")


class EpisodeFormatError(UserError):
    """An episode file that cannot be read: truncated, corrupt, foreign or of an incompatible schema.

    The message is one line naming the file and the problem.
    """


_VERSION_RE = re.compile(r"^(\d+)\.(\d+)\.(\d+)$")


def parse_version(v: str) -> tuple[int, int, int]:
    m = _VERSION_RE.match(str(v).strip())
    if not m:
        raise ValueError(f"not a schema version: {v!r}")
    return int(m.group(1)), int(m.group(2)), int(m.group(3))


def check_compatible(file_version: str, source: str = "episode") -> None:
    """Raise :class:`EpisodeFormatError` unless a file of ``file_version`` can be read here."""
    try:
        major, minor, _ = parse_version(file_version)
    except ValueError:
        raise EpisodeFormatError(f"{source}: unreadable schema version {file_version!r}; not a parksim episode") from None
    mine = parse_version(SCHEMA_VERSION)
    if major not in READ_MAJORS:
        hint = ("regenerate the dataset with this code (`parksim generate`)" if major < mine[0] else
                "upgrade parksim to a release that reads data schema "
                f"{major}.x, or regenerate the dataset with this code (`parksim generate`)")
        reads = " and ".join(f"{m}.x" for m in READ_MAJORS)
        raise EpisodeFormatError(f"{source}: written with data schema {file_version}, but this reader reads "
                                 f"{reads} only; {hint}")


@dataclass(frozen=True)
class CameraCalibration:
    """A pinhole camera: ``width`` x ``height`` pixels, intrinsics ``K`` (3, 3) float64 in pixels and
    extrinsics ``T_base_cam`` (4, 4) float64 mapping points in ``camera_<name>_optical`` (x right,
    y down, z forward) to ``base_link``: ``p_base = T_base_cam @ p_cam``."""

    width: int
    height: int
    K: np.ndarray
    T_base_cam: np.ndarray

    def __post_init__(self) -> None:
        object.__setattr__(self, "K", np.asarray(self.K, dtype=np.float64).reshape(3, 3))
        object.__setattr__(self, "T_base_cam", np.asarray(self.T_base_cam, dtype=np.float64).reshape(4, 4))
        if self.width <= 0 or self.height <= 0:
            raise ValueError("camera size must be positive")


def episode_name(index: int, slot: str, spawn: int, seed: int, driver: str) -> str:
    """The file name of chosen episode ``index`` (stable: a function of the chosen task only)."""
    return f"ep{index:04d}_T{slot}_J{spawn:02d}_S{seed}_{driver}.mcap"


def task_id(slot: str, spawn: int, seed: int) -> str:
    """A task's identifier, e.g. ``"T3_J12_S0"`` (slot 3, spawn cell 12, scene seed 0)."""
    return f"T{slot}_J{spawn:02d}_S{seed}"


@lru_cache(maxsize=1)
def code_version() -> str:
    """``<package version>+src.<12 hex>``: the installed version and a hash of the ``parksim`` and
    ``datagen`` sources, so two files from the same code carry the same string."""
    from importlib.metadata import PackageNotFoundError, version

    try:
        ver = version("parksim")
    except PackageNotFoundError:
        ver = "0+unknown"
    root = Path(__file__).resolve().parents[2]
    h = hashlib.sha256()
    for pkg in ("parksim", "datagen"):
        for f in sorted((root / pkg).rglob("*.py")):
            h.update(str(f.relative_to(root)).encode())
            h.update(f.read_bytes())
    return f"{ver}+src.{h.hexdigest()[:12]}"
