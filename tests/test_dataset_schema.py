"""The episode schema: generated protobuf code up to date, version compatibility, foreign versions refused."""

import ast
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

from datagen.dataset import schema as S
from datagen.dataset.proto import parksim_episode_pb2 as pb

ROOT = Path(__file__).resolve().parent.parent
PROTO_DIR = ROOT / "datagen" / "dataset" / "proto"


def test_generated_protobuf_is_up_to_date(tmp_path):
    """Regenerate parksim_episode_pb2.py from the .proto and compare the embedded descriptor."""
    if not os.environ.get("CI"):
        pytest.importorskip("grpc_tools")  # the `dev` extra; under CI it must be there
    subprocess.run([sys.executable, "-m", "grpc_tools.protoc", f"-I{PROTO_DIR}", f"--python_out={tmp_path}",
                    str(PROTO_DIR / "parksim_episode.proto")], check=True)
    fresh = (tmp_path / "parksim_episode_pb2.py").read_text()
    checked_in = (PROTO_DIR / "parksim_episode_pb2.py").read_text()
    grab = re.compile(r"AddSerializedFile\((b'.*?')\)\n", re.S)
    assert ast.literal_eval(grab.search(fresh).group(1)) == pb.DESCRIPTOR.serialized_pb, \
        "datagen/dataset/proto/parksim_episode_pb2.py is stale: regenerate it (see the command in the .proto)"
    assert ast.literal_eval(grab.search(checked_in).group(1)) == pb.DESCRIPTOR.serialized_pb


def test_gear_values_match_the_simulator():
    from parksim.vehicle import Gear

    assert {g.name: int(g) for g in Gear} == {n[5:]: v for n, v in pb.Gear.items()}


def test_same_major_is_accepted_newer_minor_too():
    major, minor, patch = S.parse_version(S.SCHEMA_VERSION)
    S.check_compatible(S.SCHEMA_VERSION)
    S.check_compatible(f"{major}.{minor + 3}.0")
    S.check_compatible(f"{major}.0.{patch + 7}")


def test_older_majors_that_the_reader_converts_are_accepted():
    assert S.parse_version(S.SCHEMA_VERSION)[0] == max(S.READ_MAJORS)
    for major in S.READ_MAJORS:
        S.check_compatible(f"{major}.0.0")


@pytest.mark.parametrize("hint", ["upgrade parksim", "regenerate the dataset"])
def test_other_major_is_refused_with_what_to_do(hint):
    major = max(S.READ_MAJORS) + 1 if hint == "upgrade parksim" else min(S.READ_MAJORS) - 1
    if major < 0:
        pytest.skip("no older major version exists")
    with pytest.raises(S.EpisodeFormatError) as e:
        S.check_compatible(f"{major}.0.0", "x.mcap")
    msg = str(e.value)
    assert "\n" not in msg and "x.mcap" in msg and hint in msg and f"{major}.0.0" in msg


def test_garbage_version_is_refused():
    with pytest.raises(S.EpisodeFormatError):
        S.check_compatible("one point oh")


def test_topic_names_are_unique_and_documented():
    topics = list(S.PER_FRAME_TOPICS) + list(S.CAMERA_TOPICS) + list(S.STATIC_TOPICS) + [S.TOPIC_BEV]
    assert len(set(topics)) == len(topics)
    doc = (ROOT / "data_schema.md").read_text()
    for t in topics:
        generic = re.sub(r"/camera/\w+/", "/camera/<name>/", t)
        assert f"`{generic}`" in doc, f"{t} missing from data_schema.md"
    assert S.SCHEMA_VERSION in doc
