"""The paper's dataset rules: labels, valid slice, shots, the [10 %, 90 %] filter, the quota, the splits."""

import numpy as np
import pytest

from datagen.dataset import filtering as F
from datagen.dataset import recording as R

D, N, RV, P = R.GEAR_D, R.GEAR_N, R.GEAR_R, R.GEAR_P


def test_motion_labels_thresholds():
    v = np.array([0.0, 0.05, 0.0501, -0.05, -0.0501, 1.0, -2.0])
    assert list(R.motion_labels(v)) == [0, 0, 1, 0, -1, 1, -1]


def test_neutral_transients_are_removed():
    g = np.array([P, P, D, D, N, N, RV, RV, N, D, D, N, P])
    c = R.clean_gears(g)
    assert list(c) == [D, D, D, D, RV, RV, RV, RV, D, D, D, D, D]
    # D -> N -> R is one shift, not two; the final P after parking adds none
    assert len(R.shift_points(c, 0, len(g) - 1)) == 2


def _episode(dt=0.02):
    """Creep in D without throttle, throttle forward, brake to a stop, shift through N to R, reverse, brake, park."""
    segs = [  # (steps, gear, throttle, drive accel (signed) or None to brake at 1.4 m/s^2)
        (10, P, 0.0, 0.0), (20, D, 0.0, 0.3), (50, D, 0.4, 1.0), (60, D, 0.0, None), (30, D, 0.0, 0.0),
        (5, N, 0.0, 0.0), (30, RV, 0.3, -0.8), (60, RV, 0.0, None), (25, RV, 0.0, 0.0), (10, P, 0.0, 0.0)]
    gear, thr, v = [], [], [0.0]
    for n, g, t, a in segs:
        for _ in range(n):
            gear.append(g)
            thr.append(t)
            u = v[-1]
            v.append(u + a * dt if a is not None else np.sign(u) * max(0.0, abs(u) - 1.4 * dt))
    v = np.array(v[1:])
    t = np.arange(len(v)) * dt
    x = np.cumsum(v) * dt
    return t, np.stack([x, np.zeros_like(x)], -1), v, np.array(thr), np.array(gear)


def test_valid_slice_starts_at_first_effective_throttle_and_ends_at_final_stop():
    t, xy, v, thr, gear = _episode()
    start, end = R.valid_slice(v, thr, gear)
    assert start == 30  # creeping in D before (no throttle) does not start the slice
    moving = np.flatnonzero(np.abs(v) > R.STANDSTILL)
    assert end == moving[-1] + 1 and (np.abs(v[end:]) <= R.STANDSTILL).all()


def test_slice_stats_and_frame_labels():
    t, xy, v, thr, gear = _episode()
    steps = R.frame_steps(len(t), 50.0, 5.0)
    assert list(steps[:3]) == [0, 10, 20]
    st = R.slice_stats(t, xy, v, thr, gear, steps)
    assert st.gear_shifts == 1 and st.shots == 2
    seg = np.abs(np.diff(xy[st.start:st.end + 1, 0]))
    assert st.traj_len_m == pytest.approx(seg.sum())
    assert st.avg_speed_kmh == pytest.approx(3.6 * st.traj_len_m / (t[st.end] - t[st.start]))
    lab = R.frame_labels(v, gear, steps, st)
    assert lab.valid.sum() == st.frame_end - st.frame_start + 1
    # slice length in 0.1 s frames: start step 30 (0.60 s) to end step 222 (4.44 s) holds ticks 0.6 ... 4.4
    assert (st.start, st.end) == (30, 222) and st.slice_frames == 39 == R.stats_frames(0.6, 4.44)
    assert lab.shift.sum() == 1
    k = int(np.flatnonzero(lab.shift)[0])
    assert lab.shot[k - 1] == 1 and lab.shot[k] == 2 and lab.shot[~lab.valid].max() == 0
    assert set(np.unique(lab.motion)) == {-1, 0, 1}
    assert lab.gear_clean[lab.valid].tolist().count(N) == 0


def test_stats_frames_counts_tenth_second_ticks():
    assert R.STATS_HZ == 10.0
    assert R.stats_frames(0.0, 1.0) == 11 and R.stats_frames(0.02, 1.0) == 10 and R.stats_frames(0.02, 0.98) == 9
    assert R.stats_frames(0.05, 0.05) == 0 and R.stats_frames(0.1, 0.1) == 1
    assert R.stats_frames(0.0, 1.0, hz=5.0) == 6
    # a 20.2 s slice is 202 or 203 frames at 10 Hz (101 at the recording's 5 Hz)
    assert R.stats_frames(0.3, 20.5) == 203 and R.stats_frames(0.32, 20.52) == 202
    with pytest.raises(ValueError):
        R.stats_frames(2.0, 1.0)


def test_frame_steps_needs_a_whole_ratio():
    with pytest.raises(ValueError):
        R.frame_steps(100, 50.0, 3.0)


def test_quota_is_the_papers_for_562_and_sums_for_any_n():
    assert F.quota(562) == {1: 25, 2: 111, 3: 120, 4: 306}
    for n in (1, 2, 7, 8, 50, 100, 561, 1000, 5620):
        q = F.quota(n)
        assert sum(q.values()) == n
        for c in F.CATEGORIES:
            assert abs(q[c] - n * F.PAPER_COUNTS[c] / 562) < 1.0
    assert F.quota(5620) == {c: 10 * k for c, k in F.PAPER_COUNTS.items()}


def _pool(rng, n):
    rows = []
    for i in range(n):
        shots = int(rng.choice([1, 2, 3, 4, 5], p=[0.08, 0.2, 0.22, 0.45, 0.05]))
        rows.append({"index": i, "outcome": "success" if rng.random() > 0.05 else "collision", "shots": shots,
                     "avg_speed_kmh": float(rng.normal(4, 1)), "slice_frames": int(rng.integers(80, 300)),
                     "traj_len_m": float(rng.normal(20, 4))})
    return rows


def test_filter_keeps_inner_range_and_counts_rejections():
    rows = _pool(np.random.default_rng(0), 3000)
    sel = F.select(rows, 562)
    assert sel.complete and len(sel.chosen) == 562
    assert sel.chosen_counts == F.quota(562)
    for c in (2, 3, 4):
        ok = [r for r in rows if r["outcome"] == "success" and r["shots"] == c]
        for s in F.STATS:
            vals = [r[s] for r in ok]
            assert sel.thresholds[c][s] == pytest.approx((np.percentile(vals, 10), np.percentile(vals, 90)))
        for r in sel.chosen:
            if r["shots"] == c:
                assert all(sel.thresholds[c][s][0] <= r[s] <= sel.thresholds[c][s][1] for s in F.STATS)
    # 1-shot is unconstrained: the first 25 successful 1-shot rows in raw order are taken
    ones = [r["index"] for r in rows if r["outcome"] == "success" and r["shots"] == 1][:25]
    assert [r["index"] for r in sel.chosen if r["shots"] == 1] == ones
    assert sel.rejections["collision"] == sum(r["outcome"] == "collision" for r in rows)
    assert sel.rejections["too_many_shots"] == sum(r["outcome"] == "success" and r["shots"] == 5 for r in rows)
    assert sum(sel.rejections.values()) + len(sel.chosen) == len(rows)
    assert [r["index"] for r in sel.chosen] == sorted(r["index"] for r in sel.chosen)
    text = F.format_table(sel)
    assert "[2.90, 6.70]" not in text.split("\n")[0] and "(2.90-6.70)" in text and "unconstrained" in text


def test_short_pool_reports_the_shortfall():
    sel = F.select(_pool(np.random.default_rng(1), 200), 562)
    assert not sel.complete and sum(sel.shortfall().values()) == 562 - len(sel.chosen)


def test_split_is_stable_and_by_task():
    s = {(slot, spawn): F.split_of(str(slot), spawn) for slot in range(16) for spawn in range(33)}
    assert s == {(slot, spawn): F.split_of(str(slot), spawn) for slot in range(16) for spawn in range(33)}
    share = {k: list(s.values()).count(k) / len(s) for k in ("train", "val", "test")}
    assert 0.72 < share["train"] < 0.88 and 0.05 < share["val"] < 0.15 and 0.05 < share["test"] < 0.15


def _row(i, shots, speed, frames, length, outcome="success"):
    return {"index": i, "outcome": outcome, "shots": shots, "avg_speed_kmh": speed, "slice_frames": frames,
            "traj_len_m": length, "slot": str(i % 16), "spawn": i}


def test_stats_json_golden_values():
    import json

    from datagen.generation.stats import stats_json

    # 2-shot: 11 rows 1..11 km/h, 100..200 frames, 10..20 m -> p10 / p90 at 2 / 10 km/h, 110 / 190, 11 / 19 m
    pool = [_row(i, 2, 1.0 + i, 100 + 10 * i, 10.0 + i) for i in range(11)]
    pool += [_row(11, 3, 4.444, 150, 17.25), _row(12, 1, 9.0, 50, 5.0), _row(13, 5, 3.0, 300, 30.0),
             _row(14, 2, 99.0, 999, 99.0, outcome="collision")]
    sel = F.select(pool, 10)
    got = stats_json(pool, sel)
    assert json.loads(json.dumps(got)) == got  # plain JSON
    c2 = got["categories"]["2"]
    assert c2["avg_speed_kmh"] == {"p10": 2.0, "p90": 10.0, "paper": [2.9, 6.7]}
    assert c2["slice_frames"] == {"p10": 110, "p90": 190, "paper": [101, 210]}
    assert c2["traj_len_m"] == {"p10": 11.0, "p90": 19.0, "paper": [12.8, 25.2]}
    assert (c2["raw"], c2["kept"]) == (11, 9)  # all three ranges keep rows 1..9
    assert c2["count"] == min(9, F.quota(10)[2])
    # one 3-shot episode: p10 = p90 = its values, rounded as the table prints them
    c3 = got["categories"]["3"]
    assert c3["avg_speed_kmh"]["p10"] == c3["avg_speed_kmh"]["p90"] == 4.44 and c3["traj_len_m"]["p90"] == 17.2
    assert (c3["raw"], c3["kept"]) == (1, 1)
    c4 = got["categories"]["4"]
    assert c4["avg_speed_kmh"] == {"p10": None, "p90": None, "paper": [2.83, 6.0]} and c4["raw"] == 0
    assert c4["slice_frames"]["paper"] == [144, 280]
    assert got["shots_raw"] == {"1": 1, "2": 11, "3": 1, "4": 0, "5+": 1}
    assert set(got) == {"categories", "shots_raw", "splits", "layouts"} and set(got["categories"]) == {"2", "3", "4"}
    lay = got["layouts"]  # one lot (rows without "lot": the default): by kind only
    assert set(lay) == {"by_kind"} and set(lay["by_kind"]) == {"perpendicular"}
    assert lay["by_kind"]["perpendicular"]["raw"] == len(pool) and lay["by_kind"]["perpendicular"]["success"] == 14
    assert lay["by_kind"]["perpendicular"]["chosen"] == len(sel.chosen)
    want = {"train": 0, "val": 0, "test": 0}
    for r in sel.chosen:
        want[F.split_of(r["slot"], r["spawn"])] += 1
    assert got["splits"] == want and sum(want.values()) == len(sel.chosen)
    # the same numbers as the printed table
    text = F.format_table(sel)
    assert "[2.00, 10.00]" in text and "[110, 190]" in text and "[11.0, 19.0]" in text and "[4.44, 4.44]" in text


def test_stats_split_by_layout_kind_and_lot():
    from datagen.generation.stats import format_layouts, layouts_json

    lots = ("angled60", "parallel", "angled45", "town04_opt")
    pool = [{**_row(i, 2 + i % 3, 4.0, 150, 18.0, outcome="invalid_spawn" if i % 7 == 0 else "success"),
             "lot": lots[i % 4]} for i in range(40)]
    for r in pool[3::4]:
        del r["lot"]  # rows of the default lot carry no "lot"
    sel = F.select(pool, 6)
    got = layouts_json(pool, sel)
    assert set(got["by_kind"]) == {"angled", "parallel", "perpendicular"}
    assert got["by_kind"]["angled"]["raw"] == 20 and got["by_kind"]["parallel"]["raw"] == 10
    assert sum(c["chosen"] for c in got["by_kind"].values()) == len(sel.chosen)
    assert set(got["by_lot"]) == {"angled45", "angled60", "parallel", "town04_opt"}
    assert got["by_lot"]["angled45"]["kind"] == "angled" and got["by_lot"]["town04_opt"]["raw"] == 10
    a45 = [r for r in pool if r.get("lot") == "angled45"]
    assert got["by_lot"]["angled45"]["valid"] == sum(r["outcome"] != "invalid_spawn" for r in a45)
    assert got["by_lot"]["angled45"]["chosen_shots"] == {
        str(c): sum(r["shots"] == c for r in sel.chosen if r.get("lot") == "angled45") for c in F.CATEGORIES}
    text = format_layouts(got)
    assert "all angled" in text and "angled45" in text and len(text.splitlines()) == 2 + 3 + 4


def test_stats_command_takes_json_flag():
    import argparse

    from datagen.generation.cli import register_stats

    parser = argparse.ArgumentParser()
    register_stats(parser.add_subparsers())
    assert parser.parse_args(["stats", "D", "--json"]).json is True
    assert parser.parse_args(["stats", "D"]).json is False
