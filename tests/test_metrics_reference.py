"""An independent, loop-by-loop recomputation of the evaluation figures from prediction arrays.

``reference_summary`` shares no code with ``model.evaluation.metrics``: plain Python loops, numpy's FFT and GEOS
(shapely) for the Hausdorff distance. The tests here compare it with ``model.evaluation.metrics.summarize`` on
synthetic predictions; ``test_metrics_evaluate.py`` compares it with the JSON of a real evaluation run.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import shapely

from model.evaluation import metrics as M
from parksim.geometry import wrap_angle

SUBDIV = 16  # model.evaluation.metrics' default densification: the tolerance of the Hausdorff comparison


def _geom(points):
    if np.all(points == points[0]):
        return shapely.Point(points[0])
    return shapely.LineString(points)


def _shifts(motion, n):
    out, last = [], 0
    for k in range(n):
        s = int(motion[k])
        if s != 0:
            if last != 0 and s != last:
                out.append(k)
            last = s
    return out


def _mean(xs):
    xs = [x for x in xs if x is not None and math.isfinite(x)]
    return sum(xs) / len(xs) if xs else None


def reference_samples(d: dict) -> list[dict]:
    """Per-sample figures computed one sample at a time."""
    rows = []
    for i in range(d["gt_xy"].shape[0]):
        n = int(d["valid"][i].sum())
        if n == 0:
            rows.append(None)
            continue
        p, g = d["pred_xy"][i, :n].astype(float), d["gt_xy"][i, :n].astype(float)
        l2 = float(np.mean([math.hypot(*(p[k] - g[k])) for k in range(n)]))
        fp = np.abs(np.fft.fft(p[:, 0] + 1j * p[:, 1]))[:10]
        fg = np.abs(np.fft.fft(g[:, 0] + 1j * g[:, 1]))[:10]
        fourier = float(math.sqrt(sum((a - b) ** 2 for a, b in zip(fp, fg))))
        haus = float(shapely.hausdorff_distance(_geom(p), _geom(g), densify=1 / 256)) if n > 1 else math.hypot(*(p[0] - g[0]))
        seg = max([0.0] + [math.hypot(*(p[k + 1] - p[k])) for k in range(n - 1)] + [math.hypot(*(g[k + 1] - g[k])) for k in range(n - 1)])
        if np.isnan(d["pred_yaw"][i]).all():
            ahe = None
        else:
            errs = []
            for k in range(n):
                e = (d["pred_yaw"][i, k] - d["gt_yaw"][i, k]) % (2 * math.pi)
                errs.append(math.degrees(min(e, 2 * math.pi - e)))
            ahe = sum(errs) / n
        scored = [k for k in range(n) if d["gt_motion"][i, k] != 0]
        correct = sum(1 for k in scored if d["pred_motion"][i, k] == d["gt_motion"][i, k])
        gs, ps = _shifts(d["gt_motion"][i], n), _shifts(d["pred_motion"][i], n)
        pairs = [math.hypot(*(d["gt_xy"][i, a] - d["pred_xy"][i, b])) for a, b in zip(gs, ps)]
        rows.append(dict(l2=l2, fourier=fourier, haus=haus, seg=seg, ahe=ahe, scored=len(scored), correct=correct,
                         gt_shifts=len(gs), pred_shifts=len(ps), pairs=pairs, shots=int(d["shots"][i])))
    return rows


def reference_block(rows: list[dict]) -> dict:
    rows = [r for r in rows if r is not None]
    scored = sum(r["scored"] for r in rows)
    pairs = [e for r in rows for e in r["pairs"]]
    return {
        "samples": len(rows),
        "l2_m": _mean([r["l2"] for r in rows]),
        "fourier_diff": _mean([r["fourier"] for r in rows]),
        "hausdorff_m": _mean([r["haus"] for r in rows]),
        "ahe_deg": _mean([r["ahe"] for r in rows]),
        "motion_accuracy": sum(r["correct"] for r in rows) / scored if scored else None,
        "shift_error_m": _mean(pairs),
        "shift_pairs": len(pairs),
        "shift_count_accuracy": _mean([float(r["gt_shifts"] == r["pred_shifts"]) for r in rows]) if rows else None,
    }


def reference_shift_table(rows: list[dict]) -> dict:
    rows = [r for r in rows if r is not None]
    table = {}
    for k in sorted({r["gt_shifts"] + 1 for r in rows}):
        group = [r for r in rows if r["gt_shifts"] == k - 1]
        entry = {"samples": len(group), "count_accuracy": _mean([float(r["pred_shifts"] == k - 1) for r in group])}
        means = []
        for n in range(1, k):
            errs = [r["pairs"][n - 1] for r in group if len(r["pairs"]) >= n]
            entry[f"P{n}"] = {"error_m": _mean(errs), "pairs": len(errs)}
            if errs:
                means.append(_mean(errs))
        if k > 1:
            entry["avg_m"] = _mean(means)
        table[f"{k}S"] = entry
    return table


def reference_summary(d: dict) -> tuple[dict, float]:
    """(the reference figures, the Hausdorff tolerance to allow for model.evaluation.metrics' densification)."""
    rows = reference_samples(d)
    out = reference_block(rows)
    out["shift_table"] = reference_shift_table(rows)
    out["by_shots"] = {str(s): reference_block([r for r in rows if r is not None and r["shots"] == s])
                       for s in sorted({r["shots"] for r in rows if r is not None})}
    tol = max([r["seg"] for r in rows if r is not None] + [0.0]) / (2 * SUBDIV) + 1e-6
    return out, tol


def assert_matches_reference(result: dict, d: dict) -> None:
    """Every figure of an evaluation result (``summarize`` output or the CLI's JSON) against the reference."""
    ref, tol = reference_summary(d)

    def close(a, b, key, atol=1e-6):
        if b is None:
            assert a is None, key
        else:
            assert a == pytest.approx(b, rel=1e-6, abs=atol), key

    def block(got, want, where):
        for key, value in want.items():
            close(got[key], value, f"{where}.{key}", atol=tol if key == "hausdorff_m" else 1e-6)

    block(result, {k: v for k, v in ref.items() if k not in ("shift_table", "by_shots")}, "top")
    assert set(result["shift_table"]) == set(ref["shift_table"])
    for k, want in ref["shift_table"].items():
        got = result["shift_table"][k]
        for key, value in want.items():
            if isinstance(value, dict):
                close(got[key]["error_m"], value["error_m"], f"{k}.{key}")
                assert got[key]["pairs"] == value["pairs"]
            else:
                close(got[key], value, f"{k}.{key}")
    assert set(result["by_shots"]) == set(ref["by_shots"])
    for s, want in ref["by_shots"].items():
        block(result["by_shots"][s], want, f"by_shots.{s}")


def synthetic_predictions(seed: int, n: int = 40, q: int = 30, heading: bool = True) -> dict:
    """Plausible multi-shot windows: arcs at 5 Hz with direction changes, predictions perturbed."""
    rng = np.random.default_rng(seed)
    gt_xy = np.zeros((n, q, 2))
    gt_yaw = np.zeros((n, q))
    gt_m = np.zeros((n, q), dtype=np.int8)
    for i in range(n):
        x = y = yaw = 0.0
        d = 1 if rng.random() < 0.6 else -1
        curv = rng.uniform(-0.2, 0.2)
        for k in range(q):
            if rng.random() < 0.08:
                d, curv = -d, rng.uniform(-0.2, 0.2)
            v = 0.0 if rng.random() < 0.05 else d * rng.uniform(0.2, 0.6)
            yaw += v * curv
            x, y = x + v * math.cos(yaw), y + v * math.sin(yaw)
            gt_xy[i, k], gt_yaw[i, k], gt_m[i, k] = (x, y), yaw, 0 if v == 0 else d
    valid = np.arange(q)[None] < rng.integers(1, q + 1, n)[:, None]
    pred_xy = gt_xy + rng.normal(0, 0.4, gt_xy.shape)
    pred_yaw = wrap_angle(gt_yaw + rng.normal(0, 0.2, gt_yaw.shape)) if heading else np.full((n, q), np.nan)
    pred_m = np.where(gt_m == 0, 1, gt_m).astype(np.int8)
    flip = rng.random((n, q)) < 0.07
    pred_m[flip] *= -1
    return dict(pred_xy=pred_xy, gt_xy=gt_xy, pred_yaw=pred_yaw, gt_yaw=wrap_angle(gt_yaw), pred_motion=pred_m,
                gt_motion=gt_m, valid=valid, shots=rng.integers(1, 5, n))


def _summarize(d):
    return M.summarize(d["pred_xy"], d["gt_xy"], d["pred_yaw"], d["gt_yaw"], d["pred_motion"], d["gt_motion"],
                       d["valid"], d["shots"])


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_summarize_matches_reference(seed):
    d = synthetic_predictions(seed)
    assert_matches_reference(_summarize(d), d)


def test_summarize_matches_reference_without_heading():
    d = synthetic_predictions(3, heading=False)
    s = _summarize(d)
    assert s["ahe_deg"] is None
    assert_matches_reference(s, d)


def test_reference_catches_a_wrong_figure():
    d = synthetic_predictions(4)
    s = _summarize(d)
    s["shift_table"]["2S"]["P1"]["error_m"] += 0.01
    with pytest.raises(AssertionError):
        assert_matches_reference(s, d)
