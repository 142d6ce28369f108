"""``--device onnx``: the planner call through ONNX Runtime (:mod:`model.onnx_runtime`) behind the same
``Planner`` -- within :data:`model.onnx_runtime.TOLERANCE` of torch's plans, its exports read back from the
cache, a frame's plan independent of its batch neighbours, one-line UserErrors where it cannot run."""

import argparse
import sys
from dataclasses import replace

import numpy as np
import pytest
from planner_inputs import planner_frames, planner_rig

from model.nets.factory import build_model
from model.predict import Planner, resolve_device
from model.presets import get_config
from parksim.errors import UserError


@pytest.fixture(scope="module")
def tiny():
    """A randomly initialised ``tiny`` SunnyParking with the ego inputs and the motion branch: its config,
    model, and a torch and an ONNX Runtime planner of it (exported into this session's cache folder)."""
    import torch

    pytest.importorskip("onnxruntime")
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    c = get_config("tiny")
    c = replace(c, data=replace(c.data, ego_inputs=True))
    torch.manual_seed(0)
    model = build_model(c)
    assert model.has_motion
    yield c, model, Planner(model, c, planner_rig(), device="cpu"), Planner(model, c, planner_rig(), device="onnx")
    torch.set_num_threads(threads)


def test_onnx_plans_are_torchs_within_the_tolerance(tiny):
    from model.onnx_runtime import TOLERANCE

    _, _, torch_planner, onnx_planner = tiny
    assert onnx_planner.runtime.startswith("onnxruntime ") and torch_planner.runtime.startswith("torch ")
    from model.predict import runtime_name  # what closed-loop --json records without building a planner

    assert (runtime_name("onnx"), runtime_name("cpu")) == (onnx_planner.runtime, torch_planner.runtime)
    frames = planner_frames(4, ego=True)
    for a, b in zip(torch_planner.predict_frames(frames), onnx_planner.predict_frames(frames)):
        assert np.array_equal(a.valid, b.valid) and np.array_equal(a.motion, b.motion)
        assert np.allclose(a.waypoints, b.waypoints, rtol=0, atol=TOLERANCE["waypoints_m"], equal_nan=True)
        assert np.abs(a.motion_prob - b.motion_prob).max() <= TOLERANCE["motion_prob"]


def test_a_second_planner_reads_the_exports_back(tiny, monkeypatch):
    import model.onnx_runtime as ort_mod

    c, model, _, first = tiny
    frames = planner_frames(2, seed=5, ego=True)
    want = first.predict_frames(frames)
    files = {p.name: p.stat().st_mtime_ns for p in first.onnx.folder.iterdir()}
    assert {"decode_2.onnx", "decode_4.onnx"} <= set(files) and any(n.startswith("encode_") for n in files)

    def no_export(*_a, **_k):
        raise AssertionError("exported again")

    monkeypatch.setattr(ort_mod, "export_encode", no_export)
    monkeypatch.setattr(ort_mod, "export_decode", no_export)
    second = Planner(model, c, planner_rig(), device="onnx")
    assert second.onnx.folder == first.onnx.folder
    for a, b in zip(want, second.predict_frames(frames)):
        assert np.array_equal(a.waypoints, b.waypoints, equal_nan=True) and np.array_equal(a.motion_prob,
                                                                                           b.motion_prob)
    assert {p.name: p.stat().st_mtime_ns for p in first.onnx.folder.iterdir()} == files


def test_other_weights_are_exported_to_another_folder(tiny):
    import torch

    from model.onnx_runtime import OnnxRuntime

    c, model, _, planner = tiny
    other = build_model(c)
    other.load_state_dict(model.state_dict())
    assert OnnxRuntime(other.eval(), c).folder == planner.onnx.folder
    with torch.no_grad():
        next(other.parameters())[0].flatten()[0] += 1e-3
    assert OnnxRuntime(other.eval(), c).folder != planner.onnx.folder


def test_a_frames_plan_does_not_depend_on_its_batch_neighbours(tiny):
    _, _, _, planner = tiny
    frames = planner_frames(5, seed=7, ego=True)
    alone = [planner.predict(*f) for f in frames[:3]]
    for _ in range(2):  # the probing first call and a decided one
        together = planner.predict_frames(frames[:3])
        assert planner.batch_invariant(3) is True  # the batched pass is taken, not the per-frame fallback
        for a, b in zip(alone, together):
            for k in ("waypoints", "motion", "valid", "motion_prob"):
                assert np.array_equal(getattr(a, k), getattr(b, k), equal_nan=True), k
    # the runtime itself: one frame alone (the batch-2 graph), beside others (batch 4), beside others (batch 8)
    stack = lambda fs: {k: np.stack([planner.inputs(*f)[k] for f in fs]) for k in  # noqa: E731
                        ("images", "target", "bev_index", "ego")}
    x = planner.onnx.run(stack(frames[:1]))
    for fs in (frames[:3], [frames[0]] + frames[3:], frames + frames[1:3]):
        for u, v in zip(x, planner.onnx.run(stack(fs))):
            assert np.array_equal(u[0], v[0], equal_nan=True)


def test_transfuser_is_a_one_line_user_error():
    c = get_config("cpu/transfuser")
    with pytest.raises(UserError, match="not transfuser") as e:
        Planner(build_model(c), c, planner_rig(), device="onnx")
    assert "\n" not in str(e.value)


def test_without_onnxruntime_the_device_is_a_one_line_user_error(monkeypatch):
    c = get_config("tiny")
    monkeypatch.setitem(sys.modules, "onnxruntime", None)  # import onnxruntime -> ImportError
    with pytest.raises(UserError, match=r"pip install 'parksim\[onnx\]'") as e:
        Planner(build_model(c), c, planner_rig(), device="onnx")
    assert "\n" not in str(e.value)


def test_the_planner_commands_take_device_onnx_and_training_does_not():
    from model.benchmark.cli import register as benchmark
    from model.closed_loop.cli import register as closed_loop
    from model.evaluation.cli import register as evaluate
    from model.training.cli import register as train

    assert resolve_device("onnx") == "onnx"
    for register, name, onnx in ((closed_loop, "closed-loop", True), (evaluate, "evaluate", True),
                                 (benchmark, "benchmark", True), (train, "train", False)):
        parser = argparse.ArgumentParser(prog="parksim")
        sub = parser.add_subparsers(dest="command")
        register(sub)
        device = next(a for a in sub.choices[name]._actions if "--device" in a.option_strings)
        assert ("onnx" in device.help) == onnx, name
