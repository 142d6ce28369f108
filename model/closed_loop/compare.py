"""``parksim compare``: two closed-loop runs of the same tasks, task by task (a paired comparison).

An 80-task target success rate is a noisy estimate (its standard error is ~5.6 points near 50 %), and two
planners run on the same tasks are not independent samples: most tasks park or fail for both. What tells
whether B parks more than A is the **discordant** tasks -- those one of them parks and the other does not.
Under "A and B park equally often" each discordant task is a fair coin, so the exact McNemar test is a
two-sided binomial test of ``n_ab`` (A parks, B does not) against ``n_ba`` (B parks, A does not)
(:func:`scipy.stats.binomtest`).

    parksim compare A.json B.json [--json]

``A.json`` / ``B.json``: ``parksim closed-loop --json`` outputs. Tasks are matched by (slot, spawn, seed);
skipped tasks (an invalid spawn) and tasks in only one run are counted apart, not compared.
"""

from __future__ import annotations

import json
from collections import Counter
from dataclasses import asdict, dataclass
from pathlib import Path

from parksim.errors import UserError

SUCCESS = "success"


def load_run(path: str | Path) -> dict:
    """A ``parksim closed-loop --json`` output; a missing, truncated or foreign file is a one-line UserError."""
    p = Path(path)
    if not p.is_file():
        raise UserError(f"no such closed-loop run: {p}")
    try:
        run = json.loads(p.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise UserError(f"{p}: not a closed-loop run (not JSON: {e.msg if hasattr(e, 'msg') else e})") from None
    tasks = run.get("tasks") if isinstance(run, dict) else None
    if not isinstance(tasks, list) or not all(isinstance(t, dict) and {"slot", "spawn", "seed"} <= set(t)
                                              for t in tasks):
        raise UserError(f"{p}: not a closed-loop run (no task list; write one with `parksim closed-loop --json`)")
    return run


def _key(t: dict) -> tuple[str, int, int]:
    return str(t["slot"]), int(t["spawn"]), int(t["seed"])


def _order(k: tuple) -> tuple:
    """Slots in their natural order (H2 before H10)."""
    head = k[0].rstrip("0123456789")
    tail = k[0][len(head):]
    return head, int(tail) if tail else -1, k[0], k[1], k[2]


@dataclass(frozen=True)
class PairedComparison:
    """Run B against run A on their common tasks. ``parks_a`` / ``parks_b``: successes among the ``tasks``
    common, evaluated tasks; ``a_only`` / ``b_only``: the discordant tasks' keys (parked by A and not B, and
    the reverse); ``p_value``: the exact McNemar test's two-sided p (1.0 without discordant tasks);
    ``transitions``: ``"outcome A -> outcome B"`` -> count; ``unmatched``: tasks in one run only or skipped
    in either."""

    tasks: int
    parks_a: int
    parks_b: int
    a_only: tuple
    b_only: tuple
    p_value: float
    transitions: dict
    unmatched: int

    def to_dict(self) -> dict:
        d = asdict(self)
        d["a_only"] = [list(k) for k in self.a_only]
        d["b_only"] = [list(k) for k in self.b_only]
        return d


def compare_runs(a: dict, b: dict) -> PairedComparison:
    """The paired comparison of two closed-loop runs (their ``--json`` dicts); UserError without a common task."""
    from scipy.stats import binomtest

    ta = {_key(t): t for t in a["tasks"] if not t.get("skipped")}
    tb = {_key(t): t for t in b["tasks"] if not t.get("skipped")}
    common = sorted(set(ta) & set(tb), key=_order)
    if not common:
        raise UserError("the two runs have no task in common (tasks are matched by slot, spawn and seed)")
    ok_a = {k for k in common if ta[k].get("outcome") == SUCCESS}
    ok_b = {k for k in common if tb[k].get("outcome") == SUCCESS}
    a_only, b_only = tuple(sorted(ok_a - ok_b, key=_order)), tuple(sorted(ok_b - ok_a, key=_order))
    n = len(a_only) + len(b_only)
    p = float(binomtest(len(b_only), n, 0.5).pvalue) if n else 1.0
    trans = Counter(f"{ta[k].get('outcome')} -> {tb[k].get('outcome')}" for k in common)
    unmatched = len(a["tasks"]) + len(b["tasks"]) - 2 * len(common)
    return PairedComparison(len(common), len(ok_a), len(ok_b), a_only, b_only, p,
                            dict(sorted(trans.items(), key=lambda kv: (-kv[1], kv[0]))), unmatched)


def _label(k: tuple) -> str:
    return f"{k[0]}/{k[1]}"


def format_comparison(c: PairedComparison, name_a: str = "A", name_b: str = "B") -> str:
    """The comparison for people: parks, the discordant tasks, the test, the outcome transitions."""
    pct = lambda x: 100.0 * x / c.tasks  # noqa: E731
    lines = [f"{c.tasks} common tasks" + (f" ({c.unmatched} unmatched or skipped, not compared)" if c.unmatched else ""),
             f"  {name_a} parks {c.parks_a} ({pct(c.parks_a):.1f} %), {name_b} parks {c.parks_b} ({pct(c.parks_b):.1f} %)",
             f"  parked by {name_a} only: {len(c.a_only)}" + (f"  [{' '.join(map(_label, c.a_only))}]" if c.a_only else ""),
             f"  parked by {name_b} only: {len(c.b_only)}" + (f"  [{' '.join(map(_label, c.b_only))}]" if c.b_only else ""),
             f"  exact McNemar test (two-sided): p = {c.p_value:.3g}"
             + ("  -- no evidence of a difference at the 5 % level" if c.p_value >= 0.05 else ""),
             f"  outcomes {name_a} -> {name_b}:"]
    lines += [f"    {k:<28} {v}" for k, v in c.transitions.items()]
    return "\n".join(lines)


def register(subparsers) -> None:
    """Add ``parksim compare`` (entry point ``compare = "model.closed_loop.compare:register"``)."""
    p = subparsers.add_parser("compare", help="two closed-loop runs of the same tasks, task by task (parks, the "
                                              "tasks only one parks, an exact McNemar test)",
                              description=__doc__.split("\n\n")[1])
    p.add_argument("run_a", metavar="A.json", help="`parksim closed-loop --json` output (the reference)")
    p.add_argument("run_b", metavar="B.json", help="`parksim closed-loop --json` output to compare with it")
    p.add_argument("--json", action="store_true", help="print the comparison as JSON")
    p.set_defaults(func=run)


def run(args) -> int:
    c = compare_runs(load_run(args.run_a), load_run(args.run_b))
    if args.json:
        print(json.dumps({"a": str(args.run_a), "b": str(args.run_b), **c.to_dict()}, indent=1))
    else:
        print(format_comparison(c, Path(args.run_a).stem, Path(args.run_b).stem))
    return 0
