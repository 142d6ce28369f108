"""Closed-loop metrics as E2E Parking defines them, plus gear shifts against the expert; tables.

:func:`summarize` turns the per-task result dicts of :func:`model.closed_loop.runner.evaluate_task` into:

* ``tasks`` (evaluated; invalid spawns are counted in ``skipped`` and left out of every rate);
* rates in [0, 1] of every outcome: ``target_success_rate``, ``target_fail_rate``,
  ``non_target_success_rate``, ``collision_rate``, ``outbound_rate``, ``timeout_rate``, and
  ``planner_failure_rate`` / ``crash_rate`` (they sum to 1);
* ``avg_position_error_m``, ``avg_orientation_error_deg`` and ``avg_parking_time_s`` over the target
  successes (E2E Parking's APE, AOE and APT), ``final_position_error_m`` / ``final_orientation_error_deg``
  over every evaluated task;
* ``avg_inference_time_ms``: the planner call per policy step, averaged over every step of every task
  (E2E Parking's AIT); ``avg_render_time_ms`` likewise;
* gear shifts: ``gear_shifts_mean`` over successes; with an expert run per task, ``expert_gear_shifts_mean``
  over the tasks the expert parked, and over the tasks both parked ``gear_shift_diff_mean`` (model minus
  expert), ``gear_shift_abs_diff_mean`` and ``gear_shift_match_rate`` (same count); ``expert_success_rate``.

Rates pool tasks (E2E Parking averages per slot first; with the same number of tasks per slot that is
the same number, and ``by_slot`` gives the per-slot success rates). Values are None where undefined.
"""

from __future__ import annotations

import math

import numpy as np

from model.closed_loop.runner import OUTCOMES

RATE_NAMES = {"success": "target_success_rate", "target_fail": "target_fail_rate",
              "non_target_success": "non_target_success_rate", "collision": "collision_rate",
              "outbound": "outbound_rate", "timeout": "timeout_rate", "planner_failure": "planner_failure_rate",
              "crash": "crash_rate"}


def _mean(xs) -> float | None:
    xs = [float(x) for x in xs if x is not None and math.isfinite(float(x))]
    return float(np.mean(xs)) if xs else None


def summarize(results: list[dict]) -> dict:
    """Metrics of a list of task results (see the module docstring)."""
    skipped = [r for r in results if r.get("skipped")]
    ev = [r for r in results if not r.get("skipped")]
    n = len(ev)
    out: dict = {"tasks": n, "skipped": len(skipped)}
    unknown = {r["outcome"] for r in ev} - set(OUTCOMES)
    if unknown:
        raise ValueError(f"unknown outcomes {sorted(map(str, unknown))}")
    for o in OUTCOMES:
        out[RATE_NAMES[o]] = sum(r["outcome"] == o for r in ev) / n if n else None
    ok = [r for r in ev if r["outcome"] == "success"]
    out["avg_position_error_m"] = _mean(r["pos_err_m"] for r in ok)
    out["avg_orientation_error_deg"] = _mean(r["yaw_err_deg"] for r in ok)
    out["avg_parking_time_s"] = _mean(r["parking_time_s"] for r in ok)
    out["final_position_error_m"] = _mean(r.get("pos_err_m") for r in ev)
    out["final_orientation_error_deg"] = _mean(r.get("yaw_err_deg") for r in ev)
    # a planner call's mean over the calls made (a standing car's repeated frame makes none: planner_calls)
    ncalls = lambda r: r.get("planner_calls", r.get("policy_calls")) or 0  # noqa: E731
    calls = sum(ncalls(r) for r in ev if r.get("infer_ms_mean") is not None)
    out["avg_inference_time_ms"] = (sum(r["infer_ms_mean"] * ncalls(r) for r in ev
                                        if r.get("infer_ms_mean") is not None) / calls) if calls else None
    rcalls = sum(r.get("policy_calls") or 0 for r in ev if r.get("render_ms_mean") is not None)
    out["avg_render_time_ms"] = (sum(r["render_ms_mean"] * r["policy_calls"] for r in ev
                                     if r.get("render_ms_mean") is not None) / rcalls) if rcalls else None
    out["max_inference_time_ms"] = max((r["infer_ms_max"] for r in ev if r.get("infer_ms_max") is not None),
                                       default=None)
    out["gear_shifts_mean"] = _mean(r["gear_shifts"] for r in ok)
    with_expert = [r for r in ev if r.get("expert")]
    if with_expert:
        e_ok = [r for r in with_expert if r["expert"]["outcome"] == "success"]
        both = [r for r in e_ok if r["outcome"] == "success"]
        d = [r["gear_shifts"] - r["expert"]["gear_shifts"] for r in both]
        out["expert_success_rate"] = len(e_ok) / len(with_expert)
        out["expert_gear_shifts_mean"] = _mean(r["expert"]["gear_shifts"] for r in e_ok)
        out["both_success"] = len(both)
        out["gear_shift_diff_mean"] = _mean(d)
        out["gear_shift_abs_diff_mean"] = _mean(abs(x) for x in d)
        out["gear_shift_match_rate"] = (sum(x == 0 for x in d) / len(d)) if d else None
    slots: dict = {}
    for r in ev:
        s = slots.setdefault(r["slot"], {"tasks": 0, "success": 0})
        s["tasks"] += 1
        s["success"] += r["outcome"] == "success"
    out["by_slot"] = {k: {"tasks": v["tasks"], "target_success_rate": v["success"] / v["tasks"]}
                      for k, v in sorted(slots.items(), key=lambda kv: (kv[0].startswith("H"), int(kv[0].lstrip("H"))))}
    return out


def summarize_by_set(results: list[dict]) -> dict:
    """``{slot set: summary}`` for each slot set present (``train``, ``heldout``), plus ``all`` when both are."""
    sets = [s for s in ("train", "heldout") if any(r["slot_set"] == s for r in results)]
    out = {s: summarize([r for r in results if r["slot_set"] == s]) for s in sets}
    if len(sets) > 1:
        out["all"] = summarize(results)
    return out


COLUMNS = (("TSR %", "target_success_rate", 100, 1), ("TFR %", "target_fail_rate", 100, 1),
           ("NTSR %", "non_target_success_rate", 100, 1), ("CR %", "collision_rate", 100, 1),
           ("OR %", "outbound_rate", 100, 1), ("TR %", "timeout_rate", 100, 1),
           ("APE m", "avg_position_error_m", 1, 3), ("AOE deg", "avg_orientation_error_deg", 1, 2),
           ("APT s", "avg_parking_time_s", 1, 1), ("AIT ms", "avg_inference_time_ms", 1, 1),
           ("shifts", "gear_shifts_mean", 1, 2), ("expert shifts", "expert_gear_shifts_mean", 1, 2),
           ("shift diff", "gear_shift_diff_mean", 1, 2))


def _cell(v, scale, nd) -> str:
    return "-" if v is None else f"{v * scale:.{nd}f}"


def markdown_table(rows: list[tuple[str, str, dict]]) -> str:
    """A Markdown table with one row per ``(planner, slot set, summary)``. TSR/TFR/NTSR/CR/OR/TR: target
    success, target fail, non-target success, collision, outbound and timeout rates; APE/AOE/APT over
    target successes; AIT per planner call; shifts: mean gear shifts of the parked runs; expert shifts and
    shift diff (planner minus expert, on the tasks both parked) against the expert on the same tasks."""
    head = ["planner", "slots", "tasks"] + [c[0] for c in COLUMNS]
    lines = ["| " + " | ".join(head) + " |", "|" + "|".join(["---"] * 2 + ["---:"] * (len(head) - 2)) + "|"]
    for name, slots, s in rows:
        cells = [name, slots, str(s["tasks"])] + [_cell(s.get(k), sc, nd) for _, k, sc, nd in COLUMNS]
        extra = [f"{RATE_NAMES[o]} {100 * s[RATE_NAMES[o]]:.1f} %" for o in ("planner_failure", "crash")
                 if s.get(RATE_NAMES[o])]
        if extra:
            cells[0] += f" ({', '.join(extra)})"
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def wilson(k: int, n: int) -> tuple[float, float]:
    """The 95 % Wilson score interval of ``k`` successes in ``n`` trials (scipy's ``binomtest``)."""
    from scipy.stats import binomtest

    ci = binomtest(k, n).proportion_ci(confidence_level=0.95, method="wilson")
    return float(ci.low), float(ci.high)
