"""``parksim stats DIR``: the paper's filtering table and figures for a generated dataset.

Reads ``raw.jsonl`` and ``selection.json`` of a generation directory and writes ``stats/``:

* ``filtering_table.txt`` / ``.json``: per category the [p10, p90] thresholds of average speed,
  slice length and trajectory length (beside the paper's), the raw, kept and chosen counts,
  the quota and the rejection reasons;
* ``stats.json``: the compact summary :func:`stats_json` (what ``--json`` prints), with the pool split by
  layout kind (and by lot name when the dataset mixes several lots, ``generate --lots``): :func:`layouts_json`,
  printed as a table after the filtering table;
* ``distributions.png``: like the paper's distribution figure — one row per category, one column
  per statistic, histograms of the raw pool's successful episodes with the kept range shaded and
  the chosen episodes overlaid;
* ``start_points.png``: the start points of the chosen episodes with every target slot moved to
  the centre (slot frame: x across the slot's mouth, y out of the slot toward the aisle),
  coloured by category, like the paper's start-point map.
"""

from __future__ import annotations

import functools
import json
from collections import Counter
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from datagen.dataset import filtering as F  # noqa: E402
from datagen.generation.raw_rows import load_rows  # noqa: E402
from parksim.errors import UserError  # noqa: E402

CAT_COLORS = {1: "#1f77b4", 2: "#2ca02c", 3: "#ff7f0e", 4: "#d62728"}


def _read_json(path: Path, want: type = dict):
    """``path``'s JSON value (of type ``want``); a truncated, binary or foreign file is a one-line
    :class:`UserError` that names it."""
    try:
        value = json.loads(path.read_text(encoding="utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError):
        raise UserError(f"{path} is not valid JSON (truncated or foreign?); re-run `parksim generate` on "
                        f"{path.parent}") from None
    except OSError as e:
        raise UserError(f"cannot read {path}: {e.strerror or e}") from None
    if not isinstance(value, want):
        raise UserError(f"{path} does not hold a JSON {want.__name__}; re-run `parksim generate` on {path.parent}")
    return value


def load(dir_: str | Path) -> tuple[list[dict], F.Selection, dict]:
    """The raw pool (rows of the pool prefix, raw order), its selection and ``selection.json``."""
    d = Path(dir_)
    sj = d / "selection.json"
    if not (d / "raw.jsonl").exists() or not sj.exists():
        raise UserError(f"{d} is not a finished generation directory (no raw.jsonl / selection.json); "
                        "run `parksim generate --out DIR` first")
    saved = _read_json(sj)
    run = _read_json(d / "run.json") if (d / "run.json").exists() else {}
    try:
        pool_size = int(saved["pool_size"])
        tasks = int(run.get("tasks", sum(saved["quota"].values())))
        chosen = list(saved["chosen"])
    except (KeyError, TypeError, ValueError, AttributeError) as e:
        raise UserError(f"{sj} lacks or has a bad field {e}; re-run `parksim generate` on {d}") from None
    rows = load_rows(d / "raw.jsonl")
    pool = [rows[i] for i in range(pool_size) if i in rows]
    if len(pool) != pool_size:
        raise UserError(f"{d}/raw.jsonl lacks rows of the recorded pool ({len(pool)} of {pool_size})")
    sel = F.select(pool, tasks)
    if [r["index"] for r in sel.chosen] != chosen:
        raise UserError(f"{d}: selection.json does not match raw.jsonl (re-run `parksim generate` on it)")
    return pool, sel, saved


def table_json(sel: F.Selection) -> dict:
    return {"quota": sel.quota, "raw": sel.raw, "kept": sel.kept, "chosen": sel.chosen_counts,
            "rejections": sel.rejections, "pool_size": sel.pool_size,
            "thresholds": {str(c): {s: list(v) for s, v in th.items()} for c, th in sel.thresholds.items()},
            "paper_thresholds": {str(c): {s: list(v) for s, v in th.items()} for c, th in F.PAPER_THRESHOLDS.items()},
            "paper_counts": F.PAPER_COUNTS,
            "chosen_means": {str(c): {s: float(np.mean([r[s] for r in sel.chosen if r["shots"] == c]))
                                      for s in F.STATS} for c in F.CATEGORIES
                             if any(r["shots"] == c for r in sel.chosen)}}


STAT_DECIMALS = {"avg_speed_kmh": 2, "slice_frames": 0, "traj_len_m": 1}  # as :func:`filtering.format_table` prints


def stats_json(pool: list[dict], sel: F.Selection) -> dict:
    """The filtering table as plain data (``parksim stats DIR --json``), the same numbers as
    :func:`datagen.dataset.filtering.format_table` prints (rounded as it rounds them)::

        {"categories": {"2": {"avg_speed_kmh": {"p10": .., "p90": .., "paper": [lo, hi]},
                              "slice_frames": {...}, "traj_len_m": {...},
                              "raw": n, "kept": n, "count": n}, "3": ..., "4": ...},
         "shots_raw": {"1": n, "2": n, "3": n, "4": n, "5+": n},
         "splits": {"train": n, "val": n, "test": n}}

    ``p10``/``p90`` are ``null`` for a category without successful episodes; ``raw`` counts the
    category's successful raw episodes, ``kept`` those inside all three ranges, ``count`` those
    chosen; ``shots_raw`` counts the successful raw episodes by shots (``5+``: rejected as too many);
    ``splits`` counts the chosen episodes by split (:func:`datagen.dataset.filtering.split_of` of their slot and
    spawn, the split ``parksim generate`` writes them to).
    """
    cats = {}
    for c in F.CATEGORIES[1:]:
        entry: dict = {}
        for s in F.STATS:
            th = sel.thresholds.get(c, {}).get(s)
            nd = STAT_DECIMALS[s]
            r = (lambda x: int(round(x))) if nd == 0 else (lambda x, nd=nd: round(float(x), nd))
            entry[s] = {"p10": r(th[0]) if th else None, "p90": r(th[1]) if th else None,
                        "paper": [r(v) for v in F.PAPER_THRESHOLDS[c][s]]}
        entry.update(raw=int(sel.raw[c]), kept=int(sel.kept[c]), count=int(sel.chosen_counts[c]))
        cats[str(c)] = entry
    ok = [int(r["shots"]) for r in pool if r.get("outcome") == "success"]
    shots = {str(c): sum(k == c for k in ok) for c in F.CATEGORIES}
    shots["5+"] = sum(k > F.CATEGORIES[-1] for k in ok)
    splits = {name: 0 for name, _ in F.SPLITS}
    for r in sel.chosen:
        splits[F.split_of(str(r["slot"]), int(r["spawn"]))] += 1
    return {"categories": cats, "shots_raw": shots, "splits": splits, "layouts": layouts_json(pool, sel)}


DEFAULT_LOT = "town04_opt"


@functools.lru_cache(maxsize=4096)
def lot_kind(name: str) -> str:
    """The layout kind (``perpendicular``, ``angled``, ``parallel``, ``garage``) of the lot named ``name``."""
    from parksim.layouts import lot_config

    return lot_config(name).kind


def layouts_json(pool: list[dict], sel: F.Selection) -> dict:
    """The pool by layout: ``{"by_kind": {kind: counts}, "by_lot": {name: counts}}`` (``by_lot`` only when the
    pool holds several lots), counts ``{"raw": raw tasks, "valid": with a valid spawn, "success": driven to
    success, "chosen": in the dataset, "chosen_shots": {"1": .., "4": ..}}``; a row without ``lot`` is of
    the default lot, ``town04_opt``."""
    chosen = {r["index"] for r in sel.chosen}

    def counts(rows: list[dict]) -> dict:
        picked = [r for r in rows if r["index"] in chosen]
        shots = Counter(int(r["shots"]) for r in picked)
        return {"raw": len(rows), "valid": sum(r.get("outcome") != "invalid_spawn" for r in rows),
                "success": sum(r.get("outcome") == "success" for r in rows), "chosen": len(picked),
                "chosen_shots": {str(c): shots[c] for c in F.CATEGORIES}}

    names = sorted({r.get("lot") or DEFAULT_LOT for r in pool})
    by_kind: dict[str, list[dict]] = {}
    for r in pool:
        by_kind.setdefault(lot_kind(r.get("lot") or DEFAULT_LOT), []).append(r)
    out = {"by_kind": {k: counts(by_kind[k]) for k in sorted(by_kind)}}
    if len(names) > 1:
        out["by_lot"] = {n: {"kind": lot_kind(n), **counts([r for r in pool if (r.get("lot") or DEFAULT_LOT) == n])}
                         for n in names}
    return out


def format_layouts(layouts: dict) -> str:
    """The :func:`layouts_json` table: one row per layout kind, then (several lots) one per lot."""
    head = (f"{'layout':<16} {'kind':<13} {'raw':>6} {'valid':>6} {'success':>8} {'chosen':>7}  "
            + "  ".join(f"{c}-shot" for c in F.CATEGORIES))

    def line(name: str, kind: str, c: dict) -> str:
        return (f"{name:<16} {kind:<13} {c['raw']:>6} {c['valid']:>6} {c['success']:>8} {c['chosen']:>7}  "
                + "  ".join(f"{c['chosen_shots'][str(k)]:>6}" for k in F.CATEGORIES))

    lines = ["by layout kind (raw pool; chosen episodes by shots)", head]
    lines += [line("all " + kind, kind, c) for kind, c in layouts["by_kind"].items()]
    for name, c in layouts.get("by_lot", {}).items():
        lines.append(line(name, c["kind"], c))
    return "\n".join(lines)


def plot_distributions(pool: list[dict], sel: F.Selection, path: Path) -> None:
    fig, axes = plt.subplots(4, 3, figsize=(12, 11), dpi=110)
    chosen = {r["index"] for r in sel.chosen}
    for i, c in enumerate(F.CATEGORIES):
        rows = [r for r in pool if r.get("outcome") == "success" and r.get("shots") == c]
        for j, s in enumerate(F.STATS):
            ax = axes[i, j]
            vals = np.array([r[s] for r in rows], float)
            if len(vals):
                bins = np.histogram_bin_edges(vals, bins=min(30, max(5, len(vals) // 4)))
                ax.hist(vals, bins=bins, color="#bbbbbb", label="raw (successful)")
                ax.hist([r[s] for r in rows if r["index"] in chosen], bins=bins, color=CAT_COLORS[c], alpha=0.8,
                        label="chosen")
                if c in sel.thresholds:
                    a, b = sel.thresholds[c][s]
                    ax.axvspan(a, b, color=CAT_COLORS[c], alpha=0.12, label="[p10, p90]")
            if c in F.PAPER_THRESHOLDS:
                for v in F.PAPER_THRESHOLDS[c][s]:
                    ax.axvline(v, color="k", ls="--", lw=0.8)
            ax.set_title(f"{c}-shot ({c - 1} gear shift{'s' if c != 2 else ''}): {F.STAT_LABELS[s]}", fontsize=9)
            if i == 0 and j == 0:
                ax.legend(fontsize=7)
    fig.suptitle("Distributions of the valid-slice statistics by category (dashed: the paper's thresholds)")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def plot_start_points(rows: list[dict], path: Path) -> None:
    fig, ax = plt.subplots(figsize=(8, 7), dpi=110)
    w, d = 3.1, 5.5
    for dx in (-2, -1, 0, 1, 2):
        x0 = dx * 3.2
        ax.add_patch(plt.Rectangle((x0 - w / 2, -d / 2), w, d, fill=dx == 0, fc="#9f9", ec="k" if dx else "g", lw=0.8))
    for c in F.CATEGORIES:
        pts = np.array([r["start_rel"] for r in rows if r["shots"] == c and "start_rel" in r], float).reshape(-1, 3)
        if len(pts):
            # slot frame: x out of the slot; draw "out of the slot" upward and along the aisle to the right
            ax.scatter(-pts[:, 1], pts[:, 0], s=10, c=CAT_COLORS[c], label=f"{c}-shot ({len(pts)})", alpha=0.8)
            # heading (cos, sin) in the slot frame drawn in the same rotated axes
            ax.quiver(-pts[:, 1], pts[:, 0], -np.sin(pts[:, 2]), np.cos(pts[:, 2]), color=CAT_COLORS[c], scale=40,
                      width=0.002, alpha=0.5)
    ax.set_aspect("equal")
    ax.set_xlabel("along the aisle [m]")
    ax.set_ylabel("out of the slot [m]")
    ax.set_title("Start points (rear axle) of the chosen episodes, target slot at the centre")
    ax.legend(fontsize=8, loc="lower right")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def write_stats(dir_: str | Path) -> tuple[str, dict]:
    """Write ``stats/`` for a generation directory; return the filtering table's text and
    :func:`stats_json`."""
    d = Path(dir_)
    pool, sel, _ = load(d)
    out = d / "stats"
    out.mkdir(exist_ok=True)
    text = F.format_table(sel)
    summary = stats_json(pool, sel)
    (out / "filtering_table.txt").write_text(text + "\n")
    (out / "filtering_table.json").write_text(json.dumps(table_json(sel), indent=1))
    (out / "stats.json").write_text(json.dumps(summary) + "\n")
    plot_distributions(pool, sel, out / "distributions.png")
    plot_start_points(list(sel.chosen), out / "start_points.png")
    return text, summary


def cmd_stats(args) -> int:
    text, summary = write_stats(args.dir)
    if getattr(args, "json", False):
        print(json.dumps(summary))
        return 0
    print(text)
    print()
    print(format_layouts(summary["layouts"]))
    print(f"wrote {Path(args.dir) / 'stats'}/ (filtering_table.txt/.json, stats.json, distributions.png, "
          "start_points.png)")
    return 0
