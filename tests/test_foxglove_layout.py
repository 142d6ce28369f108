"""The shipped Foxglove layout (docs/foxglove/parksim_layout.json) names only real topics and fields."""

from __future__ import annotations

import json
from pathlib import Path

from datagen.dataset import schema as S
from datagen.dataset.proto import parksim_episode_pb2 as pb

LAYOUT = Path(__file__).resolve().parents[1] / "docs" / "foxglove" / "parksim_layout.json"
PROTO_TOPICS = {S.TOPIC_STATE: pb.EgoState, S.TOPIC_CHASSIS: pb.Chassis, S.TOPIC_MOTION: pb.MotionState,
                S.TOPIC_IMU: pb.Imu, S.TOPIC_TASK: pb.Task}
TOPICS = set(S.PER_FRAME_TOPICS) | set(S.CAMERA_TOPICS) | set(S.STATIC_TOPICS) | {S.TOPIC_BEV}


def _leaves(node):
    if isinstance(node, str):
        return [node]
    return _leaves(node["first"]) + _leaves(node["second"])


def test_layout_panels_topics_and_message_paths_exist():
    doc = json.loads(LAYOUT.read_text())
    cfg = doc["configById"]
    assert sorted(_leaves(doc["layout"])) == sorted(cfg)  # every panel placed, none dangling
    images = {k: v["imageMode"] for k, v in cfg.items() if k.startswith("Image!")}
    assert {(m["imageTopic"], m["calibrationTopic"]) for m in images.values()} == {
        (S.topic_image(c), S.topic_calibration(c)) for c in S.CAMERAS}
    scene = cfg["3D!scene"]
    assert scene["followTf"] == S.FRAME_BASE
    assert {S.TOPIC_OBSTACLES, S.TOPIC_TARGET, S.TOPIC_EGO_BOX, S.TOPIC_POSE} <= {
        t for t, v in scene["topics"].items() if v["visible"]}
    paths = []
    for k, v in cfg.items():
        for t in list(v.get("topics", {})) + [m for m in v.get("imageMode", {}).values() if isinstance(m, str)]:
            assert t in TOPICS, (k, t)
        paths += [p["value"] for p in v.get("paths", [])] + ([v["xAxisPath"]["value"]] if "xAxisPath" in v else [])
    assert {"/ego/chassis.speed", "/ego/chassis.steer", "/ego/motion.label"} <= set(paths)
    for p in paths:
        topic, field = p.split(".", 1)
        assert topic in PROTO_TOPICS, p
        assert field in PROTO_TOPICS[topic].DESCRIPTOR.fields_by_name, p
