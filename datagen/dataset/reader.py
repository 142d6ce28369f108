"""Read one episode file: the only module that reads episodes (the model uses it).

Reads with ``mcap`` + ``mcap-protobuf-support``, CRC validation on. Opening a file checks its
integrity cheaply but completely: the MCAP magic at both ends, the footer, the summary-section
CRC, the data-section CRC (over the raw bytes, no decompression), the attachment CRC
(:mod:`datagen.dataset.mcap_integrity`), the header profile and the schema version (:func:`datagen.dataset.schema.check_compatible`). A truncated, corrupt
or foreign file raises :class:`EpisodeFormatError` with a one-line message; so does any failure
while reading it later. Frames are read in one linear pass over the file (chunk CRCs validated
again), grouped by frame: reading one topic would decompress every chunk anyway. What it returns
(:class:`FrameTable`, :class:`Frame`, :class:`ExpertFuture`) is defined in :mod:`datagen.dataset.frames`.

>>> with EpisodeReader("ep0000.mcap") as ep:          # doctest: +SKIP
...     table = ep.timeline()                          # (N,) arrays
...     for fr in ep.frames(images=True, depth=True):  # one pass over the file
...         fr.rgb["front"].shape, fr.depth["front"].dtype   # (300, 400, 3) uint8, float32 metres
"""

from __future__ import annotations

import json
import math
import os
import struct
import zlib
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from mcap.exceptions import McapError
from mcap.reader import NonSeekingReader, SeekingReader
from mcap_protobuf.decoder import DecoderFactory
from scipy.spatial.transform import Rotation

from datagen.dataset import schema as S
from datagen.dataset.frames import ExpertFuture, Frame, FrameTable
from datagen.dataset.mcap_integrity import attachment_crc_ok, check_structure
from datagen.dataset.schema import CameraCalibration, EpisodeFormatError
from parksim.config import LotConfig
from parksim.errors import UserError
from parksim.visual import PLAIN, VisualConfig

__all__ = ["EpisodeReader", "EpisodeFormatError", "FrameTable", "Frame", "CameraCalibration", "ExpertFuture"]

_LABEL_TO_MOTION = {0: 0, 1: 1, 2: -1}  # parksim.MotionLabel -> +1 / -1 / 0


def _parse_metadata(raw: dict[str, str]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in raw.items():
        if k in S.INT_KEYS:
            out[k] = int(v)
        elif k in S.FLOAT_KEYS:
            out[k] = float(v)
        elif k in S.BOOL_KEYS:
            out[k] = v == "true"
        elif k in S.JSON_KEYS:
            out[k] = json.loads(v)
        else:
            out[k] = v
    return out


class EpisodeReader:
    """An open episode file. Use as a context manager (or call :meth:`close`).

    Attributes (read at open): ``metadata`` dict (the ``episode`` record, typed: see
    ``data_schema.md``), ``scenario`` dict (parksim.scenario/1), ``num_frames``, ``topics``
    (topic -> message count), ``schema_version``, ``time_origin_ns`` (the ``log_time`` of the
    episode's t = 0: ``schema.TIME_ORIGIN_NS`` from schema 2.0, 0 in 1.x files). Every time the
    reader returns (``FrameTable.t``, ``Frame.t``) is in seconds since the episode began.
    """

    def __init__(self, path: str | os.PathLike):
        self.path = Path(path)
        self._name = self.path.name
        self._timeline: FrameTable | None = None
        self._calibration: dict[str, CameraCalibration] | None = None
        self._static: dict[str, Any] | None = None
        try:
            self._f = open(self.path, "rb")
        except OSError as e:
            raise EpisodeFormatError(f"{self._name}: cannot open: {e.strerror}") from None
        try:
            self._open()
        except EpisodeFormatError:
            self._f.close()
            raise
        except (McapError, EOFError, ValueError, KeyError, struct.error, zlib.error, UnicodeDecodeError) as e:
            self._f.close()
            raise EpisodeFormatError(f"{self._name}: corrupt episode file ({type(e).__name__}: {_one_line(e)})") from None

    def _fail(self, msg: str) -> EpisodeFormatError:
        return EpisodeFormatError(f"{self._name}: {msg}")

    # -- integrity and summary ------------------------------------------------------------------
    def _open(self) -> None:
        check_structure(self._f, self._name)
        self._f.seek(0)
        r = SeekingReader(self._f, validate_crcs=True)
        summary = self._read_summary(r)
        self._read_metadata(r)
        self.scenario = self._read_scenario(r, summary)
        self._read_topics(summary)

    def _read_summary(self, r: SeekingReader):
        """The header's profile and the summary section (kept: its statistics bound the static topics)."""
        header = r.get_header()
        if header.profile != S.PROFILE:
            raise self._fail(f"an MCAP file but not a parksim episode (profile {header.profile!r})")
        summary = r.get_summary()
        if summary is None or summary.statistics is None:
            raise self._fail("no summary statistics: not written by the parksim writer")
        self._summary = summary
        return summary

    def _read_metadata(self, r: SeekingReader) -> None:
        """The ``episode`` metadata record: schema version (checked), typed metadata, time origin."""
        md = [m for m in r.iter_metadata() if m.name == S.EPISODE_METADATA]
        if len(md) != 1:
            raise self._fail(f"expected one '{S.EPISODE_METADATA}' metadata record, found {len(md)}")
        raw = md[0].metadata
        self.schema_version = raw.get("schema_version", "")
        S.check_compatible(self.schema_version, self._name)
        self.metadata = _parse_metadata(raw)
        self.time_origin_ns = int(self.metadata.get("time_origin_ns", 0))  # 1.x files: 0

    def _read_scenario(self, r: SeekingReader, summary) -> dict[str, Any]:
        """The scenario attachment (its CRC checked)."""
        att = [a for a in summary.attachment_indexes if a.name == S.SCENARIO_ATTACHMENT]
        if len(att) != 1:
            raise self._fail(f"expected one {S.SCENARIO_ATTACHMENT} attachment, found {len(att)}")
        if not attachment_crc_ok(self._f, att[0].offset, att[0].length):
            raise self._fail("corrupt: scenario attachment CRC mismatch")
        a = next(x for x in r.iter_attachments() if x.name == S.SCENARIO_ATTACHMENT)
        return json.loads(a.data)

    def _read_topics(self, summary) -> None:
        """Message counts per topic, the frame count (checked against the metadata) and the cameras."""
        counts = summary.statistics.channel_message_counts
        self.topics = {ch.topic: counts.get(cid, 0) for cid, ch in summary.channels.items()}
        self.num_frames = int(self.topics.get(S.TOPIC_STATE, 0))
        if self.num_frames != self.metadata.get("num_frames", self.num_frames):
            raise self._fail(f"{self.num_frames} frames recorded but the metadata says {self.metadata['num_frames']}")
        self.cameras = tuple(c for c in S.CAMERAS if S.topic_image(c) in self.topics)

    def close(self) -> None:
        self._f.close()

    def __enter__(self) -> EpisodeReader:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # -- one linear pass ------------------------------------------------------------------------
    def _iter(self, topics) -> Iterator[tuple[str, int, Any]]:
        """Yield ``(topic, ns, decoded)`` in file order (= time order), validating CRCs; ``ns`` is the
        message's ``log_time`` minus ``time_origin_ns``: nanoseconds since the episode began."""
        try:
            self._f.seek(0)
            r = NonSeekingReader(self._f, validate_crcs=True, decoder_factories=[DecoderFactory()])
            last = -1
            for _, ch, msg, dec in r.iter_decoded_messages(topics=topics, log_time_order=False):
                if msg.log_time < last:
                    raise self._fail(f"messages out of time order on {ch.topic}")
                last = msg.log_time
                yield ch.topic, msg.log_time - self.time_origin_ns, dec
        except EpisodeFormatError:
            raise
        except (McapError, EOFError, ValueError, KeyError, struct.error, zlib.error) as e:
            raise self._fail(f"corrupt episode file ({type(e).__name__}: {_one_line(e)})") from None

    def expert_future(self) -> ExpertFuture | None:
        """The expert's future of every frame (on-policy episodes, ``parksim dagger``), or None when the
        episode has none (the expert's own episodes: their targets are their own future frames)."""
        if S.TOPIC_EXPERT_FUTURE not in self.topics:
            return None
        n = self.num_frames
        rows: list = [None] * n
        try:
            self._f.seek(0)
            r = NonSeekingReader(self._f, validate_crcs=True)
            for _, _ch, msg in r.iter_messages(topics=[S.TOPIC_EXPERT_FUTURE], log_time_order=False):
                d = json.loads(msg.data)
                k = int(d["frame"])
                if not 0 <= k < n or rows[k] is not None:
                    raise self._fail(f"{S.TOPIC_EXPERT_FUTURE}: frame {k} out of range or repeated")
                rows[k] = d
        except EpisodeFormatError:
            raise
        except (McapError, EOFError, ValueError, KeyError, TypeError, struct.error, zlib.error) as e:
            raise self._fail(f"corrupt {S.TOPIC_EXPERT_FUTURE} ({type(e).__name__}: {_one_line(e)})") from None
        if any(d is None for d in rows):
            raise self._fail(f"{S.TOPIC_EXPERT_FUTURE}: {sum(d is None for d in rows)} of {n} frames have no label")
        try:
            return ExpertFuture(np.array([d["waypoints"] for d in rows], np.float32).reshape(n, -1, 3),
                                np.array([d["motion"] for d in rows], np.int8),
                                np.array([d["valid"] for d in rows], bool))
        except ValueError as e:
            raise self._fail(f"{S.TOPIC_EXPERT_FUTURE}: ragged labels ({_one_line(e)})") from None

    def _read_static(self) -> dict[str, Any]:
        """Task, obstacles, calibration and the BEV layout (all logged at the first frame)."""
        if self._static is not None:
            return self._static
        topics = [S.TOPIC_TASK, S.TOPIC_OBSTACLES, S.TOPIC_TF, S.TOPIC_BEV]
        topics += [S.topic_calibration(c) for c in self.cameras]
        st: dict[str, Any] = {"calibration": {}, "obstacles": [], "task": None, "bev_grid": None}
        tf = None
        cals = {}
        t0 = None
        f = self._f
        f.seek(0)
        try:
            r = SeekingReader(f, validate_crcs=True, decoder_factories=[DecoderFactory()])
            for _, ch, msg, dec in r.iter_decoded_messages(topics=topics, ending_at=self._summary.statistics.message_start_time):
                t0 = msg.log_time if t0 is None else t0
                if ch.topic == S.TOPIC_TASK:
                    st["task"] = dec
                elif ch.topic == S.TOPIC_OBSTACLES:
                    st["obstacles"] = [_obstacle(e) for e in dec.entities]
                elif ch.topic == S.TOPIC_TF:
                    tf = dec
                elif ch.topic == S.TOPIC_BEV:
                    st["bev_grid"] = dec
                else:
                    cals[ch.topic.split("/")[2]] = dec
        except (McapError, EOFError, ValueError, KeyError, struct.error, zlib.error) as e:
            raise self._fail(f"corrupt episode file ({type(e).__name__}: {_one_line(e)})") from None
        if st["task"] is None:
            raise self._fail("no /task message")
        poses = {}
        for t in (tf.transforms if tf is not None else []):
            q = t.rotation
            T = np.eye(4)
            T[:3, :3] = Rotation.from_quat([q.x, q.y, q.z, q.w]).as_matrix()
            T[:3, 3] = [t.translation.x, t.translation.y, t.translation.z]
            poses[t.child_frame_id] = T
        for cam, c in cals.items():
            if S.camera_frame(cam) not in poses:
                raise self._fail(f"no transform base_link -> {S.camera_frame(cam)}")
            st["calibration"][cam] = CameraCalibration(int(c.width), int(c.height), np.array(c.K, float).reshape(3, 3),
                                                       poses[S.camera_frame(cam)])
        self._static = st
        return st

    # -- public API -----------------------------------------------------------------------------
    @property
    def calibration(self) -> dict[str, CameraCalibration]:
        """Camera name -> :class:`CameraCalibration` (empty for an episode recorded without images)."""
        return dict(self._read_static()["calibration"])

    @property
    def task(self) -> dict[str, Any]:
        """The ``/task`` message as a dict: slot, spawn, seed, start/goal/slot poses, slot corners (4, 2)..."""
        t = self._read_static()["task"]
        d = {k: getattr(t, k) for k in ("episode_id", "task_id", "slot", "slot_name", "spawn", "seed", "reverse_in",
                                         "driver", "slot_width", "slot_depth", "shots", "valid_start", "valid_end",
                                         "split")}
        for k in ("start", "goal", "slot_pose"):
            p = getattr(t, k)
            d[k] = np.array([p.x, p.y, p.yaw])
        d["slot_corners"] = np.array([[p.x, p.y] for p in t.slot_corners])
        return d

    @property
    def obstacles(self) -> list[dict[str, Any]]:
        """Static obstacles from ``/scene/obstacles``: id, kind, model, x, y, yaw (box centre, map),
        length, width, height [m]."""
        return list(self._read_static()["obstacles"])

    @property
    def bev_grid(self) -> dict[str, Any] | None:
        """The BEV layout as written (Foxglove Grid convention: cell (row, col) of the raster lies at
        ``origin + (col + 0.5) * res * x_axis + (row + 0.5) * res * y_axis`` in ``base_link``), or ``None``."""
        g = self._read_static()["bev_grid"]
        if g is None:
            return None
        q = g.pose.orientation
        yaw = 2 * math.atan2(q.z, q.w)
        return {"rows": len(g.data) // g.row_stride, "cols": g.column_count, "resolution": g.cell_size.x,
                "origin": (g.pose.position.x, g.pose.position.y), "x_axis": (math.cos(yaw), math.sin(yaw)),
                "y_axis": (-math.sin(yaw), math.cos(yaw)), "frame_id": g.frame_id}

    def timeline(self) -> FrameTable:
        """Every frame's ego signals and labels (one pass over the small topics; cached)."""
        if self._timeline is not None:
            return self._timeline
        n = self.num_frames
        a = {k: np.zeros(n) for k in ("t", "speed", "accel", "throttle", "brake", "steer", "steer_command", "yaw_rate",
                                      "clearance", "compass")}
        pose = np.zeros((n, 3))
        ints = {k: np.zeros(n, np.int8) for k in ("gear", "gear_command", "motion", "gear_clean")}
        shot = np.zeros(n, np.int16)
        valid = np.zeros(n, bool)
        shift = np.zeros(n, bool)
        imu_a, imu_g, latlon = np.zeros((n, 3)), np.zeros((n, 3)), np.zeros((n, 2))
        seen = {k: 0 for k in (S.TOPIC_STATE, S.TOPIC_CHASSIS, S.TOPIC_MOTION, S.TOPIC_IMU, S.TOPIC_GNSS)}
        times: list[int] = []
        for topic, ns, m in self._iter(list(seen)):
            seen[topic] += 1
            if topic == S.TOPIC_STATE:
                i = self._index(m.frame, n)
                times.append(ns)
                a["t"][i] = ns * 1e-9
                pose[i] = (m.x, m.y, m.yaw)
                a["yaw_rate"][i], a["clearance"][i] = m.yaw_rate, m.clearance
            elif topic == S.TOPIC_CHASSIS:
                i = self._index(m.frame, n)
                a["speed"][i], a["accel"][i], a["throttle"][i], a["brake"][i] = m.speed, m.accel, m.throttle, m.brake
                a["steer"][i], a["steer_command"][i] = m.steer, m.steer_command
                ints["gear"][i], ints["gear_command"][i] = m.gear, m.gear_command
            elif topic == S.TOPIC_MOTION:
                i = self._index(m.frame, n)
                ints["motion"][i] = _LABEL_TO_MOTION[m.label]
                valid[i], shot[i], ints["gear_clean"][i], shift[i] = m.valid, m.shot, m.gear_clean, m.shift
            elif topic == S.TOPIC_IMU:
                i = self._index(m.frame, n)
                la, av = m.linear_acceleration, m.angular_velocity
                imu_a[i], imu_g[i], a["compass"][i] = (la.x, la.y, la.z), (av.x, av.y, av.z), m.compass
            else:
                latlon[seen[topic] - 1] = (m.latitude, m.longitude)
        if any(c != n for c in seen.values()) or times != sorted(set(times)):
            raise self._fail(f"per-frame topics disagree on the frame count ({seen}, expected {n})")
        self._timeline = FrameTable(
            t=a["t"], pose=pose, speed=a["speed"], accel=a["accel"], throttle=a["throttle"], brake=a["brake"],
            steer=a["steer"], gear=ints["gear"], motion=ints["motion"], valid=valid, index=np.arange(n),
            steer_command=a["steer_command"], gear_command=ints["gear_command"], yaw_rate=a["yaw_rate"],
            clearance=a["clearance"], shot=shot, gear_clean=ints["gear_clean"], shift=shift, imu_accel=imu_a,
            imu_gyro=imu_g, compass=a["compass"], latlon=latlon)
        return self._timeline

    def _index(self, i: int, n: int) -> int:
        if not 0 <= i < n:
            raise self._fail(f"frame index {i} outside 0-{n - 1}")
        return int(i)

    def frames(self, images: bool = True, depth: bool = True, bev: bool = False) -> Iterator[Frame]:
        """Iterate the frames in order, in one pass over the file. ``images``/``depth``/``bev``
        choose what is decoded; an episode without cameras yields empty ``rgb``/``depth`` dicts."""
        topics = [S.TOPIC_STATE]
        if images:
            topics += [S.topic_image(c) for c in self.cameras]
        if depth:
            topics += [S.topic_depth(c) for c in self.cameras]
        if bev and S.TOPIC_BEV in self.topics:
            topics.append(S.TOPIC_BEV)
        cur: dict[str, Any] | None = None
        count = 0
        for topic, ns, m in self._iter(topics):
            if cur is not None and ns != cur["ns"]:
                yield self._finish(cur, images, depth, bev)
                count += 1
                cur = None
            if cur is None:
                cur = {"ns": ns, "index": None, "rgb": {}, "depth": {}, "bev": None}
            if topic == S.TOPIC_STATE:
                cur["index"] = int(m.frame)
            elif topic == S.TOPIC_BEV:
                cur["bev"] = self._bev_raster(m)
            else:
                cam = topic.split("/")[2]
                if topic.endswith("/image"):
                    img = cv2.imdecode(np.frombuffer(m.data, np.uint8), cv2.IMREAD_COLOR)
                    if img is None:
                        raise self._fail(f"frame at t={ns * 1e-9:.3f} s: undecodable JPEG on {topic}")
                    cur["rgb"][cam] = cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
                else:
                    if m.encoding != "16UC1" or len(m.data) != m.width * m.height * 2:
                        raise self._fail(f"{topic}: expected 16UC1 depth of {m.width} x {m.height}")
                    mm = np.frombuffer(m.data, "<u2").reshape(m.height, m.width)
                    cur["depth"][cam] = mm.astype(np.float32) / np.float32(S.DEPTH_SCALE)
        if cur is not None:
            yield self._finish(cur, images, depth, bev)
            count += 1
        if count != self.num_frames:
            raise self._fail(f"read {count} frames, expected {self.num_frames}")

    def _bev_raster(self, g) -> np.ndarray:
        """A ``/bev`` Grid back in :func:`parksim.render.bev_raster`'s layout (row 0 front, column 0 left)."""
        q = g.pose.orientation
        if abs(2 * math.atan2(q.z, q.w) + math.pi / 2) > 1e-6 or g.cell_stride != 1 or g.row_stride != g.column_count:
            raise self._fail("unsupported /bev grid layout")
        return np.frombuffer(g.data, np.uint8).reshape(-1, g.column_count)[::-1].copy()

    def _finish(self, cur, images, depth, bev) -> Frame:
        if cur["index"] is None:
            raise self._fail(f"messages at t={cur['ns'] * 1e-9:.3f} s without an ego state")
        want = len(self.cameras)
        if (images and len(cur["rgb"]) != want) or (depth and len(cur["depth"]) != want):
            raise self._fail(f"frame {cur['index']}: missing camera images")
        return Frame(cur["index"], cur["ns"] * 1e-9, cur["rgb"], cur["depth"], cur["bev"] if bev else None)

    def lot(self) -> LotConfig:
        """The episode's layout: the metadata's ``lot`` (schema 2.2), else the lot of the ``SimConfig`` in
        ``config.sim`` (2.0 and 2.1 files), else the default lot (``town04_opt``)."""
        d = self.metadata.get("lot")
        if d is None:
            d = (self.metadata.get("config") or {}).get("sim", {}).get("lot")
        if d is None:
            return LotConfig()
        try:
            return LotConfig(**d)
        except (TypeError, ValueError) as e:
            raise self._fail(f"metadata 'lot' is not a layout ({_one_line(e)})") from None

    def visual(self) -> VisualConfig:
        """The look the cameras drew the episode with: the metadata's ``visual`` (schema 2.3), else ``plain``
        (older files, all drawn with the renderer's reference look)."""
        d = self.metadata.get("visual")
        if d is None:
            return PLAIN
        try:
            return VisualConfig.from_dict(d)
        except (TypeError, ValueError, AttributeError, UserError) as e:
            raise self._fail(f"metadata 'visual' is not a look ({_one_line(e)})") from None

    def summary(self) -> dict[str, Any]:
        """A plain dict of the episode's facts (for ``parksim replay --summary``)."""
        tl = self.timeline()
        md = self.metadata
        lot = self.lot()
        return {"file": str(self.path), "bytes": self.path.stat().st_size, "schema_version": self.schema_version,
                **{k: md.get(k) for k in ("episode_id", "task", "slot", "spawn", "seed", "driver", "shots", "split",
                                          "outcome", "code_version", "rendered")},
                "lot": lot.name, "lot_kind": lot.kind, "visual": self.visual().name,
                "num_frames": self.num_frames, "duration_s": float(tl.t[-1] - tl.t[0]) if len(tl) else 0.0,
                "valid_frames": int(tl.valid.sum()), "cameras": list(self.cameras),
                "gear_shifts": int(tl.shift.sum()), "topics": dict(sorted(self.topics.items()))}


def _obstacle(e) -> dict[str, Any]:
    kv = {p.key: p.value for p in e.metadata}
    c = e.cubes[0]
    q = c.pose.orientation
    return {"id": e.id, "kind": kv.get("kind", ""), "model": kv.get("model", ""), "x": c.pose.position.x,
            "y": c.pose.position.y, "yaw": 2 * math.atan2(q.z, q.w), "length": c.size.x, "width": c.size.y,
            "height": c.size.z}


def _one_line(e: BaseException) -> str:
    s = " ".join(str(e).split())
    return s[:160]
