"""The fast recording paths give the same bytes as the plain ones: compiled depth -> millimetres,
JPEG from BGR(A), the renderer's stacked read-back, and an episode written from BGR images."""

import dataclasses
import os

import cv2
import numpy as np
import pytest
from mcap.reader import make_reader
from test_dataset_format import _frames, _header

from datagen.dataset.writer import EpisodeWriter, depth_to_mm, encode_jpeg, encode_jpeg_bgr
from parksim.render.gl import Renderer, RendererUnavailable
from parksim.tasks import Task, make_scene


def depth_to_mm_reference(depth):
    """The numpy expression the writer first used."""
    d = np.asarray(depth, dtype=np.float32)
    with np.errstate(over="ignore", invalid="ignore"):
        mm = np.rint(d * 1000.0)
    mm[~np.isfinite(mm) | (mm <= 0) | (mm > 65535)] = 0
    return mm.astype("<u2")


def test_depth_to_mm_equals_the_numpy_expression_bit_for_bit():
    rng = np.random.default_rng(0)
    bits = rng.integers(0, 2 ** 32, 400_000, dtype=np.uint64).astype(np.uint32).view(np.float32)  # NaN, inf, negatives
    halves = ((np.arange(200_000) + 0.5) / 1000).astype(np.float32)  # ties, rounded half to even
    near_max = np.nextafter(np.float32(65.5355), np.float32(np.inf), dtype=np.float32) * np.ones(8, np.float32)
    edges = np.array([0.0, -0.0, 1e-7, 0.0004999, 0.0005, 0.0015, 65.535, 65.5354, 65.5355, 65.536, 1e30, np.inf,
                      -np.inf, np.nan, -1.0], np.float32)
    x = np.concatenate([bits, halves, rng.uniform(-1, 80, 200_000).astype(np.float32), near_max, edges])
    x = np.resize(x, (len(x) // 400 + 1) * 400).reshape(-1, 400)
    out = depth_to_mm(x)
    assert out.dtype == np.dtype("<u2") and out.shape == x.shape
    assert np.array_equal(out, depth_to_mm_reference(x))
    f64 = rng.uniform(0, 70, (30, 40))  # float64 input is rounded to float32 first, as in the reference
    assert np.array_equal(depth_to_mm(f64), depth_to_mm_reference(f64))
    view = x[:300, 100:300]  # not contiguous
    assert np.array_equal(depth_to_mm(view), depth_to_mm_reference(view))
    with pytest.raises(ValueError):
        depth_to_mm(np.zeros(5, np.float32))


def test_jpeg_from_bgr_or_bgra_is_the_jpeg_of_the_rgb_image():
    rng = np.random.default_rng(1)
    rgb = cv2.GaussianBlur(rng.integers(0, 256, (300, 400, 3), dtype=np.uint8), (7, 7), 2)
    want = encode_jpeg(rgb)
    assert encode_jpeg_bgr(cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR)) == want
    bgra = cv2.cvtColor(rgb, cv2.COLOR_RGB2BGRA)
    bgra[..., 3] = rng.integers(0, 9, (300, 400))  # the class in alpha does not leak into the JPEG
    assert encode_jpeg_bgr(bgra) == want


def test_render_stacked_is_what_render_splits():
    scene = make_scene(Task("3", 16, 0))
    try:
        r = Renderer(scene)
    except RendererUnavailable as e:
        if os.environ.get("CI"):
            raise
        pytest.skip(f"no headless EGL here: {e}")
    with r:
        s = scene.start
        for pose in [(s.x, s.y, s.yaw), (s.x + 1.0, s.y - 0.5, s.yaw + 0.3)]:
            rgba, z = r.render_stacked(pose)
            views = r.render(pose)
            assert rgba.shape == (len(r.rig) * r.H, r.W, 4) and z.shape == (len(r.rig) * r.H, r.W)
            for i, name in enumerate(r.names):
                block = slice(i * r.H, (i + 1) * r.H)
                assert np.array_equal(views[name].rgb, rgba[block, :, :3])
                assert np.array_equal(views[name].semantic, rgba[block, :, 3])
                assert np.array_equal(views[name].depth, z[block], equal_nan=True)
            again, _ = r.render_stacked(pose)
            assert again is not rgba  # the caller's arrays are never recycled while held
            assert np.array_equal(again, rgba)


def _messages(path):
    with open(path, "rb") as f:
        return [(c.topic, m.log_time, m.data) for _, c, m in make_reader(f).iter_messages()]


def test_an_episode_written_from_bgr_images_is_the_same(tmp_path):
    scene = make_scene(Task("3", 16, 0))
    frames = _frames(scene)
    paths = []
    for kind in ("rgb", "bgra"):
        path = tmp_path / f"{kind}.mcap"
        with EpisodeWriter(path, _header(scene)) as w:
            for rec in frames:
                if kind == "bgra":
                    bgr = {c: cv2.cvtColor(im, cv2.COLOR_RGB2BGRA) for c, im in rec.rgb.items()}
                    rec = dataclasses.replace(rec, rgb=None, bgr=bgr)
                w.write_frame(rec)
        paths.append(path)
    a, b = _messages(paths[0]), _messages(paths[1])
    assert len(a) == len(b) > 0 and a == b
    with pytest.raises(ValueError):
        with EpisodeWriter(tmp_path / "bad.mcap", _header(scene)) as w:
            rec = frames[0]
            w.write_frame(dataclasses.replace(rec, rgb=None, bgr={c: im[:, :, :2] for c, im in rec.rgb.items()}))
