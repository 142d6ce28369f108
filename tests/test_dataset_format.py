"""Episode files: a written episode reads back whole; truncated, corrupt and foreign files are refused."""

import json
import math

import numpy as np
import pytest

from datagen.dataset import schema as S
from datagen.dataset.proto import parksim_episode_pb2 as pb
from datagen.dataset.reader import EpisodeFormatError, EpisodeReader
from datagen.dataset.writer import BevGrid, EpisodeHeader, EpisodeWriter, FrameRecord, ObstacleBox
from parksim.render.rig import e2e_parking_rig
from parksim.tasks import Task, make_scene, scenario_dict

N = 12


def _header(scene, cameras=True, **md):
    rig = e2e_parking_rig(scene.config.vehicle)
    cal = {c.name: S.CameraCalibration(c.width, c.height, c.K, c.T_base_cam) for c in rig} if cameras else None
    s = scene.slot
    task = pb.Task(episode_id="ep0000", task_id="T3_J16_S0", slot="3", slot_name=s.name, spawn=16, seed=0,
                   reverse_in=True, driver="test", start=pb.Pose2D(x=scene.start.x, y=scene.start.y, yaw=scene.start.yaw),
                   goal=pb.Pose2D(x=scene.goal.x, y=scene.goal.y, yaw=scene.goal.yaw),
                   slot_pose=pb.Pose2D(x=s.x, y=s.y, yaw=s.yaw), slot_width=s.width, slot_depth=s.depth,
                   slot_corners=[pb.Point2(x=float(a), y=float(b)) for a, b in s.corners()], shots=2, valid_start=1,
                   valid_end=N - 2, split="train")
    obs = [ObstacleBox(o.id, o.kind, o.model, o.x, o.y, o.yaw, o.length, o.width, o.height, o.color) for o in scene.obstacles]
    bev = BevGrid(20, 20, 0.5, (5.0, 5.0), (-1.0, 0.0), (0.0, -1.0), ("none", "drivable", "vehicle", "target_slot"))
    meta = {"episode_id": "ep0000", "task": "T3_J16_S0", "slot": "3", "spawn": 16, "seed": 0, "driver": "test",
            "shots": 2, "config": scene.config.to_dict(), "code_version": S.code_version(), "split": "train",
            "rendered": cameras, "record_hz": 5.0, **md}
    v = scene.config.vehicle
    return EpisodeHeader(meta, scenario_dict(scene), task, obs, (v.center_offset, v.length, v.width, v.height), cal, bev)


def _frames(scene, cameras=True):
    rng = np.random.default_rng(1)
    out = []
    for i in range(N):
        x, y, yaw = scene.start.x + 0.3 * i, scene.start.y, scene.start.yaw + 0.01 * i
        rgb = depth = None
        if cameras:
            rgb = {c: np.full((300, 400, 3), 20 * i, np.uint8) + rng.integers(0, 3, (300, 400, 3), dtype=np.uint8)
                   for c in S.CAMERAS}
            depth = {c: np.tile(np.linspace(0.5, 70.0, 400, dtype=np.float32), (300, 1)) for c in S.CAMERAS}
            depth["front"][:40] = np.inf
        v = 0.6 if i < 6 else -0.4
        out.append(FrameRecord(i, 0.2 * i, x, y, yaw, v, 0.1, 0.05 * i, 0.02, 3 if i < 6 else 1, 0.4, 0.3, 0.0,
                               0.1, 3 if i < 6 else 1, (0.1, 0.0, 9.8), (0.0, 0.0, 0.02), 1.0, 48.1, 11.5, 520.0,
                               1 if i < 6 else -1, 1 <= i <= N - 2, (1 if i < 6 else 2) if 1 <= i <= N - 2 else 0,
                               3 if i < 6 else 1, i == 6, rgb, depth, np.full((20, 20), i % 4, np.uint8)))
    return out


@pytest.fixture(scope="module")
def scene():
    return make_scene(Task("3", 16, 0))


@pytest.fixture(scope="module")
def episode(tmp_path_factory, scene):
    path = tmp_path_factory.mktemp("ep") / "ep0000.mcap"
    with EpisodeWriter(path, _header(scene)) as w:
        for r in _frames(scene):
            w.write_frame(r)
    return path


@pytest.fixture(scope="module")
def small(tmp_path_factory, scene):
    path = tmp_path_factory.mktemp("small") / "small.mcap"
    with EpisodeWriter(path, _header(scene, cameras=False)) as w:
        for r in _frames(scene, cameras=False):
            w.write_frame(r)
    return path


def test_every_topic_and_frame_reads_back(episode, scene):
    with EpisodeReader(episode) as ep:
        assert ep.num_frames == N
        expect = set(S.PER_FRAME_TOPICS) | set(S.CAMERA_TOPICS) | set(S.STATIC_TOPICS) | {S.TOPIC_BEV}
        assert set(ep.topics) == expect
        for t, n in ep.topics.items():
            assert n == (1 if t in S.STATIC_TOPICS else N), t
        md = ep.metadata
        assert md["schema_version"] == S.SCHEMA_VERSION and md["shots"] == 2 and md["spawn"] == 16
        assert md["config"] == scene.config.to_dict() and md["num_frames"] == N and md["rendered"] is True
        assert ep.scenario == json.loads(json.dumps(scenario_dict(scene)))
        tl = ep.timeline()
        assert np.allclose(tl.t, 0.2 * np.arange(N))
        assert np.allclose(tl.pose[:, 0], scene.start.x + 0.3 * np.arange(N))
        assert list(tl.motion) == [1] * 6 + [-1] * (N - 6) and tl.motion.dtype == np.int8
        assert tl.valid.sum() == N - 2 and not tl.valid[0]
        assert list(tl.gear[:6]) == [3] * 6 and tl.shift.sum() == 1
        assert np.allclose(tl.imu_accel[:, 2], 9.8) and np.allclose(tl.latlon, [48.1, 11.5])
        frames = list(ep.frames(bev=True))
        assert [f.index for f in frames] == list(range(N))
        f = frames[5]
        assert set(f.rgb) == set(S.CAMERAS) and f.rgb["left"].shape == (300, 400, 3) and f.rgb["left"].dtype == np.uint8
        assert abs(int(f.rgb["left"].mean()) - 101) <= 2  # JPEG of a flat image
        d = f.depth["front"]
        assert d.dtype == np.float32 and d.shape == (300, 400)
        assert (d[:40] == 0).all()  # sky: no return
        ref = np.linspace(0.5, 70.0, 400)
        ok = ref <= 65.535
        assert np.abs(d[100, ok] - ref[ok]).max() <= 0.0005 + 1e-5 and (d[100, ~ok] == 0).all()
        assert (f.bev == 1).all() and f.bev.shape == (20, 20)


def test_calibration_and_scene_round_trip(episode, scene):
    rig = e2e_parking_rig(scene.config.vehicle)
    with EpisodeReader(episode) as ep:
        cal = ep.calibration
        assert set(cal) == {"front", "left", "right", "rear"}
        for cam in rig:
            c = cal[cam.name]
            assert (c.width, c.height) == (400, 300)
            assert np.allclose(c.K, cam.K) and np.allclose(c.T_base_cam, cam.T_base_cam, atol=1e-9)
        obs = {o["id"]: o for o in ep.obstacles}
        assert len(obs) == len(scene.obstacles)
        for o in scene.obstacles:
            r = obs[o.id]
            assert r["kind"] == o.kind and math.isclose(r["length"], o.length) and math.isclose(r["x"], o.x)
            assert abs(math.remainder(r["yaw"] - o.yaw, 2 * math.pi)) < 1e-9
        t = ep.task
        assert t["slot"] == "3" and np.allclose(t["slot_corners"], scene.slot.corners())
        assert np.allclose(t["goal"], scene.goal.as_array())


def test_no_render_episode_has_no_cameras(small):
    with EpisodeReader(small) as ep:
        assert ep.cameras == () and ep.calibration == {}
        assert not any(t.startswith("/camera/") for t in ep.topics)
        frames = list(ep.frames())
        assert len(frames) == N and frames[0].rgb == {} and frames[0].depth == {}


def test_truncated_files_are_refused(episode, tmp_path):
    data = episode.read_bytes()
    for n in (0, 7, 100, len(data) // 3, len(data) - 100, len(data) - 1):
        p = tmp_path / f"cut{n}.mcap"
        p.write_bytes(data[:n])
        with pytest.raises(EpisodeFormatError) as e:
            with EpisodeReader(p) as ep:
                list(ep.frames())
        assert "\n" not in str(e.value) and p.name in str(e.value)


def test_every_flipped_byte_is_refused(small, tmp_path):
    """Flip one byte anywhere (sampled evenly plus the first and last 64 bytes): never accepted."""
    data = small.read_bytes()
    n = len(data)
    positions = sorted(set(range(64)) | set(range(n - 64, n)) | set(np.linspace(0, n - 1, 300).astype(int).tolist()))
    p = tmp_path / "flip.mcap"
    for i in positions:
        b = bytearray(data)
        b[i] ^= 0x10
        p.write_bytes(bytes(b))
        with pytest.raises(EpisodeFormatError):
            with EpisodeReader(p) as ep:
                ep.timeline()
                list(ep.frames())


def test_flipped_byte_in_image_data_is_refused(episode, tmp_path):
    data = bytearray(episode.read_bytes())
    data[len(data) // 2] ^= 0xFF  # deep inside a compressed chunk of camera data
    p = tmp_path / "flip.mcap"
    p.write_bytes(bytes(data))
    with pytest.raises(EpisodeFormatError, match="CRC"):
        EpisodeReader(p)


def test_foreign_files_are_refused(tmp_path):
    p = tmp_path / "noise.mcap"
    p.write_bytes(np.random.default_rng(0).bytes(5000))
    with pytest.raises(EpisodeFormatError, match="not an MCAP file"):
        EpisodeReader(p)
    from mcap.writer import Writer

    q = tmp_path / "other.mcap"
    with open(q, "wb") as f:
        w = Writer(f)
        w.start(profile="ros2", library="test")
        w.finish()
    with pytest.raises(EpisodeFormatError, match="not a parksim episode"):
        EpisodeReader(q)
    with pytest.raises(EpisodeFormatError, match="cannot open"):
        EpisodeReader(tmp_path / "missing.mcap")


def test_incompatible_major_version_is_refused(scene, tmp_path):
    path = tmp_path / "future.mcap"
    with EpisodeWriter(path, _header(scene, cameras=False, schema_version="99.0.0")) as w:
        for r in _frames(scene, cameras=False)[:2]:
            w.write_frame(r)
    with pytest.raises(EpisodeFormatError, match="99.0.0.*upgrade parksim"):
        EpisodeReader(path)


def test_writer_is_atomic(scene, tmp_path):
    path = tmp_path / "ep.mcap"
    frames = _frames(scene, cameras=False)
    with pytest.raises(RuntimeError):
        with EpisodeWriter(path, _header(scene, cameras=False)) as w:
            w.write_frame(frames[0])
            assert not path.exists() and path.with_name("ep.mcap.tmp").exists()
            raise RuntimeError("simulated failure mid-episode")
    assert list(tmp_path.iterdir()) == []
    with pytest.raises(ValueError, match="not after"):
        with EpisodeWriter(path, _header(scene, cameras=False)) as w:
            w.write_frame(frames[0])
            w.write_frame(frames[0])
    assert list(tmp_path.iterdir()) == []


def test_log_time_is_the_fixed_origin_plus_sim_time_in_order(episode):
    from mcap.reader import make_reader

    with open(episode, "rb") as f:
        r = make_reader(f, validate_crcs=True)
        times = [m.log_time for _, _, m in r.iter_messages(log_time_order=False)]
    t0 = S.TIME_ORIGIN_NS
    assert t0 == 1_735_689_600_000_000_000  # 2025-01-01T00:00:00Z: never 0, never the wall clock
    assert times == sorted(times) and times[0] == t0 and times[-1] == t0 + int(round(0.2 * (N - 1) * 1e9))
    with EpisodeReader(episode) as ep:
        assert ep.time_origin_ns == t0 and ep.metadata["time_origin_ns"] == t0
        assert np.allclose(ep.timeline().t, 0.2 * np.arange(N))  # seconds since the episode began
        assert [f.t for f in ep.frames(images=False, depth=False)] == pytest.approx(list(0.2 * np.arange(N)))


def test_schema_1_files_with_log_times_from_0_still_read(scene, tmp_path, monkeypatch):
    """A 1.x file (first frame at log time 0, no ``time_origin_ns``) reads with the same times."""
    import datagen.dataset.writer as W

    strings = W.metadata_strings
    monkeypatch.setattr(W.S, "TIME_ORIGIN_NS", 0)
    monkeypatch.setattr(W, "metadata_strings", lambda md: {k: v for k, v in strings(md).items() if k != "time_origin_ns"})
    path = tmp_path / "old.mcap"
    with EpisodeWriter(path, _header(scene, cameras=False, schema_version="1.0.0")) as w:
        for r in _frames(scene, cameras=False):
            w.write_frame(r)
    monkeypatch.undo()
    with EpisodeReader(path) as ep:
        assert ep.schema_version == "1.0.0" and ep.time_origin_ns == 0 and "time_origin_ns" not in ep.metadata
        assert np.allclose(ep.timeline().t, 0.2 * np.arange(N))


def test_the_layout_is_in_the_metadata_and_2_1_files_still_read(tmp_path):
    """Schema 2.2: the metadata's ``lot`` is the episode's ``LotConfig``; a 2.1 file (the same writer, without
    the key) reads with the layout of its ``config.sim.lot``, and one without either with the default lot."""
    from parksim.config import LotConfig
    from parksim.tasks import task_scene

    par = task_scene("2", 16, 0, "parallel")
    new, old, bare = tmp_path / "new.mcap", tmp_path / "old.mcap", tmp_path / "bare.mcap"
    for path, md in ((new, {"lot": par.lot.config.to_dict()}), (old, {"schema_version": "2.1.0", "config": {"sim": par.config.to_dict()}}),
                     (bare, {"schema_version": "2.0.0", "config": {"sim_preset": "default"}})):
        with EpisodeWriter(path, _header(par, cameras=False, **md)) as w:
            for r in _frames(par, cameras=False)[:3]:
                w.write_frame(r)
    with EpisodeReader(new) as ep:
        assert ep.schema_version == S.SCHEMA_VERSION and "lot" in S.METADATA_KEYS
        assert ep.metadata["lot"]["kind"] == "parallel" and ep.lot() == par.lot.config
        assert (ep.summary()["lot"], ep.summary()["lot_kind"]) == ("parallel", "parallel")
    with EpisodeReader(old) as ep:
        assert ep.schema_version == "2.1.0" and "lot" not in ep.metadata and ep.lot() == par.lot.config
    with EpisodeReader(bare) as ep:
        assert ep.lot() == LotConfig() and ep.summary()["lot"] == "town04_opt"


def test_the_look_is_in_the_metadata_and_2_2_files_read_plain(scene, tmp_path):
    """Schema 2.3: the metadata's ``visual`` is the episode's ``VisualConfig`` (every field, exactly); a 2.2
    file (no such key) reads as ``plain``; a ``visual`` that is not a look is a one-line format error."""
    from datagen.dataset.schema import EpisodeFormatError
    from parksim.tasks import task_scene
    from parksim.visual import PLAIN

    varied = task_scene("3", 16, 7, visual="varied").visual
    assert varied.name == "varied" and varied != PLAIN
    new, old, bad = tmp_path / "new.mcap", tmp_path / "old.mcap", tmp_path / "bad.mcap"
    for path, md in ((new, {"visual": varied.to_dict()}), (old, {"schema_version": "2.2.0"}),
                     (bad, {"visual": {**varied.to_dict(), "sun_elevation": -1.0}})):
        with EpisodeWriter(path, _header(scene, cameras=False, **md)) as w:
            for r in _frames(scene, cameras=False)[:3]:
                w.write_frame(r)
    with EpisodeReader(new) as ep:
        assert ep.schema_version == S.SCHEMA_VERSION == "2.4.0" and "visual" in S.METADATA_KEYS
        assert ep.visual() == varied and ep.summary()["visual"] == "varied"
    with EpisodeReader(old) as ep:
        assert ep.schema_version == "2.2.0" and "visual" not in ep.metadata
        assert ep.visual() == PLAIN and ep.summary()["visual"] == "plain"
    with EpisodeReader(bad) as ep, pytest.raises(EpisodeFormatError, match="sun_elevation") as e:
        ep.visual()
    assert "\n" not in str(e.value) and "bad.mcap" in str(e.value)


def test_replay_video_is_h264(episode, tmp_path):
    pytest.importorskip("av")
    from datagen.dataset.replay import replay
    from parksim.video import probe

    info = probe(replay(str(episode), str(tmp_path / "replay.mp4")))
    assert info["codec"] == "h264" and info["pix_fmt"] == "yuv420p" and info["frames"] == N
    assert info["fps"] == pytest.approx(5.0)


def test_replay_writes_to_the_working_directory_by_default(small, tmp_path, monkeypatch, capsys):
    """Without --out / --png the video and the still go to the current directory, named after the
    episode, and nothing is written beside the episode (a dataset's episodes/ holds episodes only);
    a bad episode is still a one-line error (exit 2) that writes nothing."""
    from importlib.metadata import EntryPoint

    import parksim.cli

    eps = [EntryPoint("replay", "datagen.generation.cli:register_replay", "parksim.commands")]
    monkeypatch.setattr(parksim.cli, "entry_points", lambda group: eps if group == "parksim.commands" else [])
    cwd = tmp_path / "cwd"
    cwd.mkdir()
    monkeypatch.chdir(cwd)
    before = sorted(small.parent.iterdir())
    assert parksim.cli.main(["replay", str(small)]) == 0
    assert parksim.cli.main(["replay", str(small), "--frame", "3"]) == 0
    video, still = cwd / f"{small.stem}.mp4", cwd / f"{small.stem}_frame3.png"
    assert capsys.readouterr().out.split() == ["wrote", str(video), "wrote", str(still)]
    assert video.stat().st_size > 0 and still.stat().st_size > 0
    assert sorted(small.parent.iterdir()) == before
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"not an episode" * 10)
    assert parksim.cli.main(["replay", str(bad)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("parksim: error: bad.mcap:") and "\n" not in err
    assert sorted(p.name for p in cwd.iterdir()) == sorted([video.name, still.name])


def _node_lint(paths) -> list[dict] | None:
    """Run scripts/mcap_lint.js (TypeScript @mcap/core, what Foxglove uses) on ``paths``; None when
    node or its modules are missing (``npm install --prefix DIR @mcap/core fzstd protobufjs``, then
    ``MCAP_LINT_NODE_MODULES=DIR/node_modules``; default /tmp/mcaplint/node_modules)."""
    import os
    import shutil
    import subprocess
    from pathlib import Path

    node = shutil.which("node")
    modules = os.environ.get("MCAP_LINT_NODE_MODULES", "/tmp/mcaplint/node_modules")
    if node is None or not all((Path(modules) / m).is_dir() for m in ("@mcap/core", "fzstd", "protobufjs")):
        return None
    script = Path(__file__).resolve().parents[1] / "scripts" / "mcap_lint.js"
    r = subprocess.run([node, str(script), *map(str, paths)], capture_output=True, text=True, timeout=300,
                       env=dict(os.environ, NODE_PATH=modules))
    assert r.returncode in (0, 1), r.stderr
    return [json.loads(line) for line in r.stdout.splitlines()]


def test_an_independent_reader_finds_no_error_and_no_warning(episode, small, scene, tmp_path, monkeypatch):
    res = _node_lint([episode, small])
    if res is None:
        pytest.skip("node with @mcap/core, fzstd and protobufjs is not installed (see _node_lint)")
    for r in res:
        assert r["errors"] == [] and r["warnings"] == [], r
        assert r["messages"] > 0
    # the lint can fail: a flipped byte in a chunk, and schema 1's log times from 0
    data = bytearray(episode.read_bytes())
    data[len(data) // 3] ^= 0xFF
    (tmp_path / "flipped.mcap").write_bytes(bytes(data))
    import datagen.dataset.writer as W

    monkeypatch.setattr(W.S, "TIME_ORIGIN_NS", 0)
    with EpisodeWriter(tmp_path / "zero.mcap", _header(scene, cameras=False)) as w:
        for r in _frames(scene, cameras=False):
            w.write_frame(r)
    flipped, zero = _node_lint([tmp_path / "flipped.mcap", tmp_path / "zero.mcap"])
    assert flipped["errors"]
    assert zero["errors"] == [] and "/ego/state: a message has log time 0" in zero["warnings"]
    assert "/ego/state: timestamp is 0" in zero["warnings"]
