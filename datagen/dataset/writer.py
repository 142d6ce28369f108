"""Write one episode as an MCAP file: the only module that uses ``foxglove-sdk``.

Each :class:`EpisodeWriter` owns one ``foxglove.Context()`` (the SDK's default context would send
every message to every open writer, and drop messages logged while none is open) and one MCAP
sink: zstd chunks of about 1 MiB, CRCs on chunks, data section, summary and attachments.
Foxglove's own schemas carry images, depth, calibration, transforms, pose, GNSS, the scene and
the BEV; ``datagen/dataset/proto/parksim_episode.proto`` carries the rest. Every message's ``log_time``
(and its ``timestamp`` field) is ``schema.TIME_ORIGIN_NS`` (2025-01-01T00:00:00Z, fixed: not the
wall clock) plus the simulation time of its frame, so no time is 0 (what MCAP tools and Foxglove
read as "no time"); frames are written in time order. The file is written as ``<name>.mcap.tmp``, fsynced, and renamed to ``<name>.mcap`` only
when complete; on an exception the temporary file is removed. The SDK does not raise on a failed
write (a full disk): it logs it, once per later message. The writer catches the first such report,
silences the rest, and raises one ``OSError`` (errno, e.g. ``ENOSPC``, and the file name) from the
next ``write_frame`` or ``close``. The topics are listed in
``data_schema.md`` and :mod:`datagen.dataset.schema`.
"""

from __future__ import annotations

import errno
import json
import logging
import math
import os
import re
from collections.abc import Mapping
from importlib.metadata import version as _pkg_version
from pathlib import Path
from typing import Any

import foxglove
import numpy as np
from foxglove import channels as fch
from foxglove import messages as fm
from foxglove.mcap import MCAPCompression, MCAPWriteOptions
from google.protobuf import descriptor_pb2
from scipy.spatial.transform import Rotation

from datagen.dataset import schema as S
from datagen.dataset.proto import parksim_episode_pb2 as pb
from datagen.dataset.records import BevGrid, EpisodeHeader, FrameRecord, ObstacleBox  # noqa: F401  (re-exported)
from parksim.footprint import body_centre
from parksim.render.encode import depth_to_mm, encode_jpeg, encode_jpeg_bgr  # noqa: F401  (re-exported)

CHUNK_SIZE = 1 << 20
ZSTD_LEVEL = 1  # fast; depth images compress almost as well as at level 3 (bench/bench_generate.py)


def file_descriptor_set(desc) -> bytes:
    """Serialized ``FileDescriptorSet`` of message descriptor ``desc`` with its dependencies."""
    fds = descriptor_pb2.FileDescriptorSet()
    seen: set[str] = set()

    def add(fd) -> None:
        if fd.name in seen:
            return
        seen.add(fd.name)
        for dep in fd.dependencies:
            add(dep)
        fd.CopyToProto(fds.file.add())

    add(desc.file)
    return fds.SerializeToString()


def _ns(t: float) -> int:
    """The log time [ns] of simulation time ``t`` [s] since the episode began."""
    return S.TIME_ORIGIN_NS + int(round(t * 1e9))


def _stamp_fox(ns: int) -> fm.Timestamp:
    return fm.Timestamp(ns // 1_000_000_000, ns % 1_000_000_000)


_IDENTITY9 = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]


def _quat_yaw(yaw: float) -> fm.Quaternion:
    return fm.Quaternion(x=0.0, y=0.0, z=math.sin(yaw / 2), w=math.cos(yaw / 2))


def _quat_matrix(R: np.ndarray) -> fm.Quaternion:
    x, y, z, w = Rotation.from_matrix(R).as_quat()
    return fm.Quaternion(x=float(x), y=float(y), z=float(z), w=float(w))


def metadata_strings(md: Mapping[str, Any]) -> dict[str, str]:
    """The ``episode`` record as MCAP metadata (string -> string)."""
    out = {}
    for k, v in md.items():
        if isinstance(v, bool):
            out[k] = "true" if v else "false"
        elif isinstance(v, (dict, list, tuple)):
            out[k] = json.dumps(v, sort_keys=True)
        elif isinstance(v, float):
            out[k] = repr(v)
        else:
            out[k] = str(v)
    return out


class _ProtoChannel:
    def __init__(self, topic: str, cls, ctx: foxglove.Context):
        schema = foxglove.Schema(name=cls.DESCRIPTOR.full_name, encoding="protobuf",
                                 data=file_descriptor_set(cls.DESCRIPTOR))
        self.ch = foxglove.Channel(topic, schema=schema, message_encoding="protobuf", context=ctx)

    def log(self, msg, ns: int) -> None:
        self.ch.log(msg.SerializeToString(), log_time=ns)


_SDK_LOGGERS = ("foxglove.log_sink_set", "foxglove_py.mcap")  # where the SDK reports failed writes


class _SinkFailure(logging.Filter):
    """Keeps the SDK's first write-failure report (errno from its ``Os { code: N }``) and drops
    it and every later one from the log: the writer raises instead."""

    def __init__(self) -> None:
        super().__init__()
        self.first: str | None = None
        self.errno: int | None = None

    def filter(self, record: logging.LogRecord) -> bool:
        msg = record.getMessage()
        if record.levelno < logging.WARNING or not ("McapError" in msg or "MCAP" in msg):
            return True
        if self.first is None:
            self.first = msg
            m = re.search(r"code: (\d+)", msg)
            self.errno = int(m.group(1)) if m else None
        return False

    def install(self) -> None:
        for name in _SDK_LOGGERS:
            logging.getLogger(name).addFilter(self)

    def remove(self) -> None:
        for name in _SDK_LOGGERS:
            logging.getLogger(name).removeFilter(self)


class EpisodeWriter:
    """Context manager writing one episode file atomically.

    >>> with EpisodeWriter(path, header) as w:   # doctest: +SKIP
    ...     for rec in frames:
    ...         w.write_frame(rec)

    ``path`` must end in ``.mcap``; nothing exists at ``path`` until the ``with`` block ends
    without an exception.
    """

    def __init__(self, path: str | os.PathLike, header: EpisodeHeader):
        self.path = Path(path)
        if self.path.suffix != ".mcap":
            raise ValueError(f"episode files end in .mcap: {self.path}")
        self.tmp = self.path.with_name(self.path.name + ".tmp")
        self.header = header
        self._last_ns = -1
        self._frames = 0
        self._writer = None
        self._failure = _SinkFailure()

    # -- lifecycle ------------------------------------------------------------------------------
    def __enter__(self) -> EpisodeWriter:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        if self.tmp.exists():
            self.tmp.unlink()
        self.ctx = foxglove.Context()
        self._failure.install()
        opts = MCAPWriteOptions(compression=MCAPCompression.Zstd, chunk_size=CHUNK_SIZE, profile=S.PROFILE,
                                compression_level=ZSTD_LEVEL, compression_threads=0,
                                calculate_chunk_crcs=True, calculate_data_section_crc=True,
                                calculate_summary_section_crc=True, calculate_attachment_crcs=True)
        self._writer = foxglove.open_mcap(str(self.tmp), context=self.ctx, writer_options=opts)
        self._make_channels()
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()

    def close(self) -> None:
        """Finish the file (metadata, attachment, summary), fsync it and rename it into place.
        A failed write (see the module doc) removes the partial file and raises ``OSError``."""
        if self._frames == 0:
            self.abort()
            raise ValueError("an episode needs at least one frame")
        self._check_sink()
        h = self.header
        md = dict(h.metadata)
        md.setdefault("num_frames", self._frames)
        md.setdefault("schema_version", S.SCHEMA_VERSION)
        md.setdefault("time_origin_ns", S.TIME_ORIGIN_NS)
        md.setdefault("foxglove_sdk", _pkg_version("foxglove-sdk"))
        try:
            self._writer.write_metadata(S.EPISODE_METADATA, metadata_strings(md))
            self._writer.attach(log_time=S.TIME_ORIGIN_NS, create_time=S.TIME_ORIGIN_NS, name=S.SCENARIO_ATTACHMENT,
                                media_type="application/json", data=json.dumps(h.scenario, sort_keys=True).encode())
            self._writer.close()
            self._writer = None
            self._check_sink()
            with open(self.tmp, "rb+") as f:
                os.fsync(f.fileno())
            os.replace(self.tmp, self.path)
        except (OSError, RuntimeError) as e:
            failure = self._failure.first
            self.abort()
            if isinstance(e, OSError):
                raise
            if failure is None:  # an SDK error that is not a failed write
                raise
            raise self._sink_error(failure) from None
        finally:
            self._failure.remove()

    def abort(self) -> None:
        """Drop the partial file (closing the SDK's writer; its errors are moot, the file goes)."""
        if self._writer is not None:
            try:
                self._writer.close()
            except RuntimeError:
                pass
            finally:
                self._writer = None
        self.tmp.unlink(missing_ok=True)
        self._failure.remove()

    def _sink_error(self, failure: str) -> OSError:
        if self._failure.errno is not None:
            return OSError(self._failure.errno, os.strerror(self._failure.errno), str(self.tmp))
        return OSError(errno.EIO, f"MCAP write failed: {failure.split(':', 1)[-1].strip()[:160]}", str(self.tmp))

    def _check_sink(self) -> None:
        """Raise the first failed write the SDK reported (after removing the partial file)."""
        failure = self._failure.first
        if failure is not None:
            err = self._sink_error(failure)
            self.abort()
            raise err

    # -- channels -------------------------------------------------------------------------------
    def _make_channels(self) -> None:
        ctx = self.ctx
        self.ch_tf = fch.FrameTransformsChannel(S.TOPIC_TF, context=ctx)
        self.ch_pose = fch.PoseInFrameChannel(S.TOPIC_POSE, context=ctx)
        self.ch_state = _ProtoChannel(S.TOPIC_STATE, pb.EgoState, ctx)
        self.ch_chassis = _ProtoChannel(S.TOPIC_CHASSIS, pb.Chassis, ctx)
        self.ch_imu = _ProtoChannel(S.TOPIC_IMU, pb.Imu, ctx)
        self.ch_gnss = fch.LocationFixChannel(S.TOPIC_GNSS, context=ctx)
        self.ch_motion = _ProtoChannel(S.TOPIC_MOTION, pb.MotionState, ctx)
        self.ch_task = _ProtoChannel(S.TOPIC_TASK, pb.Task, ctx)
        self.ch_obstacles = fch.SceneUpdateChannel(S.TOPIC_OBSTACLES, context=ctx)
        self.ch_target = fch.SceneUpdateChannel(S.TOPIC_TARGET, context=ctx)
        self.ch_ego = fch.SceneUpdateChannel(S.TOPIC_EGO_BOX, context=ctx)
        self.ch_bev = fch.GridChannel(S.TOPIC_BEV, context=ctx) if self.header.bev_grid is not None else None
        self.ch_future = None
        if self.header.expert_future:
            schema = foxglove.Schema(name=S.EXPERT_FUTURE_SCHEMA_NAME, encoding="jsonschema",
                                     data=json.dumps(S.EXPERT_FUTURE_SCHEMA, sort_keys=True).encode())
            self.ch_future = foxglove.Channel(S.TOPIC_EXPERT_FUTURE, schema=schema, message_encoding="json",
                                              context=ctx)
        self.cams: dict[str, tuple] = {}
        self._cam_tf: dict[str, tuple] = {}  # static per episode: translation, quaternion, K, P lists
        for cam, cal in (self.header.calibration or {}).items():
            self.cams[cam] = (fch.CompressedImageChannel(S.topic_image(cam), context=ctx),
                              fch.RawImageChannel(S.topic_depth(cam), context=ctx),
                              fch.CameraCalibrationChannel(S.topic_calibration(cam), context=ctx))
            T = cal.T_base_cam
            self._cam_tf[cam] = (tuple(float(v) for v in T[:3, 3]), _quat_matrix(T[:3, :3]),
                                 cal.K.reshape(-1).tolist(), np.hstack([cal.K, np.zeros((3, 1))]).reshape(-1).tolist())

    # -- static messages ------------------------------------------------------------------------
    def _write_static(self, ns: int) -> None:
        h = self.header
        stamp = _stamp_fox(ns)
        task = pb.Task()
        task.CopyFrom(h.task)
        task.timestamp.FromNanoseconds(ns)
        self.ch_task.log(task, ns)
        ents = []
        for ob in h.obstacles:
            ents.append(fm.SceneEntity(
                timestamp=stamp, frame_id=S.FRAME_MAP, id=ob.id,
                metadata=[fm.KeyValuePair(key="kind", value=ob.kind), fm.KeyValuePair(key="model", value=ob.model)],
                cubes=[fm.CubePrimitive(
                    pose=fm.Pose(position=fm.Vector3(x=ob.x, y=ob.y, z=ob.height / 2), orientation=_quat_yaw(ob.yaw)),
                    size=fm.Vector3(x=ob.length, y=ob.width, z=ob.height),
                    color=fm.Color(r=ob.color[0], g=ob.color[1], b=ob.color[2], a=1.0))]))
        self.ch_obstacles.log(fm.SceneUpdate(entities=ents), log_time=ns)
        corners = [fm.Point3(x=p.x, y=p.y, z=0.02) for p in h.task.slot_corners]
        g = h.task.goal
        c_off, length, width, height = h.ego_box
        goal_c = body_centre(g.x, g.y, g.yaw, c_off)
        target = fm.SceneEntity(
            timestamp=stamp, frame_id=S.FRAME_MAP, id="target_slot",
            metadata=[fm.KeyValuePair(key="slot", value=h.task.slot), fm.KeyValuePair(key="slot_name", value=h.task.slot_name)],
            lines=[fm.LinePrimitive(type=fm.LinePrimitiveLineType.LineLoop, thickness=0.1, points=corners,
                                    color=fm.Color(r=0.1, g=0.9, b=0.2, a=1.0))],
            cubes=[fm.CubePrimitive(
                pose=fm.Pose(position=fm.Vector3(x=goal_c[0], y=goal_c[1], z=0.01), orientation=_quat_yaw(g.yaw)),
                size=fm.Vector3(x=length, y=width, z=0.02), color=fm.Color(r=0.1, g=0.9, b=0.2, a=0.3))])
        self.ch_target.log(fm.SceneUpdate(entities=[target]), log_time=ns)
        ego = fm.SceneEntity(
            timestamp=stamp, frame_id=S.FRAME_BASE, id="ego", frame_locked=True,
            cubes=[fm.CubePrimitive(pose=fm.Pose(position=fm.Vector3(x=c_off, y=0.0, z=height / 2),
                                                 orientation=fm.Quaternion(w=1.0)),
                                    size=fm.Vector3(x=length, y=width, z=height),
                                    color=fm.Color(r=0.12, g=0.47, b=0.71, a=0.6))])
        self.ch_ego.log(fm.SceneUpdate(entities=[ego]), log_time=ns)

    # -- frames ---------------------------------------------------------------------------------
    def write_frame(self, r: FrameRecord) -> None:
        """Write one frame (frames must come in time order, indices 0, 1, 2, ...)."""
        ns = _ns(r.t)
        if ns <= self._last_ns:
            raise ValueError(f"frame {r.index} at t={r.t} s is not after the previous frame")
        if r.index != self._frames:
            raise ValueError(f"frame index {r.index}, expected {self._frames}")
        if self._frames == 0:
            self._write_static(ns)
        self._last_ns = ns
        self._frames += 1
        stamp = _stamp_fox(ns)

        tfs = [fm.FrameTransform(timestamp=stamp, parent_frame_id=S.FRAME_MAP, child_frame_id=S.FRAME_BASE,
                                 translation=fm.Vector3(x=r.x, y=r.y, z=0.0), rotation=_quat_yaw(r.yaw))]
        for cam, (t, q, _, _) in self._cam_tf.items():
            tfs.append(fm.FrameTransform(timestamp=stamp, parent_frame_id=S.FRAME_BASE,
                                         child_frame_id=S.camera_frame(cam),
                                         translation=fm.Vector3(x=t[0], y=t[1], z=t[2]), rotation=q))
        self.ch_tf.log(fm.FrameTransforms(transforms=tfs), log_time=ns)
        self.ch_pose.log(fm.PoseInFrame(timestamp=stamp, frame_id=S.FRAME_MAP,
                                        pose=fm.Pose(position=fm.Vector3(x=r.x, y=r.y, z=0.0),
                                                     orientation=_quat_yaw(r.yaw))), log_time=ns)
        m = pb.EgoState(frame_id=S.FRAME_MAP, frame=r.index, x=r.x, y=r.y, yaw=r.yaw, speed=r.speed, accel=r.accel,
                        steer=r.steer, yaw_rate=r.yaw_rate, gear=int(r.gear), clearance=r.clearance)
        m.timestamp.FromNanoseconds(ns)
        self.ch_state.log(m, ns)
        m = pb.Chassis(frame=r.index, speed=r.speed, accel=r.accel, throttle=r.throttle, brake=r.brake, steer=r.steer,
                       steer_command=r.steer_command, gear=int(r.gear), gear_command=int(r.gear_command))
        m.timestamp.FromNanoseconds(ns)
        self.ch_chassis.log(m, ns)
        m = pb.Imu(frame_id=S.FRAME_BASE, frame=r.index, compass=r.compass,
                   linear_acceleration=pb.Vector3(x=r.imu_accel[0], y=r.imu_accel[1], z=r.imu_accel[2]),
                   angular_velocity=pb.Vector3(x=r.imu_gyro[0], y=r.imu_gyro[1], z=r.imu_gyro[2]))
        m.timestamp.FromNanoseconds(ns)
        self.ch_imu.log(m, ns)
        self.ch_gnss.log(fm.LocationFix(timestamp=stamp, frame_id=S.FRAME_BASE, latitude=r.latitude,
                                        longitude=r.longitude, altitude=r.altitude), log_time=ns)
        label = {1: pb.MOTION_FORWARD, -1: pb.MOTION_REVERSE, 0: pb.MOTION_STATIONARY}[int(r.motion)]
        m = pb.MotionState(frame=r.index, label=label, valid=bool(r.valid), shot=int(r.shot),
                           gear_clean=int(r.gear_clean), shift=bool(r.shift))
        m.timestamp.FromNanoseconds(ns)
        self.ch_motion.log(m, ns)
        if self.ch_bev is not None:
            self._write_bev(r, stamp, ns)
        if self.ch_future is not None:
            self._write_future(r, ns)
        for cam, (ch_img, ch_depth, ch_cal) in self.cams.items():
            self._write_camera(cam, r, stamp, ns, ch_img, ch_depth, ch_cal)
        self._check_sink()

    def _write_future(self, r: FrameRecord, ns: int) -> None:
        if r.expert_future is None:
            raise ValueError(f"frame {r.index}: an on-policy episode needs the expert's future on every frame")
        wp, motion, valid = (np.asarray(a) for a in r.expert_future)
        if wp.ndim != 2 or wp.shape[1] != 3 or motion.shape != (len(wp),) or valid.shape != (len(wp),):
            raise ValueError(f"frame {r.index}: expert future of shapes {wp.shape}, {motion.shape}, {valid.shape}")
        msg = {"frame": r.index, "waypoints": [[float(a) for a in w] for w in wp],
               "motion": [int(m) for m in motion], "valid": [bool(v) for v in valid]}
        self.ch_future.log(json.dumps(msg, sort_keys=True).encode(), log_time=ns)

    def _write_bev(self, r: FrameRecord, stamp, ns: int) -> None:
        g = self.header.bev_grid
        if r.bev is None or r.bev.shape != (g.rows, g.cols):
            raise ValueError(f"frame {r.index}: BEV raster missing or not {g.rows} x {g.cols}")
        # Grid cells run along +x of the grid pose (columns) and +y (rows); a raster whose axes form
        # a left-handed pair is flipped so that the grid pose stays a rotation.
        row_ax, col_ax = np.asarray(g.row_axis, float), np.asarray(g.col_axis, float)
        data = np.ascontiguousarray(r.bev, dtype=np.uint8)
        origin = np.asarray(g.origin, float)
        if col_ax[0] * row_ax[1] - col_ax[1] * row_ax[0] < 0:  # left-handed: flip rows
            data = data[::-1]
            origin = origin + row_ax * g.rows * g.resolution
            row_ax = -row_ax
        yaw = math.atan2(col_ax[1], col_ax[0])
        self.ch_bev.log(fm.Grid(
            timestamp=stamp, frame_id=S.FRAME_BASE,
            pose=fm.Pose(position=fm.Vector3(x=float(origin[0]), y=float(origin[1]), z=0.03), orientation=_quat_yaw(yaw)),
            column_count=g.cols, cell_size=fm.Vector2(x=g.resolution, y=g.resolution), row_stride=g.cols,
            cell_stride=1, fields=[fm.PackedElementField(name="class", offset=0, type=fm.PackedElementFieldNumericType.Uint8)],
            data=np.ascontiguousarray(data).tobytes()), log_time=ns)

    def _write_camera(self, cam, r: FrameRecord, stamp, ns, ch_img, ch_depth, ch_cal) -> None:
        cal = self.header.calibration[cam]
        frame = S.camera_frame(cam)
        bgr = r.bgr is not None and cam in r.bgr
        images = r.bgr if bgr else r.rgb
        if images is None or cam not in images or r.depth is None or cam not in r.depth:
            raise ValueError(f"frame {r.index}: camera {cam} has no image or depth")
        img, depth = images[cam], r.depth[cam]
        ok_shape = img.shape[:2] == (cal.height, cal.width) and img.ndim == 3 and img.shape[2] in ((3, 4) if bgr else (3,))
        if not ok_shape or depth.shape != (cal.height, cal.width):
            raise ValueError(f"frame {r.index}: camera {cam} image {img.shape} / depth {depth.shape} do not match "
                             f"its calibration {cal.width} x {cal.height}")
        jpeg = encode_jpeg_bgr(img, S.JPEG_QUALITY) if bgr else encode_jpeg(img, S.JPEG_QUALITY)
        ch_img.log(fm.CompressedImage(timestamp=stamp, frame_id=frame, data=jpeg, format="jpeg"), log_time=ns)
        ch_depth.log(fm.RawImage(timestamp=stamp, frame_id=frame, width=cal.width, height=cal.height, encoding="16UC1",
                                 step=2 * cal.width, data=depth_to_mm(depth).tobytes()), log_time=ns)
        _, _, K, P = self._cam_tf[cam]
        ch_cal.log(fm.CameraCalibration(timestamp=stamp, frame_id=frame, width=cal.width, height=cal.height,
                                        distortion_model="plumb_bob", D=[0.0] * 5, K=K, R=_IDENTITY9, P=P), log_time=ns)
