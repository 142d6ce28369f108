"""The paper's dataset rules: categories, the [10 %, 90 %] filter, the quota and the splits.

* Statistics (one definition, computed once in :func:`datagen.dataset.recording.slice_stats` and
  used by this filter, ``parksim stats`` and the manifest): ``slice_frames`` = the valid slice's
  length in 0.1 s frames (10 Hz, :data:`~datagen.dataset.recording.STATS_HZ`; the recording
  itself is 5 Hz), ``traj_len_m`` = rear-axle path length over the slice [m], ``avg_speed_kmh`` =
  trajectory length / slice duration [km/h]. This is the definition under which the paper's table
  is self-consistent (``data_schema.md`` gives the arithmetic).
* Category = shot count (gear shifts + 1) of the valid slice, 1 to 4; more shots are rejected.
* Filter: in each of the 2-, 3- and 4-shot categories keep an episode only if its average speed,
  slice length and trajectory length all lie in that category's [p10, p90] range (percentiles,
  linear interpolation, over every successful episode of the category in the raw pool); 1-shot
  episodes are unconstrained.
* Quota: ``N`` tasks in the paper's proportions 25 / 111 / 120 / 306 (of 562), rounded by the
  largest-remainder method so that they sum to ``N`` (562 gives the paper's counts exactly).
  Within a category the kept episodes are taken in raw-pool order (the pool is drawn in a seeded
  random order, see :mod:`datagen.generation.generate`).
* Split by task: the (slot, spawn cell) pair is hashed (SHA-256 of ``"parksim-split/<slot>/<spawn>"``)
  to a number in [0, 1): < 0.8 train, < 0.9 val, else test. Every episode of a slot/spawn cell
  lands in the same split, whatever the seed, the driver or the dataset size.
"""

from __future__ import annotations

import hashlib
from collections import Counter
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

CATEGORIES = (1, 2, 3, 4)
PAPER_COUNTS = {1: 25, 2: 111, 3: 120, 4: 306}
PAPER_TOTAL = 562
STATS = ("avg_speed_kmh", "slice_frames", "traj_len_m")
STAT_LABELS = {"avg_speed_kmh": "Avg. speed (km/h)", "slice_frames": "Slice len. (frames)", "traj_len_m": "Traj. len. (m)"}
PAPER_THRESHOLDS = {
    2: {"avg_speed_kmh": (2.90, 6.70), "slice_frames": (101, 210), "traj_len_m": (12.8, 25.2)},
    3: {"avg_speed_kmh": (2.79, 5.70), "slice_frames": (125, 219), "traj_len_m": (14.0, 22.5)},
    4: {"avg_speed_kmh": (2.83, 6.00), "slice_frames": (144, 280), "traj_len_m": (17.0, 31.0)},
}
STATS_DEFINITION = ("slice len. = valid slice in 0.1 s frames (10 Hz); traj. len. = rear-axle path over the slice; "
                    "avg. speed = traj. len. / slice duration (pauses included)")
LO_PCT, HI_PCT = 10.0, 90.0
SPLITS = (("train", 0.8), ("val", 0.9), ("test", 1.0))


def quota(n: int) -> dict[int, int]:
    """Per-category counts for ``n`` tasks in the paper's proportions (largest remainder)."""
    if n < 1:
        raise ValueError("the number of tasks must be at least 1")
    exact = {c: n * PAPER_COUNTS[c] / PAPER_TOTAL for c in CATEGORIES}
    out = {c: int(np.floor(x)) for c, x in exact.items()}
    left = n - sum(out.values())
    for c in sorted(CATEGORIES, key=lambda c: (-(exact[c] - out[c]), -c))[:left]:
        out[c] += 1
    return out


def split_of(slot: str, spawn: int) -> str:
    """The stable split (train / val / test) of a slot and spawn cell."""
    h = hashlib.sha256(f"parksim-split/{slot}/{int(spawn)}".encode()).digest()
    u = int.from_bytes(h[:8], "big") / 2**64
    return next(name for name, hi in SPLITS if u < hi)


def thresholds(pool: Iterable[Mapping], lo: float = LO_PCT, hi: float = HI_PCT) -> dict[int, dict[str, tuple[float, float]]]:
    """``{category: {stat: (p_lo, p_hi)}}`` over the successful episodes of ``pool`` (2- to
    4-shot categories with at least one episode; 1-shot is unconstrained)."""
    out: dict[int, dict[str, tuple[float, float]]] = {}
    for c in CATEGORIES[1:]:
        rows = [r for r in pool if r.get("outcome") == "success" and r.get("shots") == c]
        if rows:
            out[c] = {s: (float(np.percentile([r[s] for r in rows], lo)), float(np.percentile([r[s] for r in rows], hi)))
                      for s in STATS}
    return out


def reject_reason(row: Mapping, th: Mapping[int, Mapping[str, tuple[float, float]]]) -> str | None:
    """Why ``row`` cannot enter the dataset (``None`` if it passes the filter). Outcomes other than
    success give their outcome; then ``too_many_shots``; then the first failing statistic."""
    outcome = row.get("outcome")
    if outcome != "success":
        return str(outcome)
    c = row["shots"]
    if c not in CATEGORIES:
        return "too_many_shots"
    if c in th:
        for s in STATS:
            a, b = th[c][s]
            if not a <= row[s] <= b:
                return f"filter_{s}"
    return None


@dataclass(frozen=True)
class Selection:
    """The outcome of filtering a raw pool: ``chosen`` rows (in raw order, ``len == n`` when
    ``complete``), ``thresholds``, per-category counts (``raw``: successful episodes; ``kept``:
    passing the filter; ``chosen``), ``rejections`` (reason -> count, over the whole pool,
    ``quota_full`` for kept episodes beyond the quota) and the ``quota``."""

    chosen: tuple[Mapping, ...]
    thresholds: dict
    quota: dict[int, int]
    raw: dict[int, int]
    kept: dict[int, int]
    chosen_counts: dict[int, int]
    rejections: dict[str, int] = field(default_factory=dict)
    pool_size: int = 0

    @property
    def complete(self) -> bool:
        return all(self.chosen_counts[c] >= self.quota[c] for c in CATEGORIES)

    def shortfall(self) -> dict[int, int]:
        return {c: self.quota[c] - self.chosen_counts[c] for c in CATEGORIES if self.chosen_counts[c] < self.quota[c]}


def select(pool: Sequence[Mapping], n: int) -> Selection:
    """Filter ``pool`` (rows with ``index``, ``outcome``, ``shots`` and :data:`STATS`, in raw
    order) and take the quota for ``n`` tasks."""
    q = quota(n)
    th = thresholds(pool)
    rej: Counter[str] = Counter()
    raw = {c: 0 for c in CATEGORIES}
    kept = {c: 0 for c in CATEGORIES}
    chosen_n = {c: 0 for c in CATEGORIES}
    chosen = []
    for r in sorted(pool, key=lambda r: r["index"]):
        if r.get("outcome") == "success" and r.get("shots") in raw:
            raw[r["shots"]] += 1
        why = reject_reason(r, th)
        if why is not None:
            rej[why] += 1
            continue
        c = r["shots"]
        kept[c] += 1
        if chosen_n[c] < q[c]:
            chosen_n[c] += 1
            chosen.append(r)
        else:
            rej["quota_full"] += 1
    return Selection(tuple(chosen), th, q, raw, kept, chosen_n, dict(sorted(rej.items())), len(pool))


def format_table(sel: Selection) -> str:
    """The paper's Table (filtering thresholds and final distribution), ours beside the paper's."""
    lines = [f"{'Category':<9} {'Avg. speed (km/h)':<27} {'Slice len. (frames)':<25} {'Traj. len. (m)':<27} "
             f"{'Raw':>5} {'Kept':>5} {'Count':>6} {'Paper':>6}"]
    lines.append("-" * len(lines[0]))
    for c in CATEGORIES:
        cells = []
        for s, fmt in (("avg_speed_kmh", "{:.2f}"), ("slice_frames", "{:.0f}"), ("traj_len_m", "{:.1f}")):
            if c == 1:
                cells.append("unconstrained")
                continue
            ours = sel.thresholds.get(c, {}).get(s)
            pa = PAPER_THRESHOLDS[c][s]
            o = f"[{fmt.format(ours[0])}, {fmt.format(ours[1])}]" if ours else "[-]"
            cells.append(f"{o} ({fmt.format(pa[0])}-{fmt.format(pa[1])})")
        lines.append(f"{c}-shot    {cells[0]:<27} {cells[1]:<25} {cells[2]:<27} {sel.raw[c]:>5} {sel.kept[c]:>5} "
                     f"{sel.chosen_counts[c]:>6} {PAPER_COUNTS[c]:>6}")
    lines.append(f"{'Total':<9} {'':<27} {'':<25} {'':<27} {sum(sel.raw.values()):>5} {sum(sel.kept.values()):>5} "
                 f"{len(sel.chosen):>6} {PAPER_TOTAL:>6}")
    lines.append("ours [p10, p90] over the raw pool (paper's range in brackets); raw = successful episodes of the "
                 "category, kept = inside all three ranges")
    lines.append(STATS_DEFINITION)
    if sel.rejections:
        lines.append(f"raw tasks simulated: {sel.pool_size}; rejected: " +
                     ", ".join(f"{k} {v}" for k, v in sel.rejections.items()))
    return "\n".join(lines)
