"""``parksim compare``: the paired comparison of two closed-loop runs (golden counts and p-values)."""

import json

import pytest

from model.closed_loop.compare import compare_runs, format_comparison, load_run
from parksim.cli import main
from parksim.errors import UserError


def _run(outcomes: dict) -> dict:
    """A closed-loop --json dict with one task per (slot, spawn): outcome (None = skipped)."""
    return {"tasks": [{"slot": s, "spawn": j, "seed": 100, "outcome": o, "skipped": o is None}
                      for (s, j), o in outcomes.items()]}


def test_discordant_tasks_and_the_exact_mcnemar_p():
    keys = [(f"H{i}", 0) for i in range(10)]
    a = _run({k: ("success" if i < 4 else "timeout") for i, k in enumerate(keys)})
    # B parks A's 4 and 6 more: 6 discordant tasks all one way, p = 2 * 0.5 ** 6
    b = _run({k: "success" for k in keys})
    c = compare_runs(a, b)
    assert (c.tasks, c.parks_a, c.parks_b, len(c.a_only), len(c.b_only)) == (10, 4, 10, 0, 6)
    assert c.p_value == pytest.approx(2 * 0.5 ** 6)
    assert c.transitions == {"timeout -> success": 6, "success -> success": 4}
    assert c.b_only[:2] == (("H4", 0, 100), ("H5", 0, 100))
    # 3 one way, 3 the other: no evidence; the same run: p = 1
    b2 = _run({k: ("success" if 1 <= i < 4 or 4 <= i < 7 else "collision") for i, k in enumerate(keys)})
    c2 = compare_runs(a, b2)
    assert (len(c2.a_only), len(c2.b_only)) == (1, 3) and c2.p_value == pytest.approx(0.625)
    assert compare_runs(a, a).p_value == 1.0 and "no evidence" in format_comparison(compare_runs(a, a))


def test_skipped_and_unmatched_tasks_are_not_compared():
    a = _run({("0", 0): "success", ("0", 8): None, ("3", 0): "timeout"})
    b = _run({("0", 0): "collision", ("0", 8): "success", ("5", 0): "success"})
    c = compare_runs(a, b)
    assert (c.tasks, c.parks_a, c.parks_b, c.unmatched) == (1, 1, 0, 4)
    with pytest.raises(UserError, match="no task in common"):
        compare_runs(a, _run({("9", 9): "success"}))
    assert sorted(compare_runs(a, a).to_dict()) == sorted(
        ["tasks", "parks_a", "parks_b", "a_only", "b_only", "p_value", "transitions", "unmatched"])


def test_the_command_prints_and_refuses_foreign_files(tmp_path, capsys):
    a, b = tmp_path / "a.json", tmp_path / "b.json"
    a.write_text(json.dumps(_run({("H0", 0): "success", ("H1", 0): "timeout"})))
    b.write_text(json.dumps(_run({("H0", 0): "success", ("H1", 0): "success"})))
    assert main(["compare", str(a), str(b), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert (out["parks_a"], out["parks_b"], out["b_only"]) == (1, 2, [["H1", 0, 100]])
    assert main(["compare", str(a), str(b)]) == 0 and "parked by b only: 1  [H1/0]" in capsys.readouterr().out
    (tmp_path / "cut.json").write_text(a.read_text()[:20])
    (tmp_path / "other.json").write_text(json.dumps({"planner": "x"}))
    for bad, match in (("nope.json", "no such closed-loop run"), ("cut.json", "not a closed-loop run \\(not JSON"),
                       ("other.json", "no task list")):
        with pytest.raises(UserError, match=match):
            load_run(tmp_path / bad)
        assert main(["compare", str(tmp_path / bad), str(b)]) == 2
        assert capsys.readouterr().err.count("\n") == 1
