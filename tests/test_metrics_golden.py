"""Golden values of model.evaluation.metrics on hand-built trajectories; every expected figure is worked out in a comment."""

from __future__ import annotations

import json

import numpy as np
import pytest

from model.evaluation import metrics as M

Q = 30


def line(spacing=0.5, q=Q):
    """Straight line along +x: x = 0, 0.5, ..., 14.5 m, y = 0. Shape (1, q, 2)."""
    x = spacing * np.arange(q)
    return np.stack([x, np.zeros(q)], -1)[None]


def allvalid(q=Q, n=1):
    return np.ones((n, q), dtype=bool)


def test_line_offset_sideways_by_one_metre():
    gt = line()
    pred = gt + np.array([0.0, 1.0])
    v = allvalid()
    # every pair of waypoints is 1 m apart -> L2 = 1
    assert M.l2_per_sample(pred, gt, v)[0] == pytest.approx(1.0)
    # two parallel segments of equal extent 1 m apart -> Hausdorff = 1
    assert M.hausdorff_per_sample(pred, gt, v)[0] == pytest.approx(1.0)
    # a constant offset c changes only the DC term: F0(pred) = F0(gt) + 30 c.
    # F0(gt) = sum x = 0.5 * (0 + ... + 29) = 0.5 * 435 = 217.5; |F0(pred)| = |217.5 + 30 i| = sqrt(48206.25)
    expected = np.sqrt(217.5**2 + 30.0**2) - 217.5  # = 2.05925...
    assert M.fourier_diff_per_sample(pred, gt, v)[0] == pytest.approx(expected, rel=1e-9)


def test_line_offset_along_by_one_metre_fourier_is_thirty():
    gt = line()
    pred = gt + np.array([1.0, 0.0])
    v = allvalid()
    # offset along the line: |F0| grows from 217.5 to 247.5, every other coefficient keeps its magnitude -> 30
    assert M.fourier_diff_per_sample(pred, gt, v)[0] == pytest.approx(30.0)
    assert M.l2_per_sample(pred, gt, v)[0] == pytest.approx(1.0)
    # polylines [0, 14.5] and [1, 15.5] on the x axis: the uncovered ends are 1 m long -> Hausdorff = 1
    assert M.hausdorff_per_sample(pred, gt, v)[0] == pytest.approx(1.0)


def test_hausdorff_is_between_polylines_not_vertices():
    gt = line()
    # the same segment [0, 14.5] sampled unevenly (x = 14.5 (k/29)^2): identical polyline, different timing
    x = 14.5 * (np.arange(Q) / (Q - 1)) ** 2
    pred = np.stack([x, np.zeros(Q)], -1)[None]
    v = allvalid()
    assert M.hausdorff_per_sample(pred, gt, v)[0] == pytest.approx(0.0, abs=1e-12)
    assert M.l2_per_sample(pred, gt, v)[0] > 1.0  # timing differs a lot


def test_hausdorff_v_shape():
    # gt (0,0)-(1,1)-(2,0), pred straight (0,0)-(1,0)-(2,0).
    # gt's apex (1,1) is 1 m from the straight line; pred's midpoint (1,0) is 1/sqrt(2) from the V -> H = 1
    gt = np.array([[[0.0, 0.0], [1.0, 1.0], [2.0, 0.0]]])
    pred = np.array([[[0.0, 0.0], [1.0, 0.0], [2.0, 0.0]]])
    assert M.hausdorff_per_sample(pred, gt, allvalid(3))[0] == pytest.approx(1.0)
    # and the directed pred -> gt term alone is 1/sqrt(2), reached at a vertex of pred
    assert M._directed_to_polyline(pred, gt)[0] == pytest.approx(1 / np.sqrt(2))


def test_hausdorff_interior_maximum_needs_densifying():
    # A = (0,0)-(2,0); B = (0,0)-(1,-1)-(1,1)-(2,0). Both vertices of A lie on B, so a vertex-only
    # directed distance A->B is 0. For a = (x, 0), 0 <= x <= 1: d to segment (0,0)-(1,-1) (line y = -x)
    # is x / sqrt(2), d to x = 1 is 1 - x; the minimum of the two peaks where x / sqrt(2) = 1 - x,
    # x = sqrt(2) / (1 + sqrt(2)), d = 1 - x = sqrt(2) - 1 = 0.41421 (and symmetrically on [1, 2]).
    a = np.array([[[0.0, 0.0], [2.0, 0.0]]])
    b = np.array([[[0.0, 0.0], [1.0, -1.0], [1.0, 1.0], [2.0, 0.0]]])
    assert M._directed_to_polyline(a, b)[0] == pytest.approx(0.0)
    dense = M._directed_to_polyline(M._densify(a, 64), b)[0]
    # 64 pieces of 2/64 m: the densified value is at most half a piece (1/64 m) below the true one
    assert np.sqrt(2) - 1 - 1 / 64 <= dense <= np.sqrt(2) - 1 + 1e-12


def test_ahe_ninety_degrees_and_wrapping():
    gt_yaw = np.zeros((1, Q))
    v = allvalid()
    # a 90 degree offset everywhere -> AHE 90
    assert M.ahe_per_sample(gt_yaw + np.pi / 2, gt_yaw, v)[0] == pytest.approx(90.0)
    # 350 degrees is -10 degrees once wrapped -> AHE 10
    assert M.ahe_per_sample(gt_yaw + np.radians(350), gt_yaw, v)[0] == pytest.approx(10.0)
    # true 179 deg vs predicted -179 deg: 2 degrees apart across the wrap
    assert M.ahe_per_sample(np.full((1, Q), np.radians(-179)), np.full((1, Q), np.radians(179)), v)[0] == pytest.approx(2.0)


def test_padding_is_ignored():
    gt = line()
    pred = gt + np.array([0.0, 1.0])
    pred[0, 20:] = 1e3  # garbage past the end of the episode
    v = allvalid()
    v[0, 20:] = False
    assert M.l2_per_sample(pred, gt, v)[0] == pytest.approx(1.0)
    assert M.hausdorff_per_sample(pred, gt, v)[0] == pytest.approx(1.0)
    # 20 valid points, sideways offset 1: F0(gt) = 0.5 * (0 + ... + 19) = 95, |F0(pred)| = |95 + 20 i|
    assert M.fourier_diff_per_sample(pred, gt, v)[0] == pytest.approx(np.hypot(95.0, 20.0) - 95.0)


def test_non_prefix_valid_is_refused():
    v = allvalid()
    v[0, 3] = False
    with pytest.raises(ValueError, match="prefix"):
        M.l2_per_sample(line(), line(), v)


def test_motion_accuracy_golden():
    gt = np.ones((1, Q), dtype=int)
    gt[0, 5:8] = 0  # stationary: not scored
    v = allvalid()
    v[0, 25:] = False  # padding: not scored
    pred = np.ones((1, Q), dtype=int)
    pred[0, 20:] = -1  # wrong on waypoints 20..24 (5 scored ones), padded ones don't count
    # scored waypoints: 25 valid - 3 stationary = 22; wrong: 20..24 = 5 -> 17 / 22
    assert M.motion_accuracy(pred, gt, v) == pytest.approx(17 / 22)


def test_motion_from_probs():
    probs = np.array([[0.9, 0.1], [0.2, 0.8], [0.5, 0.5]])
    np.testing.assert_array_equal(M.motion_from_probs(probs), [1, -1, 1])


def test_shift_detection_skips_stationary():
    m = np.array([[1, 1, 0, 0, -1, -1, 0, -1, 1, 0, 1, -1]])
    v = np.ones_like(m, dtype=bool)
    v[0, 11] = False  # the last change falls in the padding and is not a shift
    # +1 -> (pause) -> -1 at 4; -1 (pause) -1 no shift; -1 -> +1 at 8; +1 (pause) +1 no shift
    np.testing.assert_array_equal(np.nonzero(M.shift_mask(m, v)[0])[0], [4, 8])
    np.testing.assert_array_equal(M.shift_indices(M.shift_mask(m, v)), [[4, 8]])


def test_shift_error_index_10_vs_12_is_one_metre():
    gt_xy = line()  # 0.5 m spacing
    gt_m = np.ones((1, Q), dtype=int)
    gt_m[0, 10:] = -1  # true shift at waypoint 10 (x = 5.0)
    pr_m = np.ones((1, Q), dtype=int)
    pr_m[0, 12:] = -1  # predicted shift at waypoint 12 (x = 6.0)
    r = M.shift_errors(gt_xy, gt_xy, pr_m, gt_m, allvalid())
    assert r["error_m"][0, 0] == pytest.approx(1.0)  # |6.0 - 5.0|
    assert r["gt_count"][0] == 1 and r["pred_count"][0] == 1
    assert r["missed"][0] == 0 and r["spurious"][0] == 0


def test_shift_matching_rule_missed_and_spurious():
    xy = line()
    gt_m = np.ones((2, Q), dtype=int)
    gt_m[:, 10:20] = -1  # two true shifts per row: at 10 (-> rev) and at 20 (-> fwd)
    pr_m = np.ones((2, Q), dtype=int)
    pr_m[0, 12:] = -1  # row 0: one predicted shift at 12 -> P1 matched (1.0 m), P2 missed
    pr_m[1, 8:14] = -1
    pr_m[1, 16:18] = -1
    pr_m[1, 26:] = -1  # row 1: shifts at 8, 14, 16, 18, 26: P1 8 vs 10 (1 m), P2 14 vs 20 (3 m), 3 spurious
    r = M.shift_errors(np.concatenate([xy, xy]), np.concatenate([xy, xy]), pr_m, gt_m, allvalid(n=2))
    np.testing.assert_allclose(r["error_m"], [[1.0, np.nan], [1.0, 3.0]])
    np.testing.assert_array_equal(r["missed"], [1, 0])
    np.testing.assert_array_equal(r["spurious"], [0, 3])


def test_motion_from_path_cusp():
    # forward 0.5 .. 5.0 m along +x (10 steps), then back to 0.5 m: the 11th waypoint starts the reverse
    x = np.concatenate([0.5 * np.arange(1, 11), 5.0 - 0.5 * np.arange(1, 10)])
    xy = np.stack([x, np.zeros_like(x)], -1)[None]
    v = np.ones((1, x.size), dtype=bool)
    expect = np.r_[np.ones(10), -np.ones(9)]
    np.testing.assert_array_equal(M.motion_from_path(xy, v)[0], expect)
    # with headings all 0 (facing +x): the same by projection
    np.testing.assert_array_equal(M.motion_from_path(xy, v, yaw=np.zeros((1, x.size)))[0], expect)
    # starting in reverse: the first step goes to -0.5 m
    np.testing.assert_array_equal(M.motion_from_path(-xy, v)[0], -expect)


def test_summarize_tables_and_json():
    xy = np.concatenate([line()] * 3)
    v = allvalid(n=3)
    gt_m = np.ones((3, Q), dtype=int)
    gt_m[0, 10:] = -1  # sample 0: one true shift (2S window) at 10
    gt_m[1, 10:20] = -1  # sample 1: two true shifts (3S window) at 10, 20
    #                      sample 2: no shift (1S window)
    pr_m = gt_m.copy()
    pr_m[0, 10:12] = 1  # sample 0 predicted shift at 12 -> 1.0 m
    pr_m[1, 20:24] = -1  # sample 1: P1 exact (0 m), P2 at 24 vs 20 -> 2.0 m
    pred_xy = xy + np.array([0.0, 1.0])  # L2 = Hausdorff = 1 everywhere; a shift point d m along the
    # line from the true one and 1 m to the side is sqrt(d^2 + 1) away
    yaw = np.zeros((3, Q))
    s = M.summarize(pred_xy, xy, yaw, yaw, pr_m, gt_m, v, shots=np.array([2, 3, 3]))
    json.dumps(s, allow_nan=False)
    assert s["samples"] == 3
    assert s["l2_m"] == pytest.approx(1.0) and s["hausdorff_m"] == pytest.approx(1.0) and s["ahe_deg"] == 0.0
    e0, e1, e2 = np.hypot(1.0, 1.0), np.hypot(0.0, 1.0), np.hypot(2.0, 1.0)
    assert s["shift_error_m"] == pytest.approx((e0 + e1 + e2) / 3)  # pooled over the 3 matched pairs
    t = s["shift_table"]
    assert t["1S"]["samples"] == 1 and t["1S"]["count_accuracy"] == 1.0
    assert t["2S"]["P1"]["error_m"] == pytest.approx(e0)
    assert t["3S"]["P1"]["error_m"] == pytest.approx(e1) and t["3S"]["P2"]["error_m"] == pytest.approx(e2)
    assert t["3S"]["avg_m"] == pytest.approx((e1 + e2) / 2)
    assert s["shift_count_accuracy"] == 1.0
    # motion: sample 0 wrong at 10, 11; sample 1 wrong at 20..23 -> 6 wrong of 90
    assert s["motion_accuracy"] == pytest.approx(84 / 90)
    assert set(s["by_shots"]) == {"2", "3"}
    assert s["by_shots"]["3"]["samples"] == 2
    assert s["by_shots"]["3"]["shift_error_m"] == pytest.approx((e1 + e2) / 2)
    assert s["by_shots"]["2"]["motion_accuracy"] == pytest.approx(28 / 30)


def test_summarize_without_heading_predictions():
    xy = line()
    m = np.ones((1, Q), dtype=int)
    s = M.summarize(xy, xy, np.full((1, Q), np.nan), np.zeros((1, Q)), m, m, allvalid())
    assert s["ahe_deg"] is None and s["l2_m"] == 0.0
    part = np.zeros((1, Q))
    part[0, 3] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        M.summarize(xy, xy, part, np.zeros((1, Q)), m, m, allvalid())


def test_rows_without_valid_waypoints_are_left_out():
    gt = np.concatenate([line(), line()])
    pred = gt + np.array([0.0, 2.0])
    v = allvalid(n=2)
    v[1] = False  # an empty window (cannot happen in the dataset, but must not count as a zero)
    m = np.ones((2, Q), dtype=int)
    s = M.summarize(pred, gt, np.zeros((2, Q)), np.zeros((2, Q)), m, m, v, shots=np.array([1, 2]))
    assert s["samples"] == 1 and s["l2_m"] == pytest.approx(2.0) and s["hausdorff_m"] == pytest.approx(2.0)
    assert s["by_shots"]["2"]["samples"] == 0 and s["by_shots"]["2"]["l2_m"] is None


def test_near_horizon_l2_of_an_error_growing_along_the_horizon():
    gt = np.concatenate([line(), line()])
    v = allvalid(n=2)
    v[1, 3:] = False  # sample 1: only 3 valid waypoints
    grow = 0.1 * np.arange(Q)  # waypoint i is 0.1 i m to the side
    pred = gt + np.stack([np.zeros(Q), grow], -1)[None]
    l1 = M.l2_prefix_per_sample(pred, gt, v, 5)
    l2 = M.l2_prefix_per_sample(pred, gt, v, 10)
    # sample 0: mean(0, .1, .2, .3, .4) = 0.2 over 1 s; mean(0 .. .9) = 0.45 over 2 s; mean(0 .. 2.9) = 1.45
    # sample 1: only waypoints 0, 1, 2 valid -> mean(0, .1, .2) = 0.1 in both windows
    assert l1 == pytest.approx([0.2, 0.1]) and l2 == pytest.approx([0.45, 0.1])
    yaw = np.zeros((2, Q))
    m = np.ones((2, Q), dtype=int)
    s = M.summarize(pred, gt, yaw, yaw, m, m, v)
    assert s["l2_1s_m"] == pytest.approx(0.15) and s["l2_2s_m"] == pytest.approx(0.275)
    assert s["l2_m"] == pytest.approx((1.45 + 0.1) / 2)
    # error by horizon: waypoints 0..2 seen by both samples (equal error), the rest by sample 0 alone
    assert s["l2_by_horizon_m"] == pytest.approx(list(grow))
    v[:, :] = False
    assert np.isnan(M.error_by_horizon(pred, gt, v)).all()
    assert np.isnan(M.l2_prefix_per_sample(pred, gt, v, 5)).all()


def test_false_stands_golden():
    # three samples, 4 waypoints: the expert moves 1.5 m / moves 1.5 m / stands (reach 0.05 m)
    gt = np.array([[[0.5, 0], [1.0, 0], [1.5, 0], [1.5, 0]]] * 2 + [[[0.05, 0]] * 4], float)
    pred = np.array([[[0.02, 0], [0.05, 0], [0.09, 0], [0.0, 0.05]],  # reach 0.09 < 0.1: a false stand
                     [[0.02, 0], [0.05, 0], [0.11, 0], [0.11, 0]],  # reach 0.11: moves (badly), not a stand
                     [[0.0, 0]] * 4], float)  # the expert stands too: not counted
    valid = np.ones((3, 4), bool)
    moving, stands = M.false_stands(pred, gt, valid)
    assert moving.tolist() == [True, True, False] and stands.tolist() == [True, False, False]
    # only valid waypoints count: with the last two padded sample 0's truth reaches 1.0 m, still moving;
    # a truth cut to its first waypoint (0.5 m) is still a move, one of 0.05 m not
    v = valid.copy()
    v[0, 2:] = False
    v[1, 1:] = False
    moving, stands = M.false_stands(pred, gt, v)
    assert moving.tolist() == [True, True, False] and stands.tolist() == [True, True, False]
    s = M.summarize(pred, gt, np.full((3, 4), np.nan), np.zeros((3, 4)), np.ones((3, 4)), np.ones((3, 4)), valid)
    assert s["moving_samples"] == 2 and s["false_stand_rate"] == pytest.approx(0.5)
