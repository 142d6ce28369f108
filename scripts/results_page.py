"""Write ``docs/results.md`` from the result files under ``results/`` (``scripts/record_result.py`` records them).

    python scripts/results_page.py [--check] [--results DIR] [--page FILE]

Every ``results/<section>/**/*.json`` of schema ``parksim.result/1`` is read (JSON files of another schema are
left alone); the section is the first folder under ``results/``:

* ``benchmark``: ``parksim benchmark --json`` -- a planner on a frozen suite (its name, version and digest):
  a row per follower (``basic``: the planner alone; the deployed one), with 95 % Wilson intervals of the
  target success and collision rates;
* ``dataset``: ``parksim stats DIR --json`` -- episodes per split, the filtering table's figures per category;
* ``open_loop``: ``parksim evaluate --json`` -- the open-loop metrics per planner;
* ``closed_loop``: ``parksim closed-loop --json`` -- a row per planner x follower x slot set, with 95 % Wilson
  intervals of the target success and collision rates; runs whose follower has overrides (its config's
  ``follower.overrides``, e.g. ``["guard=off"]``) are paired with the run of the same planner, the same
  follower without overrides and the most tasks in common, and make the follower ablation's rows instead (the
  exact McNemar test of ``parksim compare``, the collision rate with the overrides);
* ``throughput``: a closed-loop output recorded with its wall time (``record_result.py -- parksim closed-loop
  ... --json``, or ``bench/bench_full_grid.py --json OUT`` recorded with ``record_result.py --from-file ...
  --wall-s S``) -- minutes, tasks, the machine yardstick and the
  minutes scaled to a 1.0 s yardstick.

The page is a pure function of the files (sorted by path, fixed decimals). ``--check`` writes nothing and
exits 1 with a one-line summary when the page differs from what would be written.
"""

from __future__ import annotations

import argparse
import difflib
import json
import os
import sys
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from datagen.generation.stats import STAT_DECIMALS  # noqa: E402
from model.closed_loop.compare import compare_runs  # noqa: E402
from model.closed_loop.metrics import wilson  # noqa: E402

SCHEMA = "parksim.result/1"
SECTIONS = ("benchmark", "dataset", "open_loop", "closed_loop", "throughput")
GENERATOR = "python scripts/results_page.py"
NOTEBOOK_COMMIT = "8fc7421"  # the commit whose docs/results.md is the lab notebook of the measurements
SET_ORDER = {"train": 0, "heldout": 1, "all": 2}
CATEGORY_STATS = (("avg_speed_kmh", "speed km/h"), ("slice_frames", "slice frames"), ("traj_len_m", "length m"))


class PageError(Exception):
    """A result file the page cannot be made from (one line, naming the file)."""


@dataclass(frozen=True)
class Result:
    """One result file: ``rel`` its path under the results folder (POSIX), ``link`` its path from the page."""

    rel: str
    link: str
    record: dict

    @property
    def output(self) -> dict:
        out = self.record["output"]
        return out if isinstance(out, dict) else {}

    @property
    def stem(self) -> str:
        return Path(self.rel).stem

    def name(self, fallback: object = None) -> str:
        """The row's name: the record's title, else ``fallback``, else the file name."""
        return str(self.record.get("title") or fallback or self.stem)


def load_results(results_dir: Path, page_dir: Path) -> dict[str, list[Result]]:
    """The ``parksim.result/1`` files under ``results_dir`` by section, each sorted by path."""
    by_section: dict[str, list[Result]] = {s: [] for s in SECTIONS}
    if not results_dir.is_dir():
        return by_section
    for p in sorted(results_dir.rglob("*.json"), key=lambda q: q.relative_to(results_dir).as_posix()):
        rel = p.relative_to(results_dir).as_posix()
        try:
            rec = json.loads(p.read_text(encoding="utf-8"))
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
            raise PageError(f"{p}: not readable JSON ({e})") from None
        if not isinstance(rec, dict) or rec.get("schema") != SCHEMA:
            continue
        section = rel.split("/")[0] if "/" in rel else ""
        if section not in SECTIONS:
            raise PageError(f"{p}: not in a section folder (results/<{'|'.join(SECTIONS)}>/...)")
        missing = [k for k in ("command", "commit", "machine", "output") if k not in rec]
        if missing or not isinstance(rec["machine"], dict):
            raise PageError(f"{p}: a {SCHEMA} record lacks {missing or ['machine']}")
        by_section[section].append(Result(rel, Path(os.path.relpath(p, page_dir)).as_posix(), rec))
    return by_section


# -- formatting -------------------------------------------------------------------------------------------------

def num(v: object, nd: int, scale: float = 1.0) -> str:
    """``v * scale`` with ``nd`` decimals; ``-`` for a missing value."""
    return "-" if v is None else f"{float(v) * scale:.{nd}f}"


def pct(v: object, nd: int = 1) -> str:
    """A rate in [0, 1] as a percentage."""
    return num(v, nd, 100.0)


def count_of(rate: object, n: int, where: str) -> int | None:
    """The count behind a rate of ``n`` tasks (None when undefined)."""
    if rate is None or not n:
        return None
    k = round(float(rate) * n)
    if abs(float(rate) * n - k) > 1e-6:
        raise PageError(f"{where}: rate {rate} is no count of {n} tasks")
    return k


def rate_ci(rate: object, n: int, where: str) -> str:
    """``91.2 (83.0-95.7)``: the rate in % with its 95 % Wilson interval."""
    k = count_of(rate, n, where)
    if k is None:
        return "-"
    lo, hi = wilson(k, n)
    return f"{100 * k / n:.1f} ({100 * lo:.1f}-{100 * hi:.1f})"


def table(head: list[str], rows: Iterable[list[str]], left: int = 1) -> list[str]:
    """A Markdown table, the first ``left`` columns left-aligned, the others right-aligned."""
    out = ["| " + " | ".join(head) + " |", "|" + "|".join(["---"] * left + ["---:"] * (len(head) - left)) + "|"]
    out += ["| " + " | ".join(c.replace("|", "\\|") for c in r) + " |" for r in rows]
    return out


class Notes:
    """The footnotes of one table: each result file once, numbered in order of first use."""

    def __init__(self) -> None:
        self.items: list[Result] = []

    def ref(self, r: Result) -> str:
        for i, x in enumerate(self.items):
            if x is r:
                return f"[{i + 1}]"
        self.items.append(r)
        return f"[{len(self.items)}]"

    def lines(self) -> list[str]:
        return [footnote(i + 1, r) for i, r in enumerate(self.items)]


def footnote(n: int, r: Result) -> str:
    """``[n]`` file, command, commit, machine and wall time of a result."""
    rec, m = r.record, r.record["machine"]
    commit = str(rec["commit"])[:10] + (" with uncommitted .py changes" if rec.get("dirty") else "")
    mach = ", ".join(x for x in (str(m.get("cpu") or ""), f"{m['cores']} cores" if m.get("cores") else "",
                                 f"Python {m['python']}" if m.get("python") else "") if x)
    parts = [f"[{n}] [{r.rel}]({r.link}): `{rec['command']}`", f"commit {commit}",
             f"yardstick {num(m.get('yardstick_s'), 3)} s ({mach})"]
    if rec.get("wall_s") is not None:
        parts.append(f"{float(rec['wall_s']) / 60:.1f} min")
    parts += [f"input: `{x}`" for x in rec.get("inputs") or ()]
    return "- " + "; ".join(parts)


def section(title: str, intro: str, body: list[str], notes: Notes, empty: str) -> list[str]:
    """A section: heading, one-line intro, the table and its footnotes, or the line saying there is none."""
    out = [f"## {title}", ""]
    if not body:
        return out + [f"No results recorded ({empty}).", ""]
    return out + [intro, ""] + body + [""] + notes.lines() + [""]


# -- sections ---------------------------------------------------------------------------------------------------

def _range(entry: dict, nd: int) -> str:
    p10, p90, paper = entry.get("p10"), entry.get("p90"), entry.get("paper") or [None, None]
    ours = "-" if p10 is None else f"{num(p10, nd)}-{num(p90, nd)}"
    return f"{ours} ({num(paper[0], nd)}-{num(paper[1], nd)})"


def dataset_section(results: list[Result]) -> list[str]:
    notes = Notes()
    splits = []
    cats = []
    for r in results:
        o, ref = r.output, notes.ref(r)
        if not isinstance(o.get("categories"), dict):
            raise PageError(f"results/{r.rel}: not `parksim stats --json` output (no categories)")
        sp, shots = o.get("splits") or {}, o.get("shots_raw") or {}
        episodes = str(sum(sp.values())) if sp else "-"
        splits.append([r.name(), episodes] + [str(sp.get(s, "-")) for s in ("train", "val", "test")]
                      + [str(shots.get(k, "-")) for k in ("1", "2", "3", "4", "5+")] + [ref])
        for c in sorted(o["categories"], key=int):
            e = o["categories"][c]
            cats.append([r.name(), f"{c}-shot", str(e.get("raw", "-")), str(e.get("kept", "-")),
                         str(e.get("count", "-"))]
                        + [_range(e.get(s) or {}, STAT_DECIMALS[s]) for s, _ in CATEGORY_STATS] + [ref])
    body = []
    if results:
        body = table(["dataset", "episodes", "train", "val", "test", "raw 1-shot", "2-shot", "3-shot", "4-shot",
                      "5+ (rejected)", "run"], splits) + [""]
        body += table(["dataset", "category", "raw", "kept", "chosen"]
                      + [f"{label} p10-p90 (paper)" for _, label in CATEGORY_STATS] + ["run"], cats, left=2)
    return section("Dataset", "Episodes per split and the successful raw episodes by shots; the filtering table: "
                   "per category the successful raw episodes, those inside all three [p10, p90] ranges, those "
                   "chosen, and the ranges (the paper's in brackets).", body, notes,
                   "record `parksim stats DIR --json` outputs in results/dataset/")


OPEN_LOOP_COLUMNS = (("L2 m", "l2_m", 1, 3), ("L2 1 s m", "l2_1s_m", 1, 3), ("L2 2 s m", "l2_2s_m", 1, 3),
                     ("Fourier", "fourier_diff", 1, 3), ("Hausdorff m", "hausdorff_m", 1, 3),
                     ("AHE deg", "ahe_deg", 1, 2), ("motion acc %", "motion_accuracy", 100, 1),
                     ("shift err m", "shift_error_m", 1, 3), ("shift count acc %", "shift_count_accuracy", 100, 1),
                     ("false stand %", "false_stand_rate", 100, 1))


def _evaluated(r: Result) -> str:
    """An open-loop row's planner: the title, else the checkpoint file's name (``parksim evaluate`` records the
    resolved path: ``.../sunnyparking-cpu.pt`` for ``--checkpoint sunnyparking-cpu``)."""
    ck = r.output.get("checkpoint")
    return r.name(Path(str(ck)).stem if ck else None)


def open_loop_section(results: list[Result]) -> list[str]:
    notes = Notes()
    rows = []
    for r in sorted(results, key=lambda r: (_evaluated(r), r.rel)):
        o = r.output
        if "l2_m" not in o:
            raise PageError(f"results/{r.rel}: not `parksim evaluate --json` output (no l2_m)")
        shifts = f"{o.get('shifts_true', '-')} / {o.get('shifts_missed', '-')} / {o.get('shifts_spurious', '-')}"
        rows.append([_evaluated(r), str(o.get("split", "-")), str(o.get("episodes", "-")),
                     str(o.get("samples", "-"))] + [num(o.get(k), nd, sc) for _, k, sc, nd in OPEN_LOOP_COLUMNS]
                    + [shifts, notes.ref(r)])
    body = table(["planner", "split", "episodes", "samples"] + [c[0] for c in OPEN_LOOP_COLUMNS]
                 + ["shifts true / missed / spurious", "run"], rows, left=2) if rows else []
    return section("Open loop", "Every sample of the split, in the frame of each sample's car: L2 over the "
                   "plan and its first 1 s / 2 s, Fourier descriptor difference, Hausdorff distance, average "
                   "heading error, motion (gear) accuracy per waypoint, the gear shifts' position error and "
                   "count accuracy, and the moving samples predicted standing.", body, notes,
                   "record `parksim evaluate --json` outputs in results/open_loop/")


def follower_of(output: dict) -> tuple[str, tuple[str, ...]]:
    """The follower's name and overrides of a closed-loop output (``default`` without a follower block)."""
    config = output.get("config")
    f = config.get("follower") if isinstance(config, dict) else None
    if not isinstance(f, dict):
        return "default", ()
    return str(f.get("name") or "default"), tuple(str(o) for o in f.get("overrides") or ())


def follower_label(output: dict) -> str:
    name, overrides = follower_of(output)
    return " ".join([name, *overrides])


def _sets(keys: Iterable[str]) -> list[str]:
    return sorted(keys, key=lambda s: (SET_ORDER.get(s, len(SET_ORDER)), s))


def _closed_loop_output(r: Result) -> dict:
    o = r.output
    if not isinstance(o.get("summary"), dict) or not isinstance(o.get("tasks"), list):
        raise PageError(f"results/{r.rel}: not `parksim closed-loop --json` output (no summary / tasks)")
    return o


def _planner(r: Result) -> str:
    """A closed-loop row's planner: the title, else the ``--checkpoint`` given (a shipped planner's name,
    ``expert``, ``oracle``, a path)."""
    o = r.output
    return r.name(o.get("checkpoint") or o.get("planner"))


def closed_loop_section(results: list[Result]) -> list[str]:
    notes = Notes()
    keyed = []
    ablated = {id(r) for _, r in ablation_pairs(results)}  # their rows are the ablation table's
    for r in results:
        o = _closed_loop_output(r)
        if id(r) in ablated:
            continue
        for s in _sets(o["summary"]):
            keyed.append(((_planner(r), follower_label(o), SET_ORDER.get(s, len(SET_ORDER)), s, r.rel), r, s))
    rows = []
    for _, r, s in sorted(keyed, key=lambda x: x[0]):
        m = r.output["summary"][s]
        n = int(m.get("tasks") or 0)
        where = f"results/{r.rel} ({s})"
        rows.append([_planner(r), follower_label(r.output), s, str(n),
                     rate_ci(m.get("target_success_rate"), n, where), rate_ci(m.get("collision_rate"), n, where),
                     pct(m.get("timeout_rate")), pct(m.get("target_fail_rate")),
                     num(m.get("avg_position_error_m"), 3), num(m.get("avg_orientation_error_deg"), 2),
                     num(m.get("avg_parking_time_s"), 1), num(m.get("gear_shifts_mean"), 2), notes.ref(r)])
    body = table(["planner", "follower", "slots", "tasks", "TSR % (95 % CI)", "CR % (95 % CI)", "TR %", "TFR %",
                  "APE m", "AOE deg", "APT s", "shifts", "run"], rows, left=3) if rows else []
    return section("Closed loop", "TSR / CR / TR / TFR: target success, collision, timeout and target fail rates "
                   "(95 % Wilson intervals); APE / AOE / APT: position and orientation error and parking time "
                   "over the target successes; shifts: mean gear shifts of the parked runs. Expert and oracle "
                   "runs are rows of their own.", body, notes,
                   "record `parksim closed-loop --json` outputs in results/closed_loop/")


def _task_keys(output: dict) -> set[tuple[str, int, int]]:
    return {(str(t["slot"]), int(t["spawn"]), int(t["seed"])) for t in output["tasks"] if not t.get("skipped")}


def ablation_pairs(results: list[Result]) -> list[tuple[Result, Result]]:
    """(reference, ablated) pairs: each run with follower overrides against the run of the same planner
    (checkpoint and name) and follower name without overrides that shares the most tasks with it."""
    pairs = []
    for r in results:
        o = _closed_loop_output(r)
        name, overrides = follower_of(o)
        if not overrides:
            continue
        keys = _task_keys(o)
        best: tuple[int, str] | None = None
        ref = None
        for b in results:
            ob = _closed_loop_output(b)
            if (b is r or follower_of(ob) != (name, ()) or ob.get("checkpoint") != o.get("checkpoint")
                    or ob.get("planner") != o.get("planner")):
                continue
            common = len(keys & _task_keys(ob))
            if common and (best is None or (-common, b.rel) < best):
                best, ref = (-common, b.rel), b
        if ref is not None:
            pairs.append((ref, r))
    return sorted(pairs, key=lambda p: (_planner(p[1]), follower_label(p[1].output), p[1].rel))


def _by_set(tasks: list[dict], s: str) -> dict:
    return {"tasks": tasks if s == "all" else [t for t in tasks if t.get("slot_set") == s]}


def ablation_section(results: list[Result]) -> list[str]:
    notes = Notes()
    rows = []
    for ref, r in ablation_pairs(results):
        ta, tb = ref.output["tasks"], r.output["tasks"]
        common = _task_keys(ref.output) & _task_keys(r.output)
        sets = {t.get("slot_set") for t in tb if (str(t["slot"]), int(t["spawn"]), int(t["seed"])) in common}
        sets = _sets(str(s) for s in sets) + (["all"] if len(sets) > 1 else [])
        for s in sets:
            c = compare_runs(_by_set(ta, s), _by_set(tb, s))
            d = c.parks_b - c.parks_a
            hits = sum(v for k, v in c.transitions.items() if k.endswith("-> collision"))
            rows.append([_planner(r), follower_label(r.output), s, str(c.tasks),
                         f"{c.parks_a} ({100 * c.parks_a / c.tasks:.1f} %)",
                         f"{c.parks_b} ({100 * c.parks_b / c.tasks:.1f} %)",
                         f"{d:+d} ({100 * d / c.tasks:+.1f} pt)", str(len(c.a_only)), str(len(c.b_only)),
                         f"{c.p_value:.3g}", rate_ci(hits / c.tasks, c.tasks, f"results/{r.rel} ({s})"),
                         f"{notes.ref(r)} vs {notes.ref(ref)}"])
    body = table(["planner", "follower", "slots", "tasks", "parks without overrides", "parks", "difference",
                  "parked only without", "parked only with", "McNemar p", "CR % (95 % CI)", "runs"], rows,
                 left=3) if rows else []
    return section("Follower ablation", "A run with follower overrides against the same planner's run without "
                   "them, on their common tasks: the parks of each, the tasks only one of them parks, the "
                   "exact McNemar test's two-sided p (`parksim compare`) and the collision rate with the "
                   "overrides.", body, notes,
                   "no run in results/closed_loop/ with follower overrides, `config.follower.overrides`, "
                   "beside a run of the same planner and tasks without them")


def benchmark_section(results: list[Result]) -> list[str]:
    notes = Notes()
    rows = []
    for r in sorted(results, key=lambda r: (r.output.get("suite", {}).get("name", ""), r.name(r.output.get("checkpoint")),
                                            r.rel)):
        o = r.output
        suite = o.get("suite")
        if not isinstance(suite, dict) or not isinstance(o.get("rows"), list):
            raise PageError(f"results/{r.rel}: not `parksim benchmark --json` output (no suite / rows)")
        ref = notes.ref(r)
        for row in o["rows"]:
            m = row["summary"]
            n = int(m.get("tasks") or 0)
            where = f"results/{r.rel} ({row['follower']})"
            rows.append([r.name(o.get("checkpoint")), f"{suite['name']} v{suite['version']} "
                         f"(`{str(suite['digest'])[:12]}`)", str(row["follower"]), str(n),
                         rate_ci(m.get("target_success_rate"), n, where), rate_ci(m.get("collision_rate"), n, where),
                         pct(m.get("timeout_rate")), pct(m.get("target_fail_rate")),
                         num(m.get("avg_position_error_m"), 3), num(m.get("avg_orientation_error_deg"), 2),
                         num(m.get("avg_parking_time_s"), 1), num(m.get("gear_shifts_mean"), 2), ref])
    body = table(["planner", "suite (digest)", "follower", "tasks", "TSR % (95 % CI)", "CR % (95 % CI)", "TR %",
                  "TFR %", "APE m", "AOE deg", "APT s", "shifts", "run"], rows, left=3) if rows else []
    return section("Benchmark", "A planner on a frozen task suite (`parksim benchmark`; `test` is for reporting "
                   "and nothing is tuned on it, `dev` is for tuning): the planner alone (`basic` follower: path "
                   "and tracker) and through its follower. Columns as in Closed loop.", body, notes,
                   "record `parksim benchmark --json` outputs in results/benchmark/")


def throughput_section(results: list[Result]) -> list[str]:
    notes = Notes()
    rows = []
    for r in sorted(results, key=lambda r: (_planner(r), r.rel)):
        o = _closed_loop_output(r)
        wall, y = r.record.get("wall_s"), r.record["machine"].get("yardstick_s")
        minutes = None if wall is None else float(wall) / 60
        scaled = None if minutes is None or not y else minutes / float(y)
        calls = [t["policy_calls"] for t in o["tasks"] if t.get("policy_calls")]
        rows.append([_planner(r), "+".join(s for s in _sets(o["summary"]) if s != "all"), str(len(o["tasks"])),
                     str(r.record["machine"].get("cores", "-")), num(sum(calls) / len(calls) if calls else None, 1),
                     num(minutes, 1), num(y, 3), num(scaled, 1), notes.ref(r)])
    body = table(["planner", "slots", "tasks", "cores", "ticks a task", "wall min", "yardstick s",
                  "min at a 1.0 s yardstick", "run"], rows, left=2) if rows else []
    return section("Throughput", "Closed-loop runs timed as a user waits for them (start-up included); the "
                   "yardstick (`bench/bench_closed_loop.py`'s fixed pure-Python loop) of the machine they ran on "
                   "puts their minutes on a common scale.", body, notes,
                   "record timed closed-loop runs in results/throughput/")


SECTION_WRITERS: tuple[tuple[str, Callable[[list[Result]], list[str]]], ...] = (
    ("benchmark", benchmark_section), ("dataset", dataset_section), ("open_loop", open_loop_section), ("closed_loop", closed_loop_section),
    ("closed_loop", ablation_section), ("throughput", throughput_section))


def render(results_dir: Path, page: Path) -> str:
    """The page's text for the result files under ``results_dir``, ``page`` being where it is written."""
    page_dir = page.resolve().parent
    by_section = load_results(results_dir.resolve(), page_dir)
    link = Path(os.path.relpath(results_dir.resolve(), page_dir)).as_posix() + "/"
    lines = ["# Results", "",
             f"Generated by `{GENERATOR}` from the result files in [results/]({link}); do not edit it. "
             "`python scripts/record_result.py` records a result (its docstring gives the file format and "
             f"commands), `{GENERATOR} --check` tells whether this page matches the files. After each table, "
             "every row's command, commit and machine (its yardstick: divide a time by it to put it on another "
             "machine's scale).", "",
             "The lab notebook of the measurements and the experiments is in git: "
             f"`git show {NOTEBOOK_COMMIT}:docs/results.md`.", ""]
    for name, writer in SECTION_WRITERS:
        lines += writer(by_section[name])
    while lines[-1] == "":
        lines.pop()
    return "\n".join(lines) + "\n"


def diff_summary(old: str, new: str) -> str:
    """One line: how many lines differ between ``old`` and ``new`` and where the first one is."""
    a, b = old.splitlines(), new.splitlines()
    changed, first = 0, None
    for tag, i1, i2, j1, j2 in difflib.SequenceMatcher(a=a, b=b, autojunk=False).get_opcodes():
        if tag != "equal":
            changed += max(i2 - i1, j2 - j1)
            first = i1 + 1 if first is None else first
    return f"{changed} line(s) differ, the first at line {first}"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="results_page.py", description=__doc__.split("\n\n")[0])
    ap.add_argument("--check", action="store_true", help="write nothing; exit 1 when the page is not up to date")
    ap.add_argument("--results", type=Path, default=ROOT / "results", help="the result files (default: results/)")
    ap.add_argument("--page", type=Path, default=ROOT / "docs" / "results.md", help="the page (docs/results.md)")
    a = ap.parse_args(argv)
    try:
        text = render(a.results, a.page)
    except PageError as e:
        print(f"results_page: error: {e}", file=sys.stderr)
        return 2
    if a.check:
        if not a.page.is_file():
            print(f"{a.page} does not exist; run `{GENERATOR}`")
            return 1
        old = a.page.read_text(encoding="utf-8")
        if old != text:
            print(f"{a.page} is out of date ({diff_summary(old, text)}); run `{GENERATOR}`")
            return 1
        print(f"{a.page} is up to date")
        return 0
    a.page.parent.mkdir(parents=True, exist_ok=True)
    tmp = a.page.with_name(a.page.name + ".tmp")
    tmp.write_text(text, encoding="utf-8")
    tmp.replace(a.page)
    print(f"wrote {a.page} ({text.count(chr(10))} lines)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
