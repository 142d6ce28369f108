"""``scripts/results_page.py`` and ``scripts/record_result.py``: the committed ``docs/results.md`` is what the
committed ``results/`` give (the sync test); Wilson intervals, the follower-ablation row, empty sections,
``--check`` on a stale page; a failing command records nothing.

``tests/data/closed_loop_*_h0h1.json``: real ``parksim closed-loop --checkpoint sunnyparking-cpu --slots heldout
--spawns 0,8,16,24,32 --seeds 100 --no-expert --json`` outputs trimmed to slots H0 and H1 (10 tasks), their
summaries recomputed with ``model.closed_loop.metrics.summarize_by_set``: ``default`` through the default follower,
``basic`` with ``--no-guard --goal-rest 0 --goal-hold 0 --no-unstick --no-retrace`` (their configs without a
``follower`` block); ``tests/data/closed_loop_follower_block.json``: a 2-task run whose config has one.
"""

from __future__ import annotations

import copy
import importlib.util
import json
import math
import subprocess
import sys
from pathlib import Path
from types import ModuleType

import pytest

ROOT = Path(__file__).resolve().parents[1]
DATA = Path(__file__).resolve().parent / "data"


def _load(name: str) -> ModuleType:
    spec = importlib.util.spec_from_file_location(name, ROOT / "scripts" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module  # before running it: its dataclasses look their module up
    spec.loader.exec_module(module)
    return module


page = _load("results_page")
rec = _load("record_result")
HEAD = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "HEAD"], capture_output=True, text=True).stdout.strip()


def _record(output: dict, command: str = "parksim closed-loop --json", title: str | None = None,
            wall_s: float | None = 120.0, yardstick_s: float = 0.5) -> dict:
    machine = {"cpu": "Test CPU", "cores": 2, "yardstick_s": yardstick_s, "python": "3.11.7"}
    return rec.make_record(output, command, "0123456789abcdef0123456789abcdef01234567", False, machine, wall_s,
                           title)


def _write(results: Path, rel: str, record: dict) -> Path:
    p = results / rel
    p.parent.mkdir(parents=True, exist_ok=True)
    p.write_text(json.dumps(record))
    return p


def _render(tmp_path: Path) -> str:
    return page.render(tmp_path / "results", tmp_path / "docs" / "results.md")


def _section(text: str, title: str) -> str:
    """The lines of one section of a page (its heading to the next one)."""
    return text.split(f"## {title}\n", 1)[1].split("\n## ", 1)[0]


def _run(follower: dict | None, outcomes: list[str], slots: tuple[str, ...] = ("H0",)) -> dict:
    """A synthetic closed-loop output: one task per outcome at spawns 0, 1, ... of each slot."""
    from model.closed_loop.metrics import summarize_by_set

    tasks = [{"slot": s, "spawn": i, "seed": 100, "slot_set": "heldout" if s.startswith("H") else "train",
              "outcome": o, "pos_err_m": 0.1, "yaw_err_deg": 1.0, "parking_time_s": 20.0, "gear_shifts": 3,
              "policy_calls": 100}
             for s in slots for i, o in enumerate(outcomes)]
    config = {"guard": True} if follower is None else {"guard": True, "follower": follower}
    return {"planner": "sunnyparking", "checkpoint": "sunnyparking-cpu", "config": config,
            "summary": summarize_by_set(tasks), "tasks": tasks}


def test_committed_page_matches_committed_results():
    want = page.render(ROOT / "results", ROOT / "docs" / "results.md")
    assert (ROOT / "docs" / "results.md").read_text(encoding="utf-8") == want, \
        "docs/results.md is out of date: run `python scripts/results_page.py`"
    assert page.main(["--check"]) == 0
    assert len(want.splitlines()) <= 300


def test_wilson_interval_golden_values():
    from scipy.stats import binomtest

    lo, hi = page.wilson(73, 80)
    ci = binomtest(73, 80).proportion_ci(method="wilson")
    assert (lo, hi) == (ci.low, ci.high)
    # the score interval by its formula, z = 1.959964 (two-sided 95 %)
    z, n, p = 1.959963984540054, 80, 73 / 80
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    assert lo == pytest.approx(centre - half, abs=1e-12) and hi == pytest.approx(centre + half, abs=1e-12)
    assert (round(lo, 4), round(hi, 4)) == (0.8302, 0.9570)
    assert page.rate_ci(73 / 80, 80, "x") == "91.2 (83.0-95.7)"
    assert page.rate_ci(0.0, 80, "x") == "0.0 (0.0-4.6)"
    assert page.rate_ci(None, 0, "x") == "-"
    with pytest.raises(page.PageError, match="no count"):
        page.rate_ci(0.333, 80, "x")


def test_closed_loop_rows_of_real_runs(tmp_path):
    run = json.loads((DATA / "closed_loop_default_h0h1.json").read_text())
    expert = _run(None, ["success"] * 4)
    expert.update(planner="expert", checkpoint="expert")
    _write(tmp_path / "results", "closed_loop/a_default.json", _record(run, "parksim closed-loop --checkpoint x"))
    _write(tmp_path / "results", "closed_loop/b_expert.json", _record(expert, "parksim closed-loop --checkpoint expert"))
    text = _render(tmp_path)
    rows = [line for line in _section(text, "Closed loop").splitlines() if line.startswith("| ")][1:]
    tsr = run["summary"]["heldout"]["target_success_rate"]
    k = round(10 * tsr)
    lo, hi = page.wilson(k, 10)
    assert rows[0].startswith("| expert | default | heldout | 4 | 100.0 (51.0-100.0) |")
    assert rows[1].startswith(f"| sunnyparking-cpu | default | heldout | 10 | {100 * k / 10:.1f} "
                              f"({100 * lo:.1f}-{100 * hi:.1f}) | 0.0 (0.0-27.8) |")
    assert "[2] [closed_loop/a_default.json](../results/closed_loop/a_default.json): " \
           "`parksim closed-loop --checkpoint x`; commit 0123456789; yardstick 0.500 s (Test CPU, 2 cores, " \
           "Python 3.11.7); 2.0 min" in text
    assert _render(tmp_path) == text  # deterministic


def test_follower_block_names_the_row_and_pairs_the_ablation(tmp_path):
    results = tmp_path / "results"
    # 10 tasks: the default parks 8, guard=off parks 5 -- 4 parked by the default only, 1 by guard=off only
    a = ["success"] * 7 + ["success", "timeout", "timeout"]
    b = ["success"] * 4 + ["collision"] * 3 + ["timeout", "success", "timeout"]
    _write(results, "closed_loop/default.json", _record(_run({"name": "default", "overrides": []}, a)))
    _write(results, "closed_loop/noguard.json",
           _record(_run({"name": "default", "overrides": ["guard=off"], "guard": False}, b)))
    _write(results, "closed_loop/basic.json", _record(_run({"name": "basic", "overrides": []}, b)))
    text = _render(tmp_path)
    cl = _section(text, "Closed loop")
    assert "| sunnyparking-cpu | basic | heldout | 10 | 50.0 (23.7-76.3) | 30.0 (10.8-60.3) |" in cl
    assert "guard=off" not in cl  # an ablated run is a row of the ablation table only
    ab = [line for line in _section(text, "Follower ablation").splitlines() if line.startswith("| ")]
    assert len(ab) == 2  # head, one row: basic has no overrides, the default is the reference
    from scipy.stats import binomtest

    p = binomtest(1, 5).pvalue
    assert ab[1] == (f"| sunnyparking-cpu | default guard=off | heldout | 10 | 8 (80.0 %) | 5 (50.0 %) | -3 (-30.0 pt) "
                     f"| 4 | 1 | {p:.3g} | 30.0 (10.8-60.3) | [1] vs [2] |")
    assert "- [1] [closed_loop/noguard.json]" in _section(text, "Follower ablation")


def test_real_runs_name_their_follower_and_pair_as_an_ablation(tmp_path):
    block = json.loads((DATA / "closed_loop_follower_block.json").read_text())
    default = json.loads((DATA / "closed_loop_default_h0h1.json").read_text())
    basic = json.loads((DATA / "closed_loop_basic_h0h1.json").read_text())
    assert page.follower_of(block) == ("default", ())
    assert page.follower_of(default) == page.follower_of(basic) == ("default", ())  # no block: the default
    overrides = ["goal_hold=off", "goal_rest=off", "guard=off", "retrace=off", "unstick=off"]
    basic["config"]["follower"] = {**block["config"]["follower"], "overrides": overrides}
    _write(tmp_path / "results", "closed_loop/default.json", _record(default))
    _write(tmp_path / "results", "closed_loop/rules_off.json", _record(basic))
    text = _render(tmp_path)
    assert "| sunnyparking-cpu | default | heldout | 10 | 70.0 (39.7-89.2) | 0.0 (0.0-27.8) | 30.0 |" in text
    assert "| sunnyparking-cpu | default " + " ".join(overrides) + " | heldout | 10 | 50.0 (23.7-76.3) |" not in text
    c = page.compare_runs(default, basic)
    hits = sum(t["outcome"] == "collision" for t in basic["tasks"])
    assert (c.parks_a, c.parks_b, len(c.a_only), len(c.b_only)) == (7, 5, 3, 1)
    row = [line for line in _section(text, "Follower ablation").splitlines() if line.startswith("| ")][1]
    assert row == ("| sunnyparking-cpu | default " + " ".join(overrides) + " | heldout | 10 | 7 (70.0 %) | 5 (50.0 %) "
                   f"| -2 (-20.0 pt) | 3 | 1 | {c.p_value:.3g} | {page.rate_ci(hits / 10, 10, 't')} | [1] vs [2] |")
    assert c.p_value == pytest.approx(0.625)


def test_empty_results_give_a_page_of_empty_sections(tmp_path):
    text = _render(tmp_path)  # no results/ folder at all
    for title in ("Benchmark", "Dataset", "Open loop", "Closed loop", "Follower ablation", "Throughput"):
        assert _section(text, title).strip().startswith("No results recorded (")
    assert "Generated by `python scripts/results_page.py`" in text and "[results/](../results/)" in text


def test_sections_of_one_kind_leave_the_others_empty(tmp_path):
    results = tmp_path / "results"
    stats = {"categories": {"2": {"avg_speed_kmh": {"p10": 3.18, "p90": 5.19, "paper": [2.9, 6.7]},
                                  "slice_frames": {"p10": 111, "p90": 182, "paper": [101, 210]},
                                  "traj_len_m": {"p10": 13.3, "p90": 21.3, "paper": [12.8, 25.2]},
                                  "raw": 43, "kept": 22, "count": 12}},
             "shots_raw": {"1": 3, "2": 43, "3": 36, "4": 135, "5+": 23}, "splits": {"train": 48, "val": 6, "test": 6}}
    _write(results, "dataset/d60.json", _record(stats, "parksim stats /data/d60 --json", title="D60"))
    ev = {"checkpoint": "/work/model/pretrained/sunnyparking-cpu.pt", "split": "test", "episodes": 51, "samples": 3000, "l2_m": 0.97912,
          "l2_1s_m": 0.2534, "l2_2s_m": 0.5, "fourier_diff": 1.5, "hausdorff_m": 1.2, "ahe_deg": 3.456,
          "motion_accuracy": 0.95, "shift_error_m": 0.8, "shift_count_accuracy": 0.7, "false_stand_rate": None,
          "shifts_true": 40, "shifts_missed": 5, "shifts_spurious": 7}
    _write(results, "open_loop/sp.json", _record(ev, "parksim evaluate sunnyparking-cpu --json"))
    _write(results, "other/not_ours.json", {"schema": "something/else"})  # another schema: left alone
    text = _render(tmp_path)
    ds = _section(text, "Dataset")
    assert "| D60 | 60 | 48 | 6 | 6 | 3 | 43 | 36 | 135 | 23 | [1] |" in ds
    assert "| D60 | 2-shot | 43 | 22 | 12 | 3.18-5.19 (2.90-6.70) | 111-182 (101-210) | 13.3-21.3 (12.8-25.2) | [1] |" in ds
    assert ("| sunnyparking-cpu | test | 51 | 3000 | 0.979 | 0.253 | 0.500 | 1.500 | 1.200 | 3.46 | 95.0 | 0.800 "
            "| 70.0 | - | 40 / 5 / 7 | [1] |") in _section(text, "Open loop")
    for title in ("Closed loop", "Follower ablation", "Throughput"):
        assert _section(text, title).strip().startswith("No results recorded (")


def test_benchmark_rows_name_the_suite_and_each_follower(tmp_path):
    from model.benchmark.cli import SCHEMA, rates_ci
    from model.closed_loop.metrics import summarize

    rows = []
    for follower, outcomes in (("basic", ["success", "collision", "collision", "timeout"]), ("default", ["success"] * 3 + ["timeout"])):
        tasks = _run(None, outcomes)["tasks"]
        summary = summarize(tasks)
        rows.append({"follower": follower, "config": {}, "summary": summary, "ci95": rates_ci(summary)})
    out = {"schema": SCHEMA, "suite": {"name": "test", "version": 1, "digest": "61cfde289520dbb5c943491c", "tasks": 4,
                                       "description": "x"}, "checkpoint": "sunnyparking-cpu", "planner": "sunnyparking",
           "rows": rows, "tasks": {}}
    _write(tmp_path / "results", "benchmark/v1_test.json", _record(out, "parksim benchmark --suite test --json"))
    text = _section(_render(tmp_path), "Benchmark")
    got = [line for line in text.splitlines() if line.startswith("| ")][1:]
    assert got[0].startswith("| sunnyparking-cpu | test v1 (`61cfde289520`) | basic | 4 | 25.0 (4.6-69.9) | "
                             "50.0 (15.0-85.0) | 25.0 | 0.0 | 0.100 | 1.00 | 20.0 |")
    assert got[1].startswith("| sunnyparking-cpu | test v1 (`61cfde289520`) | default | 4 | 75.0 (30.1-95.4) | "
                             "0.0 (0.0-49.0) | 25.0 |")
    assert "[1] [benchmark/v1_test.json]" in text
    _write(tmp_path / "results", "benchmark/bad.json", _record({"rows": []}))
    with pytest.raises(page.PageError, match="not `parksim benchmark --json` output"):
        _render(tmp_path)


def test_throughput_scales_minutes_by_the_yardstick(tmp_path):
    run = _run(None, ["success", "timeout"], slots=("0", "H0"))
    _write(tmp_path / "results", "throughput/grid.json", _record(run, wall_s=600.0, yardstick_s=0.5))
    row = [line for line in _section(_render(tmp_path), "Throughput").splitlines() if line.startswith("| ")][1]
    assert row == "| sunnyparking-cpu | train+heldout | 4 | 2 | 100.0 | 10.0 | 0.500 | 20.0 | [1] |"


def test_check_fails_on_a_stale_page_and_writes_nothing(tmp_path, capsys):
    results, md = tmp_path / "results", tmp_path / "docs" / "results.md"
    args = ["--results", str(results), "--page", str(md)]
    assert page.main(["--check", *args]) == 1  # no page yet
    assert not md.exists()
    assert page.main(args) == 0
    assert page.main(["--check", *args]) == 0
    _write(results, "closed_loop/r.json", _record(_run(None, ["success", "timeout"])))
    capsys.readouterr()
    before = md.read_text()
    assert page.main(["--check", *args]) == 1
    out = capsys.readouterr().out.strip().splitlines()
    assert len(out) == 1 and "out of date" in out[0] and "line(s) differ" in out[0]
    assert md.read_text() == before
    (results / "closed_loop" / "broken.json").write_text('{"schema": "parksim.res')
    assert page.main(["--check", *args]) == 2  # a truncated file is an error, not a page


def test_record_result_refuses_a_failing_command(tmp_path, capsys):
    out = tmp_path / "results" / "dataset" / "x.json"
    assert rec.main(["--out", str(out), "--", "parksim", "stats", str(tmp_path / "nothing"), "--json"]) == 1
    assert not out.exists() and not out.parent.exists()
    assert "exited with status 2; nothing written" in capsys.readouterr().err
    assert rec.main(["--out", str(out), "--", "python", "-c", "1"]) == 1  # not a parksim command
    assert not out.exists()


def test_record_result_runs_a_command(tmp_path):
    a = DATA / "closed_loop_default_h0h1.json"
    b = tmp_path / "b.json"
    run = json.loads(a.read_text())
    run2 = copy.deepcopy(run)
    run2["tasks"][0]["outcome"] = "timeout"
    b.write_text(json.dumps(run2))
    out = tmp_path / "r" / "cmp.json"
    assert rec.main(["--out", str(out), "--title", "cmp", "--", "parksim", "compare", str(a), str(b), "--json"]) == 0
    got = json.loads(out.read_text())
    assert got["schema"] == "parksim.result/1" and got["title"] == "cmp"
    assert got["command"] == f"parksim compare {a} {b} --json"
    assert got["commit"] == HEAD and isinstance(got["dirty"], bool)
    assert set(got["machine"]) == {"cpu", "cores", "yardstick_s", "python"} and got["machine"]["yardstick_s"] > 0
    assert got["wall_s"] > 0 and got["output"]["tasks"] == 10 and got["output"]["parks_b"] == got["output"]["parks_a"] - 1


def test_record_result_from_file(tmp_path):
    out = tmp_path / "throughput" / "grid.json"
    argv = ["--out", str(out), "--from-file", str(DATA / "closed_loop_default_h0h1.json"), "--command",
            "parksim closed-loop --slots heldout --json", "--commit", HEAD[:10], "--wall-s", "90.5",
            "--yardstick-s", "0.42", "--cpu", "Other CPU", "--cores", "16"]
    assert rec.main(argv) == 0
    got = json.loads(out.read_text())
    assert got["commit"] == HEAD and got["dirty"] is False and got["wall_s"] == 90.5
    assert got["machine"]["cpu"] == "Other CPU" and got["machine"]["cores"] == 16 and got["machine"]["yardstick_s"] == 0.42
    assert got["output"] == json.loads((DATA / "closed_loop_default_h0h1.json").read_text())
    assert rec.main([*argv[:-2], "--commit", "f" * 40]) == 1  # not a commit here
    assert rec.main(["--out", str(out), "--from-file", str(out)]) == 1  # no --command / --commit


def test_a_recorded_input_is_named_in_the_rows_footnote(tmp_path):
    """``--input``: what made the command's input (a dataset's ``generate``) is kept and shown with the row."""
    out = tmp_path / "results" / "closed_loop" / "run.json"
    made = "parksim generate --tasks 2 --seed 0 --out D (commit 0123456789)"
    argv = ["--out", str(out), "--from-file", str(DATA / "closed_loop_default_h0h1.json"), "--command",
            "parksim closed-loop --slots heldout --json", "--commit", HEAD[:10], "--input", made]
    assert rec.main(argv) == 0
    assert json.loads(out.read_text())["inputs"] == [made]
    assert f"input: `{made}`" in _section(_render(tmp_path), "Closed loop")


def test_readme_quotes_the_shipped_planners_test_benchmark():
    """The README's figures of the shipped planner are its recorded `test` benchmark's, not typed-in ones."""
    out = json.loads((ROOT / "results" / "benchmark" / "sunnyparking-cpu_test.json").read_text())["output"]
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    assert out["suite"]["name"] == "test" and f"({out['suite']['tasks']} held-out tasks" in readme
    rows = {r["follower"]: r for r in out["rows"]}
    for follower in ("default", "basic"):
        s, ci = rows[follower]["summary"], rows[follower]["ci95"]["target_success_rate"]
        assert (f"{100 * s['target_success_rate']:.1f} % ({'95 % CI ' if follower == 'default' else ''}"
                f"{100 * ci[0]:.1f}-{100 * ci[1]:.1f} %") in readme, follower
    assert rows["default"]["summary"]["collision_rate"] == 0.0 and "no collision" in readme
    assert f"collisions {100 * rows['basic']['summary']['collision_rate']:.1f} %" in readme
