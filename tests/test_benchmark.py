"""``parksim benchmark`` and its frozen suites (model.benchmark)."""

import json

import pytest

from model.benchmark import suites as S
from parksim.errors import UserError


def test_the_shipped_suites_are_what_their_recipes_give():
    dev, test = S.load_suite("dev"), S.load_suite("test")
    assert list(dev.tasks) == S.dev_tasks() and len(dev.tasks) == 480
    assert len(test.tasks) == S.TEST_TASKS == 256 and len(set(test.tasks)) == 256
    assert {s for s, _, _ in test.tasks} == {f"H{i}" for i in range(16)}  # held-out slots, 16 tasks each
    assert all(S.TEST_SEED_LO <= k < S.TEST_SEED_HI for _, _, k in test.tasks)
    assert list(test.tasks) == S.draw_test()  # the one draw, reproduced
    assert dev.digest == S.suite_digest("dev", 1, dev.tasks) and dev.digest != test.digest
    # no other code's seeds fall in the test range: DAgger's draws, datasets below seed 4,000,000, the defaults
    from model.dagger.config import SEED_HI

    assert SEED_HI <= S.TEST_SEED_LO and 105 < S.TEST_SEED_LO
    assert 1000 * (4_000_000 - 1) + 999 < S.TEST_SEED_LO  # a dataset's scene seeds 1000 S + r, r < 1000


def test_bad_suites_are_one_line_errors(tmp_path):
    with pytest.raises(UserError, match="unknown suite 'nope'"):
        S.load_suite("nope")
    bad = tmp_path / "bad.json"
    bad.write_text("{")
    with pytest.raises(UserError, match="not a suite file"):
        S.load_suite(str(bad))
    bad.write_text(json.dumps({"schema": S.SCHEMA, "name": "x", "version": 1, "tasks": []}))
    with pytest.raises(UserError, match="at least one task"):
        S.load_suite(str(bad))


@pytest.mark.slow
def test_the_command_reports_basic_and_the_follower_with_intervals(tmp_path, run_parksim, needs_renderer):
    suite = tmp_path / "two.json"
    S.write_suite(suite, "two", 1, "two tasks", [("H3", 8, 100), ("10", 16, 100)])
    report = tmp_path / "b.md"
    out = run_parksim("benchmark", "--checkpoint", "oracle", "--suite", str(suite), "--workers", "1", "--no-expert",
                      "--json", "--quiet", "--report", str(report)).stdout
    res = json.loads(out)
    assert res["schema"] == "parksim.benchmark/1" and res["suite"]["digest"] == S.load_suite(str(suite)).digest
    assert [r["follower"] for r in res["rows"]] == ["basic", "default"]
    assert [r["config"]["follower"]["name"] for r in res["rows"]] == ["basic", "default"]
    for row in res["rows"]:
        s, ci = row["summary"], row["ci95"]
        assert s["tasks"] == 2 and ci["target_success_rate"][0] <= s["target_success_rate"] <= ci["target_success_rate"][1]
    assert "| basic |" in report.read_text() and "| default |" in report.read_text()
    assert len(res["tasks"]["basic"]) == len(res["tasks"]["default"]) == 2
