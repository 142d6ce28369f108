import json
import math

import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from hypothesis import given
from hypothesis import strategies as st

from parksim.config import SimConfig
from parksim.env import ParkingEnv
from parksim.geometry import box_corners, pose_from_frame, pose_to_frame, wrap_angle
from parksim.sensors import gnss, imu
from parksim.vehicle import VehicleState

finite = st.floats(-100, 100, allow_nan=False)
angle = st.floats(-10, 10, allow_nan=False)


@given(finite, finite, angle, finite, finite, angle)
def test_frame_transforms_invert(x, y, a, fx, fy, fa):
    p = np.array([x, y, a])
    f = np.array([fx, fy, fa])
    back = pose_from_frame(pose_to_frame(p, f), f)
    assert np.allclose(back[:2], p[:2], atol=1e-8)
    assert abs(wrap_angle(back[2] - a)) < 1e-8


@given(finite, finite, angle, st.floats(0.1, 10), st.floats(0.1, 10))
def test_box_corners_span_the_box(x, y, a, length, width):
    c = box_corners(x, y, a, length, width)
    assert np.allclose(c.mean(0), [x, y], atol=1e-9)
    assert np.linalg.norm(c[0] - c[1]) == pytest.approx(length)
    assert np.linalg.norm(c[1] - c[2]) == pytest.approx(width)


def test_gnss_and_imu():
    cfg = SimConfig()
    g0 = gnss(VehicleState(0.0, 0.0, 0.0), cfg)
    assert (g0.latitude, g0.longitude) == pytest.approx((cfg.geo_origin_lat, cfg.geo_origin_lon))
    g1 = gnss(VehicleState(0.0, 111.2, 0.0), cfg)  # ~111 km per degree of latitude
    assert g1.latitude - g0.latitude == pytest.approx(0.001, rel=0.01)
    r = imu(VehicleState(0.0, 0.0, math.pi / 2, v=2.0, yaw_rate=0.5, accel=1.0))
    assert r.accel == pytest.approx([1.0, 1.0, 9.80665])
    assert r.compass == pytest.approx(0.0)  # facing map +y = north


def test_config_round_trips_through_json():
    cfg = SimConfig.preset("default")
    assert SimConfig.from_dict(json.loads(json.dumps(cfg.to_dict()))) == cfg


def test_env_passes_the_checker():
    env = ParkingEnv()
    check_env(env, skip_render_check=True)
    obs, info = env.reset(seed=0, options={"slot": "2", "spawn": 5, "task_seed": 1})
    assert info["task"] == {"slot": "2", "spawn": 5, "seed": 1}
    obs, r, term, trunc, info = env.step({"throttle": [0.3], "brake": [0.0], "steer": [0.0], "gear": 3})
    assert obs["ego"][0] > 0 and not term


def test_cli_help_lot_and_task(tmp_path, run_parksim):
    r = run_parksim("--help")
    assert "lot" in r.stdout and "task" in r.stdout
    png = tmp_path / "lot.png"
    run_parksim("lot", "--slot", "3", "--seed", "1", "--out", png)
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    js = tmp_path / "s.json"
    run_parksim("task", "--slot", "H2", "--spawn", "4", "--seed", "2", "--export", js)
    assert json.loads(js.read_text())["schema"] == "parksim.scenario/1"


@pytest.mark.parametrize("args, word", [(("--slot", "17", "--spawn", "0"), "slot"), (("--slot", "1", "--spawn", "33"), "spawn")])
def test_cli_bad_task_is_one_line_error(tmp_path, args, word, run_parksim):
    r = run_parksim("task", *args, "--export", tmp_path / "x.json", ok=False)
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("parksim: error:") and word in lines[0]
    assert not (tmp_path / "x.json").exists()
