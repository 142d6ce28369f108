"""Open-loop planning metrics of the SunnyParking paper, as pure numpy functions on arrays.

Every function takes a batch of ``N`` samples of ``Q`` future waypoints, all in the ``base_link`` frame
of the sample's current frame (metres, radians):

* ``pred_xy``, ``gt_xy``     (N, Q, 2) float, metres
* ``pred_yaw``, ``gt_yaw``   (N, Q) float, radians
* ``pred_motion``, ``gt_motion`` (N, Q) int: +1 forward, -1 reverse, 0 stationary (ground truth only)
* ``valid``                  (N, Q) bool: False on padding past the episode's end. ``valid`` must be a
  *prefix* mask (padding only at the end of a row), which is what padding past an episode's end gives.

Definitions (the paper's Sec. "Evaluation Metrics", with the choices it leaves open written down):

* **L2** — mean Euclidean distance between corresponding valid waypoints of one sample; the batch figure
  is the mean over samples (every sample weighs the same, as Fourier and Hausdorff do).
* **Fourier descriptor difference** — ``|| |F(z_pred)[:10]| - |F(z_gt)[:10]| ||_2`` with
  ``z = x + i y`` over the sample's valid waypoints and ``F`` numpy's unnormalised FFT (the DC term
  included, so the figure is sensitive to position as well as shape — the paper's values of ~19 for
  ~1 m L2 over 30 points imply exactly that). Rows with fewer than 10 valid points use all their
  coefficients and zeros for the rest (identically for both trajectories).
* **Hausdorff** — symmetric Hausdorff distance between the two *polylines* (not their vertex sets):
  waypoints are sampled in time at 5 Hz, so a vertex-set distance would charge a pure timing offset along
  an identical path. Each directed term measures the distance from points of one polyline to the
  segments of the other (exact point-to-segment distance); the points are the vertices plus
  ``subdiv - 1`` evenly spaced points inside every segment, so the result is below the continuous value
  by at most half the longest segment divided by ``subdiv`` (default 16: < 2 cm for 0.6 m segments).
* **AHE** — mean absolute wrapped heading difference in degrees over valid waypoints, mean over samples.
* **Motion-state accuracy** — share of valid waypoints whose dominant predicted state (forward /
  backward) equals the true one, pooled over all such waypoints of the batch (the paper's
  ``1/(B N) sum sum 1(c_hat = c)``). Waypoints whose true state is stationary (0) are not scored: the
  model predicts only the two directional states (paper, "Goal Serialization").
* **Gear-shift points** — see :func:`shift_mask`: a shift is a change of direction between two
  consecutive *directional* valid waypoints; stationary waypoints between them are skipped, and a
  stationary pause without a change of direction is no shift. The shift point is the first waypoint
  in the new direction; its position is taken from the trajectory the motion sequence belongs to.
* **Matching rule** — the n-th true shift of a sample is matched to the n-th predicted shift of the
  same sample when the prediction has at least n shifts; a true shift without a partner is *missed*, a
  predicted shift beyond the true count is *spurious*. Both are counted, neither enters the error.
* **k-shot category of a window** — ``k = 1 + number of true shifts among the window's valid
  waypoints``; the kS[P_n] table groups matched pairs by (k, n). ``M_avg(kS)`` is the mean over the n
  that have pairs of the per-n mean errors (paper eq. for M_avg); the overall ``shift_error_m`` is the
  mean over all matched pairs. The paper's own figures fit this reading: its "Avg." (1.152 m) lies
  above the plain mean of its six per-shift errors (1.038 m) and near 2S[P1] (1.211 m), as a pooled mean
  must when most 6 s windows hold a single shift — with categories by episode its 306 four-shot
  episodes would pull the average towards the 4S errors (0.8-1.1 m). The episode's own shot category
  (``shots``, from the episode metadata) groups the ``by_shots`` blocks of :func:`summarize`.
  Only waypoints valid in the ground truth count, for predicted shifts too; a change of direction
  between the current frame and the first waypoint is not inside the window and is no shift.
* **Shift-count accuracy** — share of samples whose predicted number of shifts equals the true one.
"""

from __future__ import annotations

import numpy as np

from model.data.motion import motion_from_path, motion_from_probs, shift_mask  # noqa: F401 (part of this API)
from parksim.geometry import wrap_angle

FOURIER_COEFFS = 10
HAUSDORFF_SUBDIV = 16
NEAR_1S = 5  # waypoints in the first second at the 5 Hz recording rate (l2_1s_m)
NEAR_2S = 10  # waypoints in the first two seconds (l2_2s_m)
MOVE_REACH = 0.5  # m, a ground truth reaching this far from the car is a move (false_stand_rate)
STAND_REACH = 0.1  # m, a prediction staying this close to the car is a stand (false_stand_rate)


# ----------------------------------------------------------------------------- checks


def _check(xy_a, xy_b, valid):
    xy_a = np.asarray(xy_a, dtype=np.float64)
    xy_b = np.asarray(xy_b, dtype=np.float64)
    valid = np.asarray(valid, dtype=bool)
    if xy_a.ndim != 3 or xy_a.shape[-1] != 2 or xy_a.shape != xy_b.shape:
        raise ValueError(f"trajectories must both be (N, Q, 2), got {xy_a.shape} and {xy_b.shape}")
    if valid.shape != xy_a.shape[:2]:
        raise ValueError(f"valid must be (N, Q) = {xy_a.shape[:2]}, got {valid.shape}")
    check_prefix(valid)
    return xy_a, xy_b, valid


def check_prefix(valid: np.ndarray) -> None:
    """Raise ``ValueError`` unless every row of ``valid`` (N, Q) is True then False (padding at the end)."""
    v = np.asarray(valid, dtype=bool)
    if v.shape[-1] > 1 and np.any(~v[..., :-1] & v[..., 1:]):
        raise ValueError("valid must be a prefix mask: padding only after the last valid waypoint")


def _edge_pad(xy: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """Replace padded waypoints by the row's last valid waypoint. xy (N, Q, 2), valid prefix (N, Q)."""
    n = valid.sum(axis=1)
    last = np.clip(n - 1, 0, None)
    idx = np.minimum(np.arange(xy.shape[1])[None, :], last[:, None])
    return np.take_along_axis(xy, idx[..., None], axis=1)


def _masked_row_mean(values: np.ndarray, valid: np.ndarray) -> np.ndarray:
    n = valid.sum(axis=1)
    s = np.where(valid, values, 0.0).sum(axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(n > 0, s / np.maximum(n, 1), np.nan)


# ----------------------------------------------------------------------------- trajectory metrics


def l2_per_sample(pred_xy, gt_xy, valid) -> np.ndarray:
    """Mean pointwise distance per sample, metres. Returns (N,), NaN where a row has no valid waypoint."""
    pred_xy, gt_xy, valid = _check(pred_xy, gt_xy, valid)
    return _masked_row_mean(np.linalg.norm(pred_xy - gt_xy, axis=-1), valid)


def l2_prefix_per_sample(pred_xy, gt_xy, valid, k: int) -> np.ndarray:
    """L2 over the first ``k`` waypoints only (their valid ones), metres: at the 5 Hz recording rate k = 5
    is the first second (``l2_1s_m``), k = 10 the first two (``l2_2s_m``) -- the near horizon the closed
    loop is sensitive to. (N,), NaN where a row has no valid waypoint among the first ``k``."""
    pred_xy, gt_xy, valid = _check(pred_xy, gt_xy, valid)
    if k < 1:
        raise ValueError(f"k must be at least 1, got {k}")
    return l2_per_sample(pred_xy[:, :k], gt_xy[:, :k], valid[:, :k])


def error_by_horizon(pred_xy, gt_xy, valid) -> np.ndarray:
    """Mean pointwise distance at each waypoint index over the samples where it is valid, metres. (Q,),
    NaN where no sample has that waypoint."""
    pred_xy, gt_xy, valid = _check(pred_xy, gt_xy, valid)
    d = np.linalg.norm(pred_xy - gt_xy, axis=-1)
    n = valid.sum(axis=0)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(n > 0, np.where(valid, d, 0.0).sum(axis=0) / np.maximum(n, 1), np.nan)


def fourier_descriptor(xy, valid, n_coeffs: int = FOURIER_COEFFS) -> np.ndarray:
    """Magnitudes of the first ``n_coeffs`` FFT coefficients of x + iy over each row's valid waypoints.

    xy (N, Q, 2) metres, valid (N, Q) prefix mask. Returns (N, n_coeffs) in metres (unnormalised FFT);
    rows with fewer than ``n_coeffs`` valid waypoints are zero-filled, rows with none are NaN.
    """
    xy, _, valid = _check(xy, xy, valid)
    n = valid.sum(axis=1)
    out = np.full((xy.shape[0], n_coeffs), np.nan)
    for length in np.unique(n):  # one vectorised FFT per distinct valid length (at most Q of them)
        rows = np.nonzero(n == length)[0]
        if length == 0:
            continue
        z = xy[rows, :length, 0] + 1j * xy[rows, :length, 1]
        mag = np.abs(np.fft.fft(z, axis=1))[:, :n_coeffs]
        out[rows] = 0.0
        out[rows, : mag.shape[1]] = mag
    return out


def fourier_diff_per_sample(pred_xy, gt_xy, valid, n_coeffs: int = FOURIER_COEFFS) -> np.ndarray:
    """L2 norm of the difference of the two Fourier descriptors per sample (metres). Returns (N,)."""
    pred_xy, gt_xy, valid = _check(pred_xy, gt_xy, valid)
    d = fourier_descriptor(pred_xy, valid, n_coeffs) - fourier_descriptor(gt_xy, valid, n_coeffs)
    return np.linalg.norm(d, axis=1)


def _densify(xy: np.ndarray, subdiv: int) -> np.ndarray:
    """Points along each polyline: (N, Q, 2) -> (N, (Q - 1) * subdiv + 1, 2)."""
    a, b = xy[:, :-1], xy[:, 1:]
    t = (np.arange(subdiv) / subdiv)[None, None, :, None]
    inner = (a[:, :, None] + t * (b - a)[:, :, None]).reshape(xy.shape[0], -1, 2)
    return np.concatenate([inner, xy[:, -1:]], axis=1)


def _directed_to_polyline(points: np.ndarray, poly: np.ndarray) -> np.ndarray:
    """max over points of the distance to the polyline. points (N, M, 2), poly (N, Q, 2) -> (N,)."""
    if poly.shape[1] == 1:
        return np.sqrt(((points - poly) ** 2).sum(-1).max(axis=1))
    a = poly[:, None, :-1]  # (N, 1, S, 2)
    d = poly[:, None, 1:] - a
    dd = (d * d).sum(-1)  # (N, 1, S)
    px, py = points[..., 0][..., None] - a[..., 0], points[..., 1][..., None] - a[..., 1]  # (N, M, S)
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        t = (px * d[..., 0] + py * d[..., 1]) / np.where(dd > 0, dd, 1.0)
    t = np.clip(np.where(dd > 0, np.nan_to_num(t), 0.0), 0.0, 1.0)
    rx, ry = px - t * d[..., 0], py - t * d[..., 1]
    return np.sqrt((rx * rx + ry * ry).min(axis=2).max(axis=1))


def hausdorff_per_sample(pred_xy, gt_xy, valid, subdiv: int = HAUSDORFF_SUBDIV, chunk: int = 64) -> np.ndarray:
    """Symmetric Hausdorff distance between the valid parts of the two polylines, metres. Returns (N,).

    Padded waypoints are replaced by the last valid one, which adds only zero-length segments and
    repeated points and so leaves the distance unchanged. Rows with no valid waypoint are NaN.
    """
    pred_xy, gt_xy, valid = _check(pred_xy, gt_xy, valid)
    if subdiv < 1:
        raise ValueError("subdiv must be >= 1")
    a, b = _edge_pad(pred_xy, valid), _edge_pad(gt_xy, valid)
    out = np.empty(a.shape[0])
    for s in range(0, a.shape[0], chunk):
        pa, pb = a[s : s + chunk], b[s : s + chunk]
        da = _directed_to_polyline(_densify(pa, subdiv) if pa.shape[1] > 1 else pa, pb)
        db = _directed_to_polyline(_densify(pb, subdiv) if pb.shape[1] > 1 else pb, pa)
        out[s : s + chunk] = np.maximum(da, db)
    out[valid.sum(axis=1) == 0] = np.nan
    return out


def ahe_per_sample(pred_yaw, gt_yaw, valid) -> np.ndarray:
    """Mean absolute wrapped heading error per sample, **degrees**. yaw (N, Q) radians. Returns (N,)."""
    pred_yaw = np.asarray(pred_yaw, dtype=np.float64)
    gt_yaw = np.asarray(gt_yaw, dtype=np.float64)
    valid = np.asarray(valid, dtype=bool)
    if pred_yaw.shape != gt_yaw.shape or pred_yaw.shape != valid.shape or pred_yaw.ndim != 2:
        raise ValueError(f"yaw arrays and valid must all be (N, Q), got {pred_yaw.shape}, {gt_yaw.shape}, {valid.shape}")
    check_prefix(valid)
    err = np.degrees(np.abs(wrap_angle(pred_yaw - gt_yaw)))
    return _masked_row_mean(err, valid)


# ----------------------------------------------------------------------------- motion states


def motion_scores(pred_motion, gt_motion, valid) -> tuple[np.ndarray, np.ndarray]:
    """Per-waypoint correctness of the dominant state. All (N, Q); returns (correct, scored) bool arrays.

    ``scored`` = valid & (gt != 0); ``correct`` = scored & (pred == gt).
    """
    pred_motion, gt_motion = np.asarray(pred_motion), np.asarray(gt_motion)
    valid = np.asarray(valid, dtype=bool)
    if pred_motion.shape != gt_motion.shape or gt_motion.shape != valid.shape:
        raise ValueError("pred_motion, gt_motion and valid must all be (N, Q)")
    scored = valid & (gt_motion != 0)
    return scored & (pred_motion == gt_motion), scored


def motion_accuracy(pred_motion, gt_motion, valid) -> float:
    """Pooled share of scored waypoints (valid, true state directional) whose state is right; NaN if none."""
    correct, scored = motion_scores(pred_motion, gt_motion, valid)
    return float(correct.sum() / scored.sum()) if scored.any() else float("nan")


# ----------------------------------------------------------------------------- gear shifts


def shift_indices(mask) -> np.ndarray:
    """Waypoint indices of the shifts of each row, in order. mask (N, Q) bool -> (N, K) int, -1 padded.

    K is the largest shift count of the batch (at least 1).
    """
    mask = np.asarray(mask, dtype=bool)
    counts = mask.sum(axis=1)
    out = np.full((mask.shape[0], max(int(counts.max(initial=0)), 1)), -1, dtype=np.int64)
    rows, cols = np.nonzero(mask)
    ordinal = np.cumsum(mask, axis=1)[rows, cols] - 1
    out[rows, ordinal] = cols
    return out


def shift_errors(pred_xy, gt_xy, pred_motion, gt_motion, valid) -> dict[str, np.ndarray]:
    """Detected shifts and matched shift-point errors per sample.

    Returns a dict of arrays: ``gt_count`` (N,) and ``pred_count`` (N,) shift counts; ``error_m``
    (N, K) float, the distance between the n-th true shift point (from ``gt_xy``) and the n-th predicted
    one (from ``pred_xy``) for n = 1..K (K = the batch's largest true count), NaN where unmatched;
    ``missed`` (N,) true shifts without a partner; ``spurious`` (N,) predicted shifts beyond the true count.
    """
    pred_xy, gt_xy, valid = _check(pred_xy, gt_xy, valid)
    gm, pm = shift_mask(gt_motion, valid), shift_mask(pred_motion, valid)
    gi, pi = shift_indices(gm), shift_indices(pm)
    k = gi.shape[1]
    pi = np.concatenate([pi, np.full((pi.shape[0], max(k - pi.shape[1], 0)), -1)], axis=1)[:, :k]
    matched = (gi >= 0) & (pi >= 0)
    rows = np.arange(gt_xy.shape[0])[:, None]
    gp = gt_xy[rows, np.clip(gi, 0, None)]
    pp = pred_xy[rows, np.clip(pi, 0, None)]
    err = np.where(matched, np.linalg.norm(gp - pp, axis=-1), np.nan)
    gc, pc = gm.sum(axis=1), pm.sum(axis=1)
    return {
        "gt_count": gc,
        "pred_count": pc,
        "error_m": err,
        "missed": np.maximum(gc - pc, 0),
        "spurious": np.maximum(pc - gc, 0),
    }


# ----------------------------------------------------------------------------- aggregation


def false_stands(pred_xy, gt_xy, valid) -> tuple[np.ndarray, np.ndarray]:
    """The closed loop's "stands far from the goal" failure in open loop: per sample ``moving`` -- the ground
    truth reaches ``MOVE_REACH`` (0.5 m) or farther from the car (the origin of ``base_link``) on its valid
    waypoints -- and ``stands`` -- moving, yet the prediction stays within ``STAND_REACH`` (0.1 m) of the car
    on all of them (the follower then holds the car on the brake). (N,) bool each; ``false_stand_rate`` is
    ``stands.sum() / moving.sum()``."""
    pred_xy, gt_xy, valid = _check(pred_xy, gt_xy, valid)
    reach_gt = np.where(valid, np.linalg.norm(gt_xy, axis=-1), 0.0).max(axis=1)
    reach_pred = np.where(valid, np.linalg.norm(pred_xy, axis=-1), 0.0).max(axis=1)
    moving = reach_gt >= MOVE_REACH
    return moving, moving & (reach_pred < STAND_REACH)


def per_sample_metrics(pred_xy, gt_xy, pred_yaw, gt_yaw, pred_motion, gt_motion, valid) -> dict[str, np.ndarray]:
    """Every per-sample quantity the summaries are built from (shapes as in the module docstring).

    ``pred_yaw`` may be all NaN (a planner that predicts no heading): ``ahe_deg`` is then all NaN.
    A NaN predicted heading on some valid waypoints only is an error. Returns arrays ``l2_m``,
    ``fourier_diff``, ``hausdorff_m``, ``ahe_deg`` (N,), ``motion_correct`` / ``motion_scored`` (N,)
    counts, ``has_points`` (N,) bool, plus the arrays of :func:`shift_errors`.
    """
    pred_xy, gt_xy, valid = _check(pred_xy, gt_xy, valid)
    pred_yaw = np.asarray(pred_yaw, dtype=np.float64)
    yaw_nan = np.isnan(pred_yaw)
    if yaw_nan.all():
        ahe = np.full(valid.shape[0], np.nan)
    elif np.any(yaw_nan & valid):
        raise ValueError("pred_yaw is NaN on some valid waypoints but not all: a planner predicts headings or not")
    else:
        ahe = ahe_per_sample(np.nan_to_num(pred_yaw), gt_yaw, valid)
    correct, scored = motion_scores(pred_motion, gt_motion, valid)
    moving, stands = false_stands(pred_xy, gt_xy, valid)
    out = {
        "moving": moving,
        "false_stand": stands,
        "has_points": valid.any(axis=1),
        "l2_m": l2_per_sample(pred_xy, gt_xy, valid),
        "l2_1s_m": l2_prefix_per_sample(pred_xy, gt_xy, valid, NEAR_1S),
        "l2_2s_m": l2_prefix_per_sample(pred_xy, gt_xy, valid, NEAR_2S),
        "fourier_diff": fourier_diff_per_sample(pred_xy, gt_xy, valid),
        "hausdorff_m": hausdorff_per_sample(pred_xy, gt_xy, valid),
        "ahe_deg": ahe,
        "motion_correct": correct.sum(axis=1),
        "motion_scored": scored.sum(axis=1),
    }
    out.update(shift_errors(pred_xy, gt_xy, pred_motion, gt_motion, valid))
    return out


def _num(x) -> float | None:
    """A JSON-safe float: None for NaN / empty."""
    x = float(x)
    return None if not np.isfinite(x) else x


def _nanmean(x) -> float | None:
    x = np.asarray(x, dtype=np.float64)
    x = x[np.isfinite(x)]
    return _num(x.mean()) if x.size else None


def _block(ps: dict[str, np.ndarray], sel: np.ndarray) -> dict:
    sel = sel & ps["has_points"]
    scored = int(ps["motion_scored"][sel].sum())
    err = ps["error_m"][sel]
    return {
        "samples": int(sel.sum()),
        "l2_m": _nanmean(ps["l2_m"][sel]),
        "l2_1s_m": _nanmean(ps["l2_1s_m"][sel]),
        "l2_2s_m": _nanmean(ps["l2_2s_m"][sel]),
        "false_stand_rate": _num(ps["false_stand"][sel].sum() / ps["moving"][sel].sum()) if ps["moving"][sel].any()
        else None,
        "moving_samples": int(ps["moving"][sel].sum()),
        "fourier_diff": _nanmean(ps["fourier_diff"][sel]),
        "hausdorff_m": _nanmean(ps["hausdorff_m"][sel]),
        "ahe_deg": _nanmean(ps["ahe_deg"][sel]),
        "motion_accuracy": _num(ps["motion_correct"][sel].sum() / scored) if scored else None,
        "motion_waypoints": scored,
        "shift_error_m": _nanmean(err),
        "shift_pairs": int(np.isfinite(err).sum()),
        "shifts_true": int(ps["gt_count"][sel].sum()),
        "shifts_predicted": int(ps["pred_count"][sel].sum()),
        "shifts_missed": int(ps["missed"][sel].sum()),
        "shifts_spurious": int(ps["spurious"][sel].sum()),
        "shift_count_accuracy": _num(np.mean(ps["gt_count"][sel] == ps["pred_count"][sel])) if sel.any() else None,
    }


def _shift_table(ps: dict[str, np.ndarray], sel: np.ndarray) -> dict:
    """kS[P_n] table over the selected samples, k = 1 + true shifts in the window (see module docstring)."""
    sel = sel & ps["has_points"]
    table = {}
    for k in range(1, int(ps["gt_count"][sel].max(initial=0)) + 2):
        rows = sel & (ps["gt_count"] == k - 1)
        if not rows.any():
            continue
        entry: dict = {
            "samples": int(rows.sum()),
            "count_accuracy": _num(np.mean(ps["pred_count"][rows] == k - 1)),
            "spurious": int(ps["spurious"][rows].sum()),
        }
        per_n = []
        for n in range(1, k):
            e = ps["error_m"][rows, n - 1]
            pairs = int(np.isfinite(e).sum())
            entry[f"P{n}"] = {"error_m": _nanmean(e), "pairs": pairs, "missed": int(rows.sum()) - pairs}
            if pairs:
                per_n.append(entry[f"P{n}"]["error_m"])
        if k > 1:
            entry["avg_m"] = _num(np.mean(per_n)) if per_n else None
        table[f"{k}S"] = entry
    return table


def summarize(pred_xy, gt_xy, pred_yaw, gt_yaw, pred_motion, gt_motion, valid, shots=None) -> dict:
    """All metrics of a batch as a JSON-ready dict (None where a figure is undefined).

    Top level: the figures of :func:`_block` over every sample with at least one valid waypoint
    (``l2_m``, ``l2_1s_m`` / ``l2_2s_m`` (first 5 / 10 waypoints), ``false_stand_rate`` (of the
    ``moving_samples``, those predicted standing: :func:`false_stands`), ``fourier_diff``, ``hausdorff_m``, ``ahe_deg``, ``motion_accuracy``, ``shift_error_m``,
    ``shift_count_accuracy`` and counts), ``shift_table`` (the kS[P_n] table, k from the window's true
    shifts), ``shift_error_by_nth`` ({"P1": m, ...} over all windows), ``l2_by_horizon_m`` (Q,) the
    mean error at each waypoint index (:func:`error_by_horizon`). With ``shots`` (N,) int — the
    shot category of each sample's episode (1..4) — also ``by_shots``: {"1": block + its shift_table, ...}.
    """
    ps = per_sample_metrics(pred_xy, gt_xy, pred_yaw, gt_yaw, pred_motion, gt_motion, valid)
    everything = np.ones(ps["has_points"].shape, dtype=bool)
    out = _block(ps, everything)
    out["shift_table"] = _shift_table(ps, everything)
    out["l2_by_horizon_m"] = [_num(x) for x in error_by_horizon(pred_xy, gt_xy, valid)]
    out["shift_error_by_nth"] = {
        f"P{n + 1}": _nanmean(ps["error_m"][ps["has_points"], n]) for n in range(ps["error_m"].shape[1])
    }
    if shots is not None:
        shots = np.asarray(shots)
        if shots.shape != everything.shape:
            raise ValueError(f"shots must be (N,) = {everything.shape}, got {shots.shape}")
        out["by_shots"] = {}
        for s in np.unique(shots):
            block = _block(ps, shots == s)
            block["shift_table"] = _shift_table(ps, shots == s)
            out["by_shots"][str(int(s))] = block
    return out
