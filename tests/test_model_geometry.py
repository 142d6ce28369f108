"""Input building and the LSS geometry (model.data.features, model.nets.bev, model.nets.fusion)."""

import math

import numpy as np
import pytest
import torch

from model.configs import BEVConfig, DataConfig
from model.data.features import (
    DEPTH_IGNORE,
    bev_cell_centres,
    bev_cells,
    bev_index,
    depth_bin_centres,
    depth_labels,
    frustum_points,
    inputs_from_frame,
    prepare_images,
)
from model.data.synthetic import e2e_rig, ground_depth
from model.nets.bev import LiftSplat
from model.nets.fusion import fourier_dim, fourier_encode
from model.presets import get_config

D = DataConfig(image_width=128, image_height=96, feature_stride=8)
RIG = e2e_rig()


def test_prepare_images_resizes_in_camera_order():
    imgs = {c: np.full((300, 400, 3), i * 10, np.uint8) for i, c in enumerate(("rear", "front", "left", "right"))}
    out = prepare_images(imgs, D)
    assert out.shape == (4, 3, 96, 128) and out.dtype == np.uint8
    assert [int(out[i, 0, 0, 0]) for i in range(4)] == [10, 20, 30, 0]  # front, left, right, rear
    with pytest.raises(KeyError):
        prepare_images({"front": imgs["front"]}, D)


def test_depth_labels_bin_the_depth_at_each_cells_centre_pixel():
    d = DataConfig(image_width=32, image_height=24, feature_stride=8, depth_min=0.5, depth_max=12.5, depth_step=0.25)
    depth = np.full((300, 400), 5.0, np.float32)  # feature grid 3 x 4 -> cells of 100 x 100 px, centres at 50
    depth[50, 50] = 1.0  # cell (0, 0)
    depth[10, 10] = 0.7  # not a centre pixel: ignored
    depth[150, 150] = 0.0  # no return at the centre of cell (1, 1)
    depth[50, 350] = 13.0  # cell (0, 3) beyond range
    lab = depth_labels({c: depth for c in d.cameras}, d)[0]
    assert lab.shape == (3, 4)
    assert lab[0, 0] == int((1.0 - 0.5) / 0.25) == 2
    assert lab[1, 1] == DEPTH_IGNORE and lab[0, 3] == DEPTH_IGNORE
    assert lab[2, 3] == lab[0, 1] == int((5.0 - 0.5) / 0.25) == 18


def test_rig_front_camera_looks_forward_and_side_cameras_sideways():
    for name, axis in (("front", [1, 0, 0]), ("left", [0, 1, 0]), ("right", [0, -1, 0]), ("rear", [-1, 0, 0])):
        z_axis = RIG[name].T_base_cam[:3, 2]
        assert np.dot(z_axis[:2], axis[:2]) / np.linalg.norm(z_axis[:2]) == pytest.approx(1.0, abs=1e-9)


def test_frustum_at_the_rendered_ground_depth_lies_on_the_ground():
    """Lift each feature pixel at its ground-plane depth bin: the points must be at z ~ 0."""
    pts = frustum_points(RIG, D)  # (N, D, h, w, 3)
    lab = depth_labels({c: ground_depth(cam) for c, cam in RIG.items()}, D)  # nearest ground point per cell
    n, h, w = lab.shape
    ii, rr, cc = np.nonzero(lab != DEPTH_IGNORE)
    p = pts[ii, lab[ii, rr, cc].astype(int), rr, cc]
    assert len(p) > 100
    # the bin centre is at most half a bin (0.125 m of depth) from the surface along the same ray
    assert np.median(np.abs(p[:, 2])) < 0.08
    assert np.abs(p[:, 2]).max() < 0.2


def test_bev_index_places_points_in_the_right_cell():
    bev = BEVConfig(x_range=10, y_range=10, size=20, down=2)
    r, c = bev_cells(np.array([[9.9, 9.9], [-9.9, -9.9], [0.2, -0.2], [10.5, 0]]), bev)
    assert r.tolist() == [0, 19, 9, -1] and c.tolist() == [0, 19, 10, 10]
    centres = bev_cell_centres(bev)
    assert np.allclose(centres[0, 0], [9.5, 9.5]) and np.allclose(centres[19, 19], [-9.5, -9.5])
    idx = bev_index(RIG, D, bev)
    assert idx.shape == (4, D.n_depth_bins, 12, 16) and idx.dtype == np.int32
    assert (idx >= -1).all() and idx.max() < 400 and (idx >= 0).mean() > 0.2
    # the front camera's centre ray at 5 m lands ~5 m ahead of it on the x axis
    k = int(np.argmin(np.abs(depth_bin_centres(D) - 5.0)))
    x = RIG["front"].T_base_cam[0, 3] + depth_bin_centres(D)[k]
    r0, c0 = bev_cells(np.array([x, 0.0]), bev)
    assert idx[0, k, 6, 8] == r0 * 20 + c0 or idx[0, k, 5, 7] == r0 * 20 + c0
    assert not idx.flags.writeable


def _naive_splat(prob, feat, index, s):
    b, n, d, h, w = prob.shape
    c = feat.shape[2]
    fr = (prob.unsqueeze(3) * feat.unsqueeze(2)).permute(0, 1, 2, 4, 5, 3).reshape(b, -1, c)
    out = torch.zeros(b, s * s, c, dtype=fr.dtype)
    for i in range(b):
        ok = index[i].reshape(-1) >= 0
        out[i].index_add_(0, index[i].reshape(-1)[ok].long(), fr[i][ok])
    return out.view(b, s, s, c).permute(0, 3, 1, 2)


@pytest.mark.parametrize("mixed", [False, True])
def test_splat_equals_the_outer_product_splat(mixed):
    cfg = get_config("tiny")
    ls = LiftSplat(cfg.data, cfg.bev, cfg.model)
    n, d, (h, w) = 4, cfg.data.n_depth_bins, cfg.data.feature_hw
    g = torch.Generator().manual_seed(0)
    prob = torch.rand(3, n, d, h, w, generator=g, dtype=torch.float64).softmax(2).requires_grad_()
    feat = torch.randn(3, n, ls.C, h, w, generator=g, dtype=torch.float64).requires_grad_()
    geo = torch.from_numpy(np.array(bev_index(RIG, cfg.data, cfg.bev)))
    index = geo[None].repeat(3, 1, 1, 1, 1)
    if mixed:
        other = torch.randint(-1, cfg.bev.size ** 2, geo.shape, generator=g, dtype=torch.int32)
        index[1] = other
    got = ls.splat(prob, feat, index)
    want = _naive_splat(prob, feat, index, cfg.bev.size)
    assert torch.allclose(got, want, atol=1e-10)
    gp, gf = torch.autograd.grad(got.square().sum(), (prob, feat))
    wp, wf = torch.autograd.grad(want.square().sum(), (prob, feat))
    assert torch.allclose(gp, wp, atol=1e-9) and torch.allclose(gf, wf, atol=1e-9)


def test_fourier_encoding_matches_the_paper():
    t = torch.tensor([[5.0, -2.5, math.pi / 6]])
    e = fourier_encode(t, L=12, c_max=10.0)
    assert e.shape == (1, fourier_dim(12)) == (1, 52)
    xp, yp = 5.0 * math.pi / 10, -2.5 * math.pi / 10
    assert e[0, 0].item() == pytest.approx(xp) and e[0, 1].item() == pytest.approx(yp)
    gx = e[0, 2:26].view(12, 2)  # [sin 2^k x', cos 2^k x'] per frequency
    for k in (0, 3, 11):
        assert gx[k, 0].item() == pytest.approx(math.sin(2 ** k * xp), abs=1e-4)
        assert gx[k, 1].item() == pytest.approx(math.cos(2 ** k * xp), abs=1e-4)
    gy = e[0, 26:50].view(12, 2)
    assert gy[2, 0].item() == pytest.approx(math.sin(4 * yp), abs=1e-5)
    assert e[0, 50].item() == pytest.approx(0.5) and e[0, 51].item() == pytest.approx(math.sqrt(3) / 2)


def test_fourier_encoding_separates_targets_a_centimetre_apart():
    a = fourier_encode(torch.tensor([[3.0, 1.0, 0.0]]), 12, 10.0)
    b = fourier_encode(torch.tensor([[3.01, 1.0, 0.0]]), 12, 10.0)
    assert (a - b).abs().max() > 0.3  # the highest frequency turns by ~0.01 * pi / 10 * 2048 rad


def test_inputs_from_frame_is_the_training_input_builder():
    cfg = get_config("tiny")
    imgs = {c: np.random.default_rng(0).integers(0, 255, (300, 400, 3), dtype=np.uint8) for c in cfg.data.cameras}
    inp = inputs_from_frame(imgs, np.array([1.0, 2.0, 0.5]), RIG, cfg.data, cfg.bev)
    assert np.array_equal(inp["images"], prepare_images(imgs, cfg.data))
    assert np.array_equal(inp["bev_index"], bev_index(RIG, cfg.data, cfg.bev))
    assert inp["target"].dtype == np.float32
    with pytest.raises(ValueError):
        inputs_from_frame(imgs, np.array([np.nan, 0, 0]), RIG, cfg.data, cfg.bev)
