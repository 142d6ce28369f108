"""Left-right mirror augmentation (``model.data.mirror``, ``DataConfig.mirror_prob``): the reflected sample is
what the renderer shows of the reflected world, the rig check, and the dataset's seeded draw."""

import math
import os
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from model.configs import CAMERAS
from model.data.dataset import EpisodeCache, EpisodeDataset
from model.data.features import depth_labels
from model.data.mirror import mirror_permutation, mirror_pose, mirror_views
from model.data.synthetic import NpzEpisodeReader, write_synthetic_episode
from model.presets import get_config
from parksim.errors import UserError
from parksim.render.gl import Renderer, RendererUnavailable
from parksim.render.rig import Camera, e2e_parking_rig
from parksim.render.scene_mesh import PHASE_SOLID, SceneMesh, _hull, box_points
from parksim.render.soup import CAR, TriSoup

TINY = get_config("tiny")
RIG = e2e_parking_rig()


def _render(boxes) -> dict:
    """Depth and semantic views of solid boxes ((N, 3) corner points each, base_link = map) seen from the origin."""
    soups = [TriSoup.make(_hull(p), (0.2 + 0.1 * k, 0.5, 0.7), CAR) for k, p in enumerate(boxes)]
    try:
        r = Renderer(SceneMesh.from_parts([(s, None, PHASE_SOLID) for s in soups]), rig=RIG, background=False)
    except RendererUnavailable as e:
        if os.environ.get("CI"):
            raise
        pytest.skip(f"no headless EGL here: {e}")
    try:
        views = r.render((0.0, 0.0, 0.0))
        return {c: (views[c].depth.copy(), views[c].semantic.copy()) for c in CAMERAS}
    finally:
        r.close()


def test_the_parksim_rig_is_mirror_symmetric():
    assert mirror_permutation({c.name: c for c in RIG}, CAMERAS) == (0, 2, 1, 3)  # left <-> right
    assert mirror_permutation({c.name: c for c in RIG}, ("front", "rear")) == (0, 1)
    rig = {c.name: c for c in RIG}
    cam = rig["left"]
    t = cam.T_base_cam.copy()
    t[0, 3] += 0.1  # the left camera 10 cm ahead of the right one
    rig["left"] = Camera(cam.name, cam.width, cam.height, cam.K, t)
    with pytest.raises(ValueError, match="'left' has no mirror partner"):
        mirror_permutation(rig, CAMERAS)
    with pytest.raises(ValueError, match="'left' has no mirror partner"):
        mirror_permutation({c.name: c for c in RIG}, ("front", "left"))
    off = {c.name: c for c in RIG}
    k = off["right"].K.copy()
    k[0, 2] += 3.0  # principal point 3 px off centre: the flip would not be exact
    off["right"] = Camera("right", RIG["right"].width, RIG["right"].height, k, RIG["right"].T_base_cam)
    with pytest.raises(ValueError, match="no mirror partner"):
        mirror_permutation(off, CAMERAS)


def test_the_reflected_views_are_what_the_renderer_shows_of_the_reflected_world():
    # boxes all around the car, none symmetric to another: each camera sees one or more
    specs = [(6.0, -1.5, 2.0, 1.0, 1.4), (3.0, 3.5, 1.0, 2.5, 0.8), (1.0, -4.0, 3.0, 1.5, 1.8),
             (-5.0, 1.0, 1.5, 1.5, 1.2), (-3.0, -3.0, 2.0, 1.0, 1.0), (9.0, 2.5, 1.0, 1.0, 2.0)]
    boxes = [box_points(lx, ly, 0.0, h) + np.array([x, y, 0.0]) for x, y, lx, ly, h in specs]
    world = _render(boxes)
    mirrored = _render([b * np.array([1.0, -1.0, 1.0]) for b in boxes])
    perm = mirror_permutation({c.name: c for c in RIG}, CAMERAS)
    depth = mirror_views(np.stack([world[c][0] for c in CAMERAS]), perm)
    sem = mirror_views(np.stack([world[c][1] for c in CAMERAS]), perm)
    want_d, want_s = np.stack([mirrored[c][0] for c in CAMERAS]), np.stack([mirrored[c][1] for c in CAMERAS])
    for k, cam in enumerate(CAMERAS):
        assert (want_s[k] == CAR).mean() > 0.01, cam  # every camera sees a box
        same = (sem[k] == want_s[k]).mean()
        assert same > 0.999, (cam, same)  # all but edge pixels (the rasterizer's tie rule)
        both = (sem[k] == CAR) & (want_s[k] == CAR)
        assert np.abs(depth[k][both] - want_d[k][both]).max() < 2e-3, cam
    # and so are the depth labels the model is trained on
    d = TINY.data
    got = mirror_views(depth_labels({c: world[c][0] for c in CAMERAS}, d), perm)
    want = depth_labels({c: mirrored[c][0] for c in CAMERAS}, d)
    assert (got == want).mean() > 0.99


@settings(max_examples=50, deadline=None)
@given(st.lists(st.floats(-20, 20), min_size=3, max_size=3))
def test_mirror_pose_is_an_involution_that_keeps_x(p):
    p = np.array(p)
    m = mirror_pose(p)
    assert m[0] == p[0] and m[1] == -p[1] and m[2] == -p[2]
    np.testing.assert_array_equal(mirror_pose(m), p)
    views = np.arange(4 * 2 * 3).reshape(4, 2, 3)
    np.testing.assert_array_equal(mirror_views(mirror_views(views, (0, 2, 1, 3)), (0, 2, 1, 3)), views)


def _datasets(tmp_path, prob, train=True, seed=0):
    write_synthetic_episode(tmp_path / "ep0.npz", 3, shots=2, split="train")
    cfg = replace(TINY, data=replace(TINY.data, mirror_prob=prob, target_noise_xy=0.0, target_noise_yaw=0.0))
    (ep,) = EpisodeCache(tmp_path / "cache", cfg, NpzEpisodeReader).episodes([tmp_path / "ep0.npz"])
    rng = np.random.default_rng(0)  # the synthetic views are left-right symmetric: random ones in the cache
    for suffix in (".images.npy", ".depth.npy"):
        views = np.load(ep.prefix + suffix)
        np.save(ep.prefix + suffix, rng.integers(0, 255, views.shape, dtype=np.uint8))
    return EpisodeDataset([ep], cfg, train=train, seed=seed)


def test_a_mirrored_item_is_the_reflection_of_the_plain_one(tmp_path):
    plain, always = _datasets(tmp_path, 0.0), _datasets(tmp_path, 1.0)
    assert len(plain) == len(always)
    for i in range(0, len(plain), 3):
        a, b = plain[i], always[i]
        assert not np.array_equal(a["images"], b["images"])
        assert a["frame"] == b["frame"]
        np.testing.assert_array_equal(b["images"], a["images"][[0, 2, 1, 3]][..., ::-1])
        np.testing.assert_array_equal(b["depth_labels"], a["depth_labels"][[0, 2, 1, 3]][..., ::-1])
        np.testing.assert_array_equal(b["target"], a["target"] * np.array([1, -1, -1], np.float32))
        np.testing.assert_array_equal(b["waypoints"], a["waypoints"] * np.array([1, -1, -1], np.float32))
        np.testing.assert_array_equal(b["motion"], a["motion"])
        np.testing.assert_array_equal(b["valid"], a["valid"])
        np.testing.assert_array_equal(b["bev_index"], a["bev_index"])
    # evaluation never mirrors
    ev = _datasets(tmp_path, 1.0, train=False)
    np.testing.assert_array_equal(ev[0]["images"], plain[0]["images"])


def test_half_the_samples_are_mirrored_the_same_way_for_a_seed(tmp_path):
    plain, half, again = _datasets(tmp_path, 0.0), _datasets(tmp_path, 0.5), _datasets(tmp_path, 0.5)
    flipped = []
    for epoch in (0, 1):
        for i in range(len(plain)):
            a, b = plain[(epoch, i)], half[(epoch, i)]
            np.testing.assert_array_equal(b["target"], again[(epoch, i)]["target"])
            flipped.append(not np.array_equal(a["images"], b["images"]))
            assert flipped[-1] == (b["target"][1] == -a["target"][1] != 0)
    assert 0.3 < np.mean(flipped) < 0.7
    n = len(plain)
    assert flipped[:n] != flipped[n:]  # redrawn each epoch


def test_mirror_prob_is_checked_and_the_variant_is_closed_loop_exact_plus_mirror():
    with pytest.raises(ValueError, match="mirror_prob"):
        replace(TINY.data, mirror_prob=1.5)
    exact, mirror = get_config("cpu/closed_loop_exact"), get_config("cpu/closed_loop_mirror")
    assert mirror.data == replace(exact.data, mirror_prob=0.5) and mirror.model == exact.model
    assert mirror.loss == exact.loss and mirror.data.cache_dict() == exact.data.cache_dict()
    assert get_config("cpu").data.mirror_prob == 0.0


def test_an_asymmetric_rig_is_a_clear_error_at_the_first_sample(tmp_path):
    path = write_synthetic_episode(tmp_path / "ep0.npz", 3, shots=2, split="train")
    with np.load(path) as z:
        arrays = {k: z[k] for k in z.files}
    arrays["cal_T"][1, 0, 3] += 0.1  # the left camera (index 1) 10 cm ahead of the right one
    np.savez(path, **arrays)
    cfg = replace(TINY, data=replace(TINY.data, mirror_prob=0.5))
    (ep,) = EpisodeCache(tmp_path / "cache", cfg, NpzEpisodeReader).episodes([path])
    with pytest.raises(UserError, match=r"ep0\.npz: camera 'left' has no mirror partner"):
        EpisodeDataset([ep], cfg, train=True)[0]
    assert math.isfinite(float(EpisodeDataset([ep], replace(cfg, data=replace(cfg.data, mirror_prob=0.0)),
                                              train=True)[0]["target"][0]))


# ---------------------------------------------------------------- reflect_left: equivariant by construction
def _reflect_datasets(tmp_path, train):
    plain = _datasets(tmp_path, 0.0, train=train)
    cfg = replace(plain.cfg, data=replace(plain.cfg.data, reflect_left=True))
    return plain, EpisodeDataset(plain.episodes, cfg, train=train, seed=0)


@pytest.mark.parametrize("train", [True, False])
def test_reflect_left_plans_every_left_target_as_its_reflection_in_training_and_evaluation(tmp_path, train):
    plain, refl = _reflect_datasets(tmp_path, train)
    sides = set()
    for i in range(len(plain)):
        a, b = plain[i], refl[i]
        left = bool(a["target"][1] > 0)
        sides.add(left)
        assert b["reflected"] == left and not a["reflected"]
        assert b["target"][1] <= 0  # the network only ever sees targets on its right (or dead ahead)
        if left:
            np.testing.assert_array_equal(b["images"], a["images"][[0, 2, 1, 3]][..., ::-1])
            np.testing.assert_array_equal(b["depth_labels"], a["depth_labels"][[0, 2, 1, 3]][..., ::-1])
            np.testing.assert_array_equal(b["waypoints"], mirror_pose(a["waypoints"]))
        else:
            np.testing.assert_array_equal(b["images"], a["images"])
            np.testing.assert_array_equal(b["waypoints"], a["waypoints"])
        np.testing.assert_array_equal(b["motion"], a["motion"])
    assert sides == {True, False}, "the synthetic episode should have targets on both sides"


def test_reflect_left_excludes_mirror_prob_and_the_variant_is_closed_loop_exact_plus_reflect_left():
    with pytest.raises(ValueError, match="reflect_left and mirror_prob"):
        replace(TINY.data, reflect_left=True, mirror_prob=0.5)
    refl, exact = get_config("cpu/closed_loop_reflect"), get_config("cpu/closed_loop_exact")
    assert refl.data == replace(exact.data, reflect_left=True) and refl.model == exact.model
    assert refl.data.cache_dict() == exact.data.cache_dict()  # the same preprocessing cache


def test_a_reflect_left_planner_plans_a_left_frame_as_the_reflection_of_its_mirror_image():
    """Planner.predict_frames: a frame with the target on the left gives the reflected plan of the reflected
    frame (cameras swapped and flipped, target reflected) through the same network; a right one is unchanged."""
    import torch

    from model.nets.factory import build_model
    from model.predict import Planner

    cal = {c.name: c for c in RIG}
    torch.manual_seed(0)
    net = build_model(TINY)
    plain = Planner(net, TINY, cal)
    refl = Planner(net, replace(TINY, data=replace(TINY.data, reflect_left=True)), cal)
    rng = np.random.default_rng(3)
    h, w = TINY.data.image_height, TINY.data.image_width  # model resolution: no resize in the comparison
    images = {c: rng.integers(0, 255, (h, w, 3), dtype=np.uint8) for c in CAMERAS}
    swapped = {"front": "front", "left": "right", "right": "left", "rear": "rear"}
    mirrored = {c: np.ascontiguousarray(images[swapped[c]][:, ::-1]) for c in CAMERAS}
    left, right = np.array([6.0, 3.5, 1.2]), np.array([6.0, -3.5, -1.2])
    a = refl.predict(images, left)
    b = plain.predict(mirrored, mirror_pose(left))
    np.testing.assert_array_equal(a.waypoints, mirror_pose(b.waypoints))
    np.testing.assert_array_equal(a.motion, b.motion)
    np.testing.assert_array_equal(a.valid, b.valid)
    c, d = refl.predict(images, right), plain.predict(images, right)
    np.testing.assert_array_equal(c.waypoints, d.waypoints)
    both = refl.predict_frames([(images, left, None), (images, right, None)])  # batched: the same
    np.testing.assert_array_equal(both[0].waypoints, a.waypoints)
    np.testing.assert_array_equal(both[1].waypoints, c.waypoints)


def test_evaluation_reports_a_reflect_left_planner_in_the_frame_of_the_episode(tmp_path):
    """collect_predictions reflects the reflected samples back: labels and targets are the episode's own,
    and a left sample's plan is the reflection of what the network planned for its reflection."""
    import torch

    from model.evaluation.evaluate import EvalOptions, collect_predictions
    from model.nets.factory import build_model
    from model.predict import Planner

    plain, refl = _reflect_datasets(tmp_path, train=False)
    torch.manual_seed(0)
    net = build_model(TINY)
    opts = EvalOptions(batch_size=4, progress=False)
    a = collect_predictions(Planner(net, plain.cfg, plain.calibration()), plain, opts)
    b = collect_predictions(Planner(net, refl.cfg, refl.calibration()), refl, opts)
    np.testing.assert_array_equal(b["gt_xy"], a["gt_xy"])
    np.testing.assert_array_equal(b["gt_yaw"], a["gt_yaw"])
    np.testing.assert_array_equal(b["target"], a["target"])
    left = a["target"][:, 1] > 0
    assert left.any() and (~left).any()
    np.testing.assert_array_equal(b["pred_xy"][~left], a["pred_xy"][~left])
    one = refl[int(np.flatnonzero(left)[0])]
    with torch.no_grad():
        out = Planner(net, refl.cfg).predict_batch({k: np.asarray(v)[None] for k, v in one.items()
                                                    if k in ("images", "target", "bev_index")})
    np.testing.assert_array_equal(b["pred_xy"][np.flatnonzero(left)[0], :, 1], -out["pred_xy"][0, :, 1])
