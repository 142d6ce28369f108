"""data_schema.md against the code and a freshly generated episode, read with generic readers (``mcap``,
protobuf, json) as well as the project's reader, so that the document cannot drift from the files.

The episode is one raw task of ``parksim generate --seed 3`` (raw index 11: slot 3, spawn 32, the
``shunter`` driver, 3 shots), driven and written by the generation's own job functions without cameras
(about a second)."""

import json
import math
import re
from dataclasses import asdict
from pathlib import Path

import numpy as np
import pytest
from google.protobuf import json_format
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

from datagen.dataset import filtering as F
from datagen.dataset import recording as R
from datagen.dataset import schema as S
from datagen.dataset.proto import parksim_episode_pb2 as pb
from datagen.dataset.reader import EpisodeReader
from datagen.driving.episode import run_episode
from datagen.generation import job
from datagen.generation.generate import MANIFEST_FIELDS, raw_spec
from parksim.config import SimConfig, VehicleConfig
from parksim.render.rig import CAMERA_NAMES, e2e_parking_rig
from parksim.tasks import Task, make_scene

ROOT = Path(__file__).resolve().parent.parent
DOC = (ROOT / "data_schema.md").read_text()
MASTER_SEED, RAW_INDEX, EPISODE_INDEX = 3, 11, 1


# ------------------------------------------------------------------------------------------------ the document
def _section(heading: str) -> str:
    """The text under the Markdown heading ``heading`` (exact, without the #s) up to the next heading."""
    m = re.search(rf"^#+ {re.escape(heading)}\n(.*?)(?=^#+ |\Z)", DOC, re.M | re.S)
    assert m, f"data_schema.md has no heading {heading!r}"
    return m.group(1)


def _rows(heading: str) -> list[list[str]]:
    """The body rows of the first table under ``heading``, cells stripped (escaped pipes kept in a cell)."""
    rows = []
    for line in _section(heading).splitlines():
        if not line.startswith("|"):
            if rows:
                break
            continue
        cells = [c.strip() for c in re.split(r"(?<!\\)\|", line.strip())[1:-1]]
        if set("".join(cells)) <= set("-: "):
            continue
        rows.append(cells)
    assert len(rows) > 1, f"no table under {heading!r}"
    return rows[1:]  # without the header row


def _names(cell: str) -> list[str]:
    """The backticked names of a table cell, e.g. "`slot`, `spawn`" -> ["slot", "spawn"]."""
    return re.findall(r"`([^`]+)`", cell)


def _first_column(heading: str) -> list[str]:
    return [n for row in _rows(heading) for n in _names(row[0])]


# ------------------------------------------------------------------------------------------------ the episode
@pytest.fixture(scope="module")
def generated(tmp_path_factory):
    """``(path, row, stats, res)``: the written episode, its phase-1 row (a dict), the slice statistics and the
    physics-rate drive (:class:`datagen.driving.episode.EpisodeResult`)."""
    spec = raw_spec(RAW_INDEX, MASTER_SEED, job.driver_names())
    cfg = job.JobConfig(render=False, n_tasks=2, master_seed=MASTER_SEED)
    scene = make_scene(Task(spec.slot, spec.spawn, spec.seed), SimConfig.preset(cfg.sim_preset))
    res = run_episode(scene, spec.driver, spec.driver_seed, ep=cfg.episode)
    assert res.success, res.reason
    row = job.summarize(spec, scene, res, cfg).to_dict()
    steps = R.frame_steps(len(res.t), scene.config.physics_hz, cfg.record_hz)
    stats = R.slice_stats(res.t, res.state[:, :2], res.state[:, 3], np.concatenate([[0.0], res.controls[:-1, 0]]),
                          res.gear, steps)
    out = tmp_path_factory.mktemp("doc") / "episodes"
    path = out / S.episode_name(EPISODE_INDEX, spec.slot, spec.spawn, spec.seed, spec.driver)
    espec = job.EpisodeSpec(spec, f"ep{EPISODE_INDEX:04d}", F.split_of(spec.slot, spec.spawn), str(path), dict(row))
    result = job.write_episode(espec, cfg, job.frame_data(res, cfg, scene.config.physics_hz))
    assert not result.error, result.error
    return path, row, stats, res


def _generic(path: Path) -> dict:
    """The episode read with ``mcap`` + ``mcap-protobuf-support`` only: metadata strings, channels and the
    decoded messages by topic (no images: none were rendered)."""
    out: dict = {"messages": {}}
    with open(path, "rb") as f:
        r = make_reader(f, validate_crcs=True, decoder_factories=[DecoderFactory()])
        out["header"] = r.get_header()
        summary = r.get_summary()
        out["channels"] = {ch.topic: (summary.schemas[ch.schema_id], ch) for ch in summary.channels.values()}
        out["metadata"] = {m.name: m.metadata for m in r.iter_metadata()}
        for _, ch, msg, dec in r.iter_decoded_messages(log_time_order=False):
            out["messages"].setdefault(ch.topic, []).append((msg, dec))
    return out


@pytest.fixture(scope="module")
def generic(generated):
    return _generic(generated[0])


# ------------------------------------------------------------------------------------------------ the tests
def test_file_name_pattern_is_the_writers(generated):
    fmt = re.search(r"\| file name \| `([^`]+)`", DOC).group(1)
    regex = re.search(r"As a regular expression:\s*`([^`]+)`", DOC).group(1)
    for args in [(0, "0", 0, 0, "steady"), (1, "3", 32, 3000, "shunter"), (12345, "15", 7, 12001, "pull_past")]:
        name = S.episode_name(*args)
        assert fmt.format(index=args[0], slot=args[1], spawn=args[2], seed=args[3], driver=args[4]) == name
        assert re.match(regex, name), name
    assert "`ep0001_T3_J32_S3000_shunter.mcap`" in DOC and generated[0].name == "ep0001_T3_J32_S3000_shunter.mcap"
    assert "`T{slot}_J{spawn:02d}_S{seed}`" in DOC
    assert "T{slot}_J{spawn:02d}_S{seed}".format(slot="3", spawn=2, seed=0) == S.task_id("3", 2, 0)
    for driver in job.driver_names():
        assert f"`{driver}`" in DOC and re.fullmatch(r"[a-z_]+", driver)


def test_enum_numbers_match_the_proto():
    rows = _rows("Enums")
    doc = {(_names(r[0])[0], _names(r[1])[0]): int(r[2]) for r in rows}
    proto = {(e.name, v.name): v.number for e in pb.DESCRIPTOR.enum_types_by_name.values() for v in e.values}
    assert doc == proto
    from parksim.vehicle import Gear

    assert {g.name: int(g) for g in Gear} == {"P": 0, "R": 1, "N": 2, "D": 3} == {n[5:]: v for n, v in pb.Gear.items()}


@pytest.mark.parametrize("name", ["EgoState", "Chassis", "Imu", "MotionState", "Task"])
def test_message_tables_match_the_proto(name):
    doc = [(_names(r[0])[0], int(r[1])) for r in _rows(f"`parksim.{name}`")]
    proto = [(f.name, f.number) for f in pb.DESCRIPTOR.message_types_by_name[name].fields]
    assert doc == proto


def test_small_message_tables_match_the_proto():
    doc = [(_names(r[0])[0], _names(r[1])[0], int(r[2])) for r in _rows("`parksim.Vector3`, `parksim.Point2`, `parksim.Pose2D`")]
    proto = [(m, f.name, f.number) for m in ("Vector3", "Point2", "Pose2D")
             for f in pb.DESCRIPTOR.message_types_by_name[m].fields]
    assert doc == proto


def test_per_frame_messages_carry_their_frame_index(generic):
    """``frame`` of EgoState, Chassis, Imu and MotionState is the 0-based frame; a JSON dump leaves it out at 0."""
    for topic in (S.TOPIC_STATE, S.TOPIC_CHASSIS, S.TOPIC_IMU, S.TOPIC_MOTION):
        msgs = [m for _, m in generic["messages"][topic]]
        assert [m.frame for m in msgs] == list(range(len(msgs))), topic
        assert "frame" not in json_format.MessageToDict(msgs[0]) and json_format.MessageToDict(msgs[1])["frame"] == 1
        full = json_format.MessageToDict(msgs[0], always_print_fields_with_no_presence=True)
        assert full["frame"] == 0
    motion = [m for _, m in generic["messages"][S.TOPIC_MOTION]]
    assert json_format.MessageToDict(motion[0]).get("label", "MOTION_STATIONARY") == "MOTION_STATIONARY"


def test_metadata_keys_are_documented(generated, generic):
    documented = set(_first_column("Metadata record `episode`"))
    assert set(S.METADATA_KEYS) <= documented
    md = generic["metadata"][S.EPISODE_METADATA]
    assert set(md) <= documented
    with EpisodeReader(generated[0]) as ep:
        assert ep.metadata["task"] == "T3_J32_S3000" and ep.metadata["episode_id"] == "ep0001"


def test_config_keys_are_the_documented_ones(generic):
    config = json.loads(generic["metadata"][S.EPISODE_METADATA]["config"])
    rows = {_names(r[0])[0]: r[1] for r in _rows("Metadata `config`")}
    assert list(rows) and set(rows) == set(config)
    assert set(_names(rows["sim"])) >= set(SimConfig().to_dict()) and config["sim"] == SimConfig().to_dict()
    assert set(config["episode"]) <= set(_names(rows["episode"]))
    assert config["master_seed"] == MASTER_SEED and config["raw_index"] == RAW_INDEX
    assert config["driver_seed"] == (MASTER_SEED << 20) + RAW_INDEX


def test_bev_record_keys_are_documented(generic):
    bev = json.loads(generic["metadata"][S.EPISODE_METADATA]["bev"])
    assert set(_first_column("Metadata `bev`")) == set(bev)
    assert bev["include_ego"] is False and bev["size"] == 200 and bev["resolution"] == 0.1
    assert bev["forward_offset"] == 0.0 and bev["classes"] == ["none", "drivable", "vehicle", "target_slot"]


def test_visual_record_keys_are_the_looks_fields(generated, generic):
    """``visual`` holds every field of the episode's ``VisualConfig`` (``clutter`` only where it is not 0: the
    plain look has none), each documented; the reader returns it."""
    from parksim.visual import PLAIN, VisualConfig

    visual = json.loads(generic["metadata"][S.EPISODE_METADATA]["visual"])
    assert set(_first_column("Metadata `visual`")) == set(VisualConfig.FIELDS) == set(visual) | {"clutter"}
    assert visual["name"] == "plain" and VisualConfig.from_dict(visual) == PLAIN
    with EpisodeReader(generated[0]) as ep:
        assert ep.visual() == PLAIN and ep.summary()["visual"] == "plain"
    for name in ("plain", "varied", "dusk", "overcast"):
        assert f"`{name}`" in _section("Metadata `visual`")


def test_bev_grid_cells_lie_where_the_doc_says(generated, generic):
    """Cell (row i, column j) of the Grid's data: x = forward_offset - 10 + (i + 0.5) 0.1, y = 10 - (j + 0.5) 0.1."""
    g = generic["messages"][S.TOPIC_BEV][0][1]
    assert g.frame_id == S.FRAME_BASE and g.column_count == 200 and g.row_stride == 200 and g.cell_stride == 1
    assert (g.pose.position.x, g.pose.position.y) == (-10.0, 10.0)
    assert math.degrees(2 * math.atan2(g.pose.orientation.z, g.pose.orientation.w)) == pytest.approx(-90.0)
    yaw = 2 * math.atan2(g.pose.orientation.z, g.pose.orientation.w)
    x_axis, y_axis = np.array([math.cos(yaw), math.sin(yaw)]), np.array([-math.sin(yaw), math.cos(yaw)])
    origin = np.array([g.pose.position.x, g.pose.position.y])
    for i, j in [(0, 0), (7, 150), (199, 199)]:
        centre = origin + (j + 0.5) * 0.1 * x_axis + (i + 0.5) * 0.1 * y_axis  # Foxglove's Grid convention
        assert centre == pytest.approx([-10 + (i + 0.5) * 0.1, 10 - (j + 0.5) * 0.1])
    with EpisodeReader(generated[0]) as ep:
        fr = next(iter(ep.frames(images=False, depth=False, bev=True)))
    assert np.array_equal(fr.bev, np.frombuffer(g.data, np.uint8).reshape(200, 200)[::-1])


def test_obstacle_models_and_target_slot_metadata(generic):
    obstacles = generic["messages"][S.TOPIC_OBSTACLES][0][1]
    kinds = set()
    for e in obstacles.entities:
        kv = {p.key: p.value for p in e.metadata}
        assert set(kv) == {"kind", "model"}
        kinds.add(kv["kind"])
        assert (kv["model"] != "") == (kv["kind"] == "car"), e.id
    assert kinds == {"car", "curb", "wall", "pillar"}
    task = generic["messages"][S.TOPIC_TASK][0][1]
    (target,) = generic["messages"][S.TOPIC_TARGET][0][1].entities
    assert target.id == "target_slot"
    assert {p.key: p.value for p in target.metadata} == {"slot": task.slot, "slot_name": task.slot_name}
    assert re.fullmatch(r"r\dc\d\d", task.slot_name)


def test_slice_frames_relation(generated):
    path, row, stats, res = generated
    t = res.t
    t0, t1 = float(t[stats.start]), float(t[stats.end])
    assert row["slice_frames"] == math.floor(10 * t1 + 1e-9) - math.ceil(10 * t0 - 1e-9) + 1  # the doc's formula
    n10 = math.floor(10 * row["duration_s"] + 1e-9)
    assert n10 <= row["slice_frames"] <= n10 + 1
    assert R.STATS_HZ == 10.0 and "`slice_frames = floor(10 t_end + 1e-9) - ceil(10 t_start - 1e-9) + 1`" in DOC
    rng = np.random.default_rng(0)
    for _ in range(300):  # starts and ends on the 50 Hz physics grid
        a, b = sorted(int(k) for k in rng.integers(0, 5000, 2))
        n = R.stats_frames(a / 50, b / 50)
        f = (b - a) // 5  # floor(10 T)
        on_tick, wraps = a % 5 == 0, b % 5 < a % 5  # t_start on a 0.1 s tick; frac(10 t_end) < frac(10 t_start)
        assert n == (f + 1 if on_tick or wraps else f), (a, b)
    with EpisodeReader(path) as ep:
        tl, md = ep.timeline(), ep.metadata
    assert tl.valid.sum() == md["valid_end"] - md["valid_start"] + 1 == row["frame_end"] - row["frame_start"] + 1
    assert np.flatnonzero(tl.valid)[[0, -1]].tolist() == [md["valid_start"], md["valid_end"]]


def test_manifest_and_raw_columns_are_documented(generated):
    assert _first_column("`manifest.csv`") == list(MANIFEST_FIELDS)
    raw = _section("`raw.jsonl`")
    path, row, _, res = generated
    for key in row:
        assert f"`{key}`" in raw, key
    meaning = {_names(r[0])[0]: r[1] for r in _rows("`manifest.csv`")}
    assert "50 Hz" in meaning["min_clearance_m"] and SimConfig().physics_hz == 50.0
    assert row["min_clearance_m"] == float(res.clearance.min())  # over every physics step
    with EpisodeReader(path) as ep:
        assert row["min_clearance_m"] <= ep.timeline().clearance.min()  # the 5 Hz frames sample it


def test_camera_mounts_are_the_rigs():
    rows = {_names(r[0])[0]: r for r in _rows("Cameras")}
    rig = e2e_parking_rig(VehicleConfig())
    assert list(rows) == list(CAMERA_NAMES) and VehicleConfig().center_offset == pytest.approx(1.375)
    for cam in rig:
        r = rows[cam.name]
        assert _names(r[1]) == [cam.frame_id] == [S.camera_frame(cam.name)]
        pos = [float(v) for v in r[2].strip("()").split(",")]
        axis = cam.T_base_cam[:3, 2]  # the optical z axis in base_link
        assert pos == pytest.approx(cam.T_base_cam[:3, 3].tolist())
        yaw = math.degrees(math.atan2(axis[1], axis[0]))
        assert abs((float(r[3]) - yaw + 180) % 360 - 180) < 1e-9  # the same heading (180 = -180)
        assert float(r[4]) == pytest.approx(math.degrees(math.asin(-axis[2])), abs=1e-9)  # + down
        assert math.degrees(cam.hfov) == pytest.approx(100.0) and (cam.width, cam.height) == (400, 300)
        assert cam.K[0, 0] == pytest.approx(200 / math.tan(math.radians(50))) and round(cam.K[0, 0], 2) == 167.82


def test_reading_without_parksim_snippet_runs(generated):
    code = re.search(r"### Reading without parksim\n.*?```python\n(.*?)```", DOC, re.S).group(1)
    assert "datagen" not in code and "import parksim" not in code and "from parksim" not in code
    env = {"path": str(generated[0])}
    exec(compile(code, "data_schema.md", "exec"), env)
    with EpisodeReader(generated[0]) as ep:
        tl = ep.timeline()
    states = env["states"]
    assert [s[0] for s in states] == list(range(ep.num_frames)) and np.allclose([s[1] for s in states], tl.t)
    assert env["config"]["sim"] == SimConfig().to_dict() and env["scenario"]
    assert all(s[6] in (0, 1, 2, 3) for s in states)


def test_header_and_time_facts(generated, generic):
    h = generic["header"]
    assert h.profile == S.PROFILE and h.library.startswith("foxglove-sdk-python/")
    for topic, (schema, ch) in generic["channels"].items():
        assert (schema.encoding, ch.message_encoding) == ("protobuf", "protobuf"), topic
    msgs = [m for ms in generic["messages"].values() for m, _ in ms]
    assert min(m.log_time for m in msgs) == S.TIME_ORIGIN_NS and all(m.publish_time == m.log_time for m in msgs)
    assert asdict(job.JobConfig().episode) == json.loads(generic["metadata"][S.EPISODE_METADATA]["config"])["episode"]
