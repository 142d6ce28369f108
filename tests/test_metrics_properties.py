"""Property tests of model.evaluation.metrics (hypothesis), plus independent oracles for Hausdorff and the Fourier term."""

from __future__ import annotations

import numpy as np
import pytest
import shapely
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from scipy.spatial.distance import directed_hausdorff

from model.evaluation import metrics as M

coords = st.floats(-20.0, 20.0, allow_nan=False, allow_infinity=False)


@st.composite
def batch(draw, n_max=4, q_max=12):
    """Random (pred_xy, gt_xy, valid) with at least one valid waypoint per row."""
    n = draw(st.integers(1, n_max))
    q = draw(st.integers(1, q_max))
    a = draw(arrays(np.float64, (n, q, 2), elements=coords))
    b = draw(arrays(np.float64, (n, q, 2), elements=coords))
    lengths = draw(st.lists(st.integers(1, q), min_size=n, max_size=n))
    valid = np.arange(q)[None, :] < np.array(lengths)[:, None]
    return a, b, valid


def _geom(points):
    """A shapely LineString through the points, or a Point where they all coincide (GEOS has no 0-length line)."""
    if np.all(points == points[0]):
        return shapely.Point(points[0])
    return shapely.LineString(points)


def _rigid(xy, angle, shift):
    c, s = np.cos(angle), np.sin(angle)
    return xy @ np.array([[c, s], [-s, c]]) + shift


@settings(max_examples=60, deadline=None)
@given(batch())
def test_identical_trajectories_score_zero(data):
    a, _, v = data
    for f in (M.l2_per_sample, M.fourier_diff_per_sample, M.hausdorff_per_sample):
        np.testing.assert_allclose(f(a, a, v), 0.0, atol=1e-9)
    yaw = np.arctan2(a[..., 1], a[..., 0])
    np.testing.assert_allclose(M.ahe_per_sample(yaw, yaw, v), 0.0, atol=1e-9)


@settings(max_examples=60, deadline=None)
@given(batch())
def test_symmetry_and_non_negativity(data):
    a, b, v = data
    for f in (M.l2_per_sample, M.fourier_diff_per_sample, M.hausdorff_per_sample):
        ab, ba = f(a, b, v), f(b, a, v)
        assert np.all(ab >= 0)
        np.testing.assert_allclose(ab, ba, rtol=1e-12, atol=1e-12)


@settings(max_examples=60, deadline=None)
@given(batch(), st.floats(-np.pi, np.pi), st.tuples(coords, coords))
def test_rigid_motion_invariance(data, angle, shift):
    a, b, v = data
    ra, rb = _rigid(a, angle, np.array(shift)), _rigid(b, angle, np.array(shift))
    np.testing.assert_allclose(M.l2_per_sample(ra, rb, v), M.l2_per_sample(a, b, v), atol=1e-9)
    np.testing.assert_allclose(M.hausdorff_per_sample(ra, rb, v), M.hausdorff_per_sample(a, b, v), atol=1e-9)
    # Fourier magnitudes are invariant to a rotation about the origin (|F(e^{i phi} z)| = |F(z)|), not to a shift
    ra0, rb0 = _rigid(a, angle, 0.0), _rigid(b, angle, 0.0)
    np.testing.assert_allclose(M.fourier_diff_per_sample(ra0, rb0, v), M.fourier_diff_per_sample(a, b, v), atol=1e-7)


@settings(max_examples=60, deadline=None)
@given(batch())
def test_hausdorff_bounds(data):
    a, b, v = data
    h = M.hausdorff_per_sample(a, b, v)
    pointwise = np.where(v, np.linalg.norm(a - b, axis=-1), 0.0)
    # the index-wise pairing of the two polylines is one correspondence: H <= largest paired distance
    assert np.all(h <= pointwise.max(axis=1) + 1e-9)
    # H >= the largest distance from a vertex of one polyline to the other polyline (GEOS distance)
    for i in range(a.shape[0]):
        n = v[i].sum()
        pa, pb = a[i, :n], b[i, :n]
        la, lb = _geom(pa), _geom(pb)
        vert = max(max(lb.distance(shapely.Point(p)) for p in pa), max(la.distance(shapely.Point(p)) for p in pb))
        assert h[i] >= vert - 1e-9


def test_hausdorff_interior_maximum_against_shapely():
    # a case found by search where the symmetric maximum lies inside a segment: vertices alone give
    # sqrt(5) = 2.236, the polylines are 2.564 apart (GEOS, densified to 1e-4 of each segment)
    a = np.array([[[0.0, 3.0], [-2.0, 2.0], [1.0, -3.0]]])
    b = np.array([[[-1.0, 3.0], [0.0, -3.0], [2.0, 2.0]]])
    v = np.ones((1, 3), dtype=bool)
    ref = shapely.hausdorff_distance(shapely.LineString(a[0]), shapely.LineString(b[0]), densify=1e-4)
    assert M.hausdorff_per_sample(a, b, v, subdiv=1)[0] < ref - 0.3
    np.testing.assert_allclose(M.hausdorff_per_sample(a, b, v)[0], ref, atol=6.0 / 16 / 2)
    np.testing.assert_allclose(M.hausdorff_per_sample(a, b, v, subdiv=512)[0], ref, atol=np.sqrt(34) / 512 / 2)


@pytest.mark.filterwarnings("ignore:divide by zero")
@settings(max_examples=40, deadline=None)
@given(batch(n_max=2, q_max=8))
def test_hausdorff_matches_independent_oracles(data):
    a, b, v = data
    h = M.hausdorff_per_sample(a, b, v, subdiv=64)
    for i in range(a.shape[0]):
        n = v[i].sum()
        pa, pb = a[i, :n], b[i, :n]
        if n == 1:
            np.testing.assert_allclose(h[i], np.linalg.norm(pa[0] - pb[0]), atol=1e-9)
            continue
        # shapely (GEOS): densified vertices of each line against the other line's segments, both ways
        g = shapely.hausdorff_distance(_geom(pa), _geom(pb), densify=1 / 64)
        # scipy: point sets of both polylines resampled very densely
        da, db = M._densify(pa[None], 400)[0], M._densify(pb[None], 400)[0]
        s = max(directed_hausdorff(da, db)[0], directed_hausdorff(db, da)[0])
        seg = max(np.linalg.norm(np.diff(pa, axis=0), axis=1).max(), np.linalg.norm(np.diff(pb, axis=0), axis=1).max())
        np.testing.assert_allclose(h[i], g, atol=seg / 64 + 1e-9)
        np.testing.assert_allclose(h[i], s, atol=seg / 64 + seg / 400 + 1e-9)


@settings(max_examples=60, deadline=None)
@given(batch(), st.integers(1, 5))
def test_padding_content_is_irrelevant(data, seed):
    a, b, v = data
    rng = np.random.default_rng(seed)
    a2, b2 = a.copy(), b.copy()
    a2[~v] = rng.normal(0, 100, (int((~v).sum()), 2))
    b2[~v] = rng.normal(0, 100, (int((~v).sum()), 2))
    for f in (M.l2_per_sample, M.fourier_diff_per_sample, M.hausdorff_per_sample):
        np.testing.assert_allclose(f(a2, b2, v), f(a, b, v), atol=1e-9)


@settings(max_examples=60, deadline=None)
@given(batch())
def test_fourier_matches_plain_fft(data):
    a, b, v = data
    got = M.fourier_diff_per_sample(a, b, v)
    for i in range(a.shape[0]):
        n = v[i].sum()
        fa = np.abs(np.fft.fft(a[i, :n, 0] + 1j * a[i, :n, 1]))
        fb = np.abs(np.fft.fft(b[i, :n, 0] + 1j * b[i, :n, 1]))
        k = min(10, n)
        np.testing.assert_allclose(got[i], np.linalg.norm(fa[:k] - fb[:k]), rtol=1e-9, atol=1e-9)


angles = st.floats(-10.0, 10.0, allow_nan=False)


@settings(max_examples=60, deadline=None)
@given(arrays(np.float64, (3, 7), elements=angles), arrays(np.float64, (3, 7), elements=angles), angles,
       st.integers(-3, 3))
def test_ahe_invariances(p, g, common, turns):
    v = np.ones(p.shape, dtype=bool)
    base = M.ahe_per_sample(p, g, v)
    assert np.all((base >= 0) & (base <= 180 + 1e-9))
    np.testing.assert_allclose(M.ahe_per_sample(p + common, g + common, v), base, atol=1e-6)
    np.testing.assert_allclose(M.ahe_per_sample(p + 2 * np.pi * turns, g, v), base, atol=1e-6)
    np.testing.assert_allclose(M.ahe_per_sample(g, p, v), base, atol=1e-6)


motions = arrays(np.int8, (3, 15), elements=st.sampled_from([-1, 0, 1]))


@settings(max_examples=80, deadline=None)
@given(motions, st.integers(1, 15))
def test_shift_mask_matches_a_plain_loop(m, length):
    v = np.zeros(m.shape, dtype=bool)
    v[:, :length] = True
    got = M.shift_mask(m, v)
    for i in range(m.shape[0]):
        expect, last = np.zeros(m.shape[1], dtype=bool), 0
        for k in range(length):
            if m[i, k] != 0:
                expect[k] = last != 0 and m[i, k] != last
                last = m[i, k]
        np.testing.assert_array_equal(got[i], expect)
    # negating every state, or inserting a stationary pause, never changes the number of shifts
    np.testing.assert_array_equal(M.shift_mask(-m, v), got)
    paused = np.insert(m, 3, 0, axis=1)
    vp = np.insert(v, 3, v[:, 3], axis=1)
    np.testing.assert_array_equal(M.shift_mask(paused, vp).sum(1), got.sum(1))


@settings(max_examples=60, deadline=None)
@given(motions, motions)
def test_motion_accuracy_bounds_and_identity(a, b):
    v = np.ones(a.shape, dtype=bool)
    acc = M.motion_accuracy(a, b, v)
    if (b != 0).any():
        assert 0.0 <= acc <= 1.0
        assert M.motion_accuracy(np.where(b == 0, 1, b), b, v) == 1.0
    else:
        assert np.isnan(acc)


@settings(max_examples=40, deadline=None)
@given(batch(), motions)
def test_identical_shift_predictions_score_zero(data, m):
    a, _, v = data
    n, q = a.shape[:2]
    mm = np.resize(m, (n, q))
    r = M.shift_errors(a, a, mm, mm, v)
    assert np.all(r["missed"] == 0) and np.all(r["spurious"] == 0)
    np.testing.assert_array_equal(np.isfinite(r["error_m"]).sum(1), r["gt_count"])
    np.testing.assert_allclose(np.nan_to_num(r["error_m"]), 0.0)
