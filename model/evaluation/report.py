"""The evaluation report: the paper's comparison and ablation tables (our rows beside its published rows)
as Markdown, and PNGs of predicted vs. true trajectories with their gear-shift points.

A report directory collects one run per evaluated checkpoint:

* ``DIR/results/<name>.json``      the evaluation JSON of :mod:`model.evaluation.evaluate` (with its ``model`` block)
* ``DIR/predictions/<name>.npz``   the dumped predictions (see :mod:`model.evaluation.evaluate`)

:func:`write_report` (re)builds ``DIR/report.md``, ``DIR/<name>_trajectories.png`` for every run and,
when several runs share the same samples, ``DIR/comparison_trajectories.png`` (one row per run, like
the paper's qualitative figure), from everything found there. So evaluating three checkpoints into the
same ``--report DIR`` yields the three-row comparison table.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np

from model.evaluation import metrics as M

# The paper's Table "Performance Evaluation of Trajectory and Gear Shift Points" (None = "/").
PAPER_COMPARISON = [
    # name, L2, Fourier, Hausdorff, AHE, 2S[P1], 3S[P1, P2], 4S[P1, P2, P3], Avg.
    ("TransFuser (paper)", 1.077, 19.949, 1.154, None, [1.528], [None, None], [None, None, None], 1.528),
    ("ParkingE2E (paper)", 3.505, 40.032, 3.760, None, [5.28], [6.578, 2.509], [2.679, None, None], 5.685),
    ("SunnyParking (paper)", 1.065, 19.282, 1.169, 5.5, [1.211], [0.974, 1.077], [1.083, 1.064, 0.817], 1.152),
]

# The paper's Table "Ablation Study": set -> (BEV/Fourier, heading + motion branch, scheduled sampling,
# L2, Fourier, Hausdorff, AHE, motion accuracy, shift-point avg. distance).
PAPER_ABLATION = {
    1: ("bev", False, False, 3.505, 40.033, 3.760, None, None, None),
    2: ("bev", False, True, 2.327, 39.492, 2.408, None, None, None),
    3: ("bev", True, False, 1.474, 27.253, 1.635, 9.8, 0.827, 1.900),
    4: ("bev", True, True, 1.800, 37.253, 2.160, 11.7, 0.794, 2.385),
    5: ("fourier", False, False, 2.863, 55.885, 3.172, None, None, None),
    6: ("fourier", False, True, 2.680, 44.539, 3.071, None, None, None),
    7: ("fourier", True, False, 1.065, 19.282, 1.169, 5.5, 0.838, 1.152),
    8: ("fourier", True, True, 1.421, 24.490, 1.714, 7.3, 0.758, 1.531),
}

PATH_MARK = "†"


def _f(x, nd=3) -> str:
    return "/" if x is None else f"{x:.{nd}f}"


def ablation_set(model: dict) -> int | None:
    """The paper's ablation set (1..8) a run's ``model`` block belongs to, None for TransFuser-style runs."""
    if model.get("kind") == "transfuser":
        return None
    key = (model.get("target_encoding"), bool(model.get("motion_branch")), bool(model.get("scheduled_sampling")))
    for s, row in PAPER_ABLATION.items():
        if row[:3] == key:
            return s
    return None


def _marked(x, mark: str, nd: int = 3) -> str:
    return "/" if x is None else _f(x, nd) + mark


def _shift_cells(result: dict, mark: str) -> tuple[list[str], str]:
    """The 2S / 3S / 4S cells ("P1 - P2 ...") and the Avg. cell of one run."""
    table = result.get("shift_table", {})
    cells = []
    for k in (2, 3, 4):
        entry = table.get(f"{k}S", {})
        cells.append(" - ".join(_marked((entry.get(f"P{n}") or {}).get("error_m"), mark) for n in range(1, k)))
    return cells, _marked(result.get("shift_error_m"), mark)


def comparison_table(runs: dict[str, dict]) -> str:
    """Markdown of Table I: the paper's three rows, then one row per run."""
    head = ("| Method | L2 Dis. [m] | Four. Diff. | Haus. Dis. [m] | AHE [deg] | 2S[P1] | 3S[P1-P2] | 4S[P1-P2-P3] "
            "| Avg. [m] | Motion acc. | Shift-count acc. |\n|" + "---|" * 11)
    lines = [head]
    for name, l2, fd, hd, ahe, s2, s3, s4, avg in PAPER_COMPARISON:
        cells = [" - ".join(_f(v) for v in s) for s in (s2, s3, s4)]
        acc = "0.838" if name.startswith("SunnyParking") else "/"
        lines.append(f"| {name} | {_f(l2)} | {_f(fd)} | {_f(hd)} | {_f(ahe, 1)} | {' | '.join(cells)} | {_f(avg)} "
                     f"| {acc} | / |")
    for name, r in runs.items():
        mark = PATH_MARK if r.get("motion_source") == "path" else ""
        cells, avg = _shift_cells(r, mark)
        lines.append(f"| {name} | {_f(r.get('l2_m'))} | {_f(r.get('fourier_diff'))} | {_f(r.get('hausdorff_m'))} "
                     f"| {_f(r.get('ahe_deg'), 1)} | {' | '.join(cells)} | {avg} "
                     f"| {_marked(r.get('motion_accuracy'), mark)} | {_marked(r.get('shift_count_accuracy'), mark)} |")
    return "\n".join(lines)


def ablation_table(runs: dict[str, dict]) -> str:
    """Markdown of Table II: the paper's eight sets, then every run that maps onto a set."""
    head = ("| Set | Run | BEV | Fourier | Traj. | Motion | Sched. sampling | L2 Dis. [m] | Four. Diff. | Haus. Dis. [m] "
            "| AHE [deg] | Acc. | Avg. Dist. [m] |\n|" + "---|" * 13)
    lines = [head]

    def flags(enc, ext, ss):
        return ["✓" if enc == "bev" else "", "✓" if enc == "fourier" else "", "✓ext" if ext else "✓",
                "✓" if ext else "", "✓" if ss else ""]

    for s, (enc, ext, ss, l2, fd, hd, ahe, acc, dist) in PAPER_ABLATION.items():
        lines.append("| " + " | ".join([str(s), "paper", *flags(enc, ext, ss), _f(l2), _f(fd), _f(hd), _f(ahe, 1),
                                       _f(acc), _f(dist)]) + " |")
    mine = sorted(((ablation_set(r.get("model", {})), name, r) for name, r in runs.items()),
                  key=lambda t: (t[0] or 99, t[1]))
    for s, name, r in mine:
        if s is None:
            continue
        enc, ext, ss = PAPER_ABLATION[s][:3]
        mark = PATH_MARK if r.get("motion_source") == "path" else ""
        lines.append("| " + " | ".join([str(s), name, *flags(enc, ext, ss), _f(r.get("l2_m")), _f(r.get("fourier_diff")),
                                       _f(r.get("hausdorff_m")), _f(r.get("ahe_deg"), 1),
                                       _marked(r.get("motion_accuracy"), mark),
                                       _marked(r.get("shift_error_m"), mark)]) + " |")
    return "\n".join(lines)


def per_category_table(runs: dict[str, dict]) -> str:
    """Markdown: every run's figures per episode shot category (the JSON's ``by_shots``)."""
    lines = ["| Run | Shots | Samples | L2 [m] | Four. Diff. | Haus. [m] | AHE [deg] | Motion acc. | Shift err. [m] "
             "| Shift-count acc. |\n|" + "---|" * 10]
    for name, r in runs.items():
        for shots, b in sorted(r.get("by_shots", {}).items(), key=lambda kv: int(kv[0])):
            lines.append(f"| {name} | {shots} | {b['samples']} | {_f(b['l2_m'])} | {_f(b['fourier_diff'])} "
                         f"| {_f(b['hausdorff_m'])} | {_f(b['ahe_deg'], 1)} | {_f(b['motion_accuracy'])} "
                         f"| {_f(b['shift_error_m'])} | {_f(b['shift_count_accuracy'])} |")
    return "\n".join(lines)


# ----------------------------------------------------------------------------- figures


def select_cases(data: dict, n: int = 6) -> np.ndarray:
    """Up to ``n`` sample indices for the qualitative figure, deterministic: round-robin over the episode
    shot categories (fewest shots first), within a category the windows with the most true shifts first,
    at most one window per episode (``episode`` key when present)."""
    shots = np.asarray(data["shots"])
    gt_count = M.shift_mask(data["gt_motion"], data["valid"]).sum(axis=1)
    episode = np.asarray(data["episode"]) if "episode" in data else np.arange(shots.size)
    queues = []
    for s in np.unique(shots):
        rows = np.nonzero((shots == s) & data["valid"].any(axis=1))[0]
        rows = rows[np.lexsort((rows, -gt_count[rows]))]
        _, first = np.unique(episode[rows], return_index=True)
        queues.append(list(rows[np.sort(first)]))
    picked = []
    while len(picked) < n and any(queues):
        for q in queues:
            if q and len(picked) < n:
                picked.append(q.pop(0))
    return np.array(picked, dtype=np.int64)


def _draw_case(ax, data: dict, i: int, colour: str, label: str, with_gt: bool = True) -> None:
    v = data["valid"][i]
    for key, c, _name in (("gt", "tab:blue", "true"), ("pred", colour, label)):
        if key == "gt" and not with_gt:
            continue
        xy, m = data[f"{key}_xy"][i][v], data[f"{key}_motion"][i][v]
        pts = np.concatenate([[[0.0, 0.0]], xy])
        for k in range(xy.shape[0]):
            ax.plot(pts[k : k + 2, 1], pts[k : k + 2, 0], color=c, lw=1.6, ls="-" if m[k] >= 0 else "--")
        sh = M.shift_mask(data[f"{key}_motion"][i][None], v[None])[0][v]
        ax.scatter(xy[sh, 1], xy[sh, 0], s=60, marker="o" if key == "gt" else "X", facecolor="none" if key == "gt"
                   else c, edgecolor=c, zorder=5)
    ax.arrow(0, 0, 0, 1.0, width=0.08, color="k", length_includes_head=True)
    if "target" in data:
        tx, ty, tyaw = data["target"][i]
        ax.arrow(ty, tx, np.sin(tyaw), np.cos(tyaw), width=0.08, color="tab:green", length_includes_head=True)
    ax.set_aspect("equal", adjustable="datalim")
    ax.invert_xaxis()  # y (left) points left on the page, x (forward) up: the driver's view from above
    ax.grid(alpha=0.3)


def trajectory_figure(runs: dict[str, dict], cases: np.ndarray, path: Path) -> Path:
    """PNG with one row per run and one column per case: true (blue) vs. predicted (red) trajectory in the
    ego frame of the sample (x forward up, y left to the left), reverse legs dashed, shift points marked
    (true: circles, predicted: crosses), the ego at the origin (black arrow), the target slot (green)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    nr, nc = len(runs), max(len(cases), 1)
    fig, axes = plt.subplots(nr, nc, figsize=(2.8 * nc, 3.2 * nr), squeeze=False)
    for r, (name, data) in enumerate(runs.items()):
        for c, i in enumerate(cases):
            ax = axes[r, c]
            _draw_case(ax, data, int(i), "tab:red", "predicted")
            sl = slice(int(i), int(i) + 1)
            l2 = M.l2_per_sample(data["pred_xy"][sl], data["gt_xy"][sl], data["valid"][sl])[0]
            ng = int(M.shift_mask(data["gt_motion"][sl], data["valid"][sl]).sum())
            npr = int(M.shift_mask(data["pred_motion"][sl], data["valid"][sl]).sum())
            ax.set_title(f"{int(data['shots'][i])}-shot #{int(i)}: L2 {l2:.2f} m\nshifts true {ng} / pred {npr}",
                         fontsize=8)
            if c == 0:
                ax.set_ylabel(name, fontsize=9)
        for c in range(len(cases), nc):
            axes[r, c].axis("off")
    from matplotlib.lines import Line2D

    handles = [Line2D([], [], color="tab:blue", label="true"), Line2D([], [], color="tab:red", label="predicted"),
               Line2D([], [], color="grey", ls="--", label="reverse"),
               Line2D([], [], color="tab:blue", marker="o", mfc="none", ls="", label="true shift"),
               Line2D([], [], color="tab:red", marker="X", ls="", label="predicted shift"),
               Line2D([], [], color="tab:green", lw=3, label="target slot")]
    fig.legend(handles=handles, loc="lower center", ncol=6, fontsize=8)
    fig.tight_layout(rect=(0, 0.05, 1, 1))
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def horizon_figure(preds: dict[str, dict], path: Path, record_hz: float = 5.0) -> Path:
    """PNG of the mean waypoint error against the horizon (seconds ahead), one line per run, from the
    dumped predictions (:func:`model.evaluation.metrics.error_by_horizon`); the 1 s and 2 s marks are the
    ``l2_1s_m`` / ``l2_2s_m`` windows."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 3.6))
    for name, data in preds.items():
        e = M.error_by_horizon(data["pred_xy"], data["gt_xy"], data["valid"])
        ax.plot((np.arange(len(e)) + 1) / record_hz, e, marker=".", label=name)
    for t in (M.NEAR_1S / record_hz, M.NEAR_2S / record_hz):
        ax.axvline(t, color="grey", lw=0.8, ls=":")
    ax.set_xlabel("horizon [s]")
    ax.set_ylabel("mean waypoint error [m]")
    ax.set_ylim(bottom=0)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def near_horizon_table(runs: dict[str, dict]) -> str:
    """Markdown: each run's L2 over the first 1 s, 2 s and the whole 6 s horizon, and its false-stand rate
    (the moving samples predicted standing: :func:`model.evaluation.metrics.false_stands`)."""
    lines = ["| Run | L2 1 s (m) | L2 2 s (m) | L2 6 s (m) | false stands |", "|---|---|---|---|---|"]
    for name, r in runs.items():
        lines.append(f"| {name} | {_f(r.get('l2_1s_m'))} | {_f(r.get('l2_2s_m'))} | {_f(r.get('l2_m'))} | "
                     f"{_f(r.get('false_stand_rate'))} |")
    return "\n".join(lines)


def load_npz(path: Path) -> dict:
    with np.load(path) as z:
        return {k: z[k] for k in z.files}


def run_name(name: str) -> str:
    """A run name usable as a file name (``cpu/transfuser`` -> ``cpu_transfuser``)."""
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", name)


def save_run(report_dir: Path, name: str, result: dict) -> Path:
    """Store one evaluated run's JSON in the report directory (its predictions go to ``predictions/``)."""
    path = Path(report_dir) / "results" / f"{run_name(name)}.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(result, indent=1, allow_nan=False))
    return path


def write_report(report_dir: Path, n_cases: int = 6) -> Path:
    """Build ``report.md`` and the PNGs from every run stored in ``report_dir``. Returns the Markdown path."""
    report_dir = Path(report_dir)
    runs = {p.stem: json.loads(p.read_text()) for p in sorted((report_dir / "results").glob("*.json"))}
    preds = {p.stem: load_npz(p) for p in sorted((report_dir / "predictions").glob("*.npz"))}
    md = ["# Open-loop evaluation", ""]
    md += ["Our runs (parksim episodes, expert driver) beside the paper's published figures (CARLA, human "
           "drivers). Shift-point columns: "
           "kS = windows whose ground truth holds k - 1 gear shifts, P_n = the n-th shift, matched to the "
           "n-th predicted one (see `model/evaluation/metrics.py`); Avg. = mean over all matched pairs.",
           f"{PATH_MARK} motion states derived from the predicted path's cusps (the planner has no motion head).", ""]
    for name, r in runs.items():
        m = r.get("model", {})
        tr = r.get("training", {})
        trained = (f"; trained {tr['step']} steps in {tr['elapsed_s'] / 60:.1f} min" if {"step", "elapsed_s"} <= set(tr)
                   else "")
        md.append(f"- **{name}**: config `{m.get('config', '?')}`, checkpoint `{r.get('checkpoint', '?')}`, "
                  f"split `{r.get('split', '?')}`, {r.get('samples', 0)} samples from {r.get('episodes', '?')} "
                  f"episodes{trained}")
    md += ["", "## Comparison (paper Table I)", "", comparison_table(runs), "",
           "## Ablation (paper Table II)", "", ablation_table(runs), "",
           "## Per episode shot category", "", per_category_table(runs), "",
           "## Near horizon", "", "The closed loop follows the first metres of a prediction: error over the first "
           "1 s and 2 s (5 and 10 waypoints) beside the whole horizon.", "", near_horizon_table(runs), ""]
    figs = []
    for name, data in preds.items():
        cases = select_cases(data, n_cases)
        figs.append(trajectory_figure({name: data}, cases, report_dir / f"{name}_trajectories.png"))
    first = next(iter(preds.values()), None)
    same = [k for k, d in preds.items() if d["gt_xy"].shape == first["gt_xy"].shape
            and np.array_equal(d["gt_xy"], first["gt_xy"])]  # runs over the very same samples
    if len(same) > 1:
        cases = select_cases(preds[same[0]], n_cases)
        figs.append(trajectory_figure({k: preds[k] for k in same}, cases, report_dir / "comparison_trajectories.png"))
    if preds:
        hp = horizon_figure(preds, report_dir / "error_by_horizon.png")
        md += ["Mean waypoint error against the horizon (dotted: the 1 s and 2 s windows):", "",
               f"![{hp.stem}]({hp.name})", ""]
    if figs:
        md += ["## Trajectories", "", "Blue: ground truth, red: prediction; dashed = reverse; circles / crosses = "
               "true / predicted gear-shift points; black arrow = ego, green = target slot.", ""]
        md += [f"![{p.stem}]({p.name})" for p in figs]
    out = report_dir / "report.md"
    out.write_text("\n".join(md) + "\n")
    return out
