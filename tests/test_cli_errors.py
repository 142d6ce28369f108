"""Bad input on the command line: one line ``parksim: error: ...``, exit status 2, nothing written.

The cases: a plain file used as a folder, unwritable places, bad numbers, binary and truncated files;
and the exit-status contract of ``parksim plan`` (1: no path, 2: bad input).
"""

from __future__ import annotations

import json
import math
import subprocess
import sys

import pytest

from parksim.cli import main


def _run(capsys, *argv: str) -> tuple[int, str, str]:
    rc = main(list(argv))
    cap = capsys.readouterr()
    return rc, cap.out, cap.err


def _bad(capsys, *argv: str, match: str) -> str:
    """Run ``parksim ARGV``: expect exit 2 and exactly one stderr line ``parksim: error: ...MATCH...``."""
    rc, out, err = _run(capsys, *argv)
    lines = err.strip().splitlines()
    assert rc == 2, (rc, out, err)
    assert len(lines) == 1 and lines[0].startswith("parksim: error: "), err
    assert match in lines[0], lines[0]
    return lines[0]


@pytest.fixture
def cwd(tmp_path, monkeypatch):
    """A scratch working directory holding ``afile``, a plain file used as a folder below."""
    monkeypatch.chdir(tmp_path)
    (tmp_path / "afile").write_text("")
    return tmp_path


def _listing(path) -> list[str]:
    return sorted(str(p.relative_to(path)) for p in path.rglob("*"))


# ------------------------------------------------------------------------------------ unwritable outputs
@pytest.mark.parametrize("argv, match", [
    (("lot", "--slot", "3", "--out", "afile/x.png"), "afile is a file, not a folder"),
    (("lot", "--slot", "3", "--out", "/proc/x.png"), "cannot write in /proc"),
    (("lot", "--slot", "3", "--out", "nodir/x.png"), "does not exist"),
    (("task", "--slot", "3", "--export", "afile/x.json"), "afile is a file, not a folder"),
    (("task", "--slot", "3", "--export-mesh", "afile/x.glb"), "afile is a file, not a folder"),
    (("render", "--slot", "3", "--out", "afile/x.png"), "afile is a file, not a folder"),
    (("generate", "--tasks", "1", "--out", "afile/sub"), "afile is a file, not a folder"),
    (("generate", "--tasks", "1", "--out", "afile"), "is a file, not a folder"),
    (("train", "--data", ".", "--config", "tiny", "--out", "afile/run"), "afile is a file, not a folder"),
    (("closed-loop", "--checkpoint", "expert", "--slots", "0", "--spawns", "0", "--video", "afile/v"),
     "afile is a file, not a folder"),
])
def test_unwritable_outputs_are_one_line_errors(capsys, cwd, argv, match):
    before = _listing(cwd)
    _bad(capsys, *argv, match=match)
    assert _listing(cwd) == before


def test_evaluate_dump_predictions_into_a_file_is_an_error(capsys, cwd):
    (cwd / "ckpt.pt").write_bytes(b"")  # the output is checked before the checkpoint is read
    (cwd / "data").mkdir()
    _bad(capsys, "evaluate", "--checkpoint", "ckpt.pt", "--data", "data", "--dump-predictions", "afile/p.npz",
         match="--dump-predictions 'afile/p.npz': ")
    _bad(capsys, "evaluate", "--checkpoint", "ckpt.pt", "--data", "data", "--report", "afile/rep",
         match="--report 'afile/rep': ")


def test_plan_png_into_a_file_is_an_error_before_planning(capsys, cwd):
    assert _run(capsys, "task", "--slot", "3", "--export", "s.json")[0] == 0
    _bad(capsys, "plan", "--scenario", "s.json", "--png", "afile/p.png", match="--png 'afile/p.png'")
    _bad(capsys, "plan", "--scenario", "s.json", "--png", "p.txt", match="must end in one of .png")


# ------------------------------------------------------------------------------------------- lot --out
def test_lot_out_names(capsys, cwd):
    (cwd / "DIR").mkdir()
    _bad(capsys, "lot", "--slot", "3", "--out", "DIR", match="is a directory")
    _bad(capsys, "lot", "--slot", "3", "--out", "name", match="must end in one of .png, .jpg, .jpeg, .pdf, .svg")
    _bad(capsys, "lot", "--slot", "3", "--out", "lot.txt", match="must end in one of .png")
    assert _listing(cwd) == ["DIR", "afile"]
    rc, out, _ = _run(capsys, "lot", "--slot", "3", "--out", "DIR/lot.png")
    assert rc == 0 and out.strip() == "wrote DIR/lot.png"
    assert (cwd / "DIR" / "lot.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


# ------------------------------------------------------------------------------------------- numbers
@pytest.mark.parametrize("argv, match", [
    (("render", "--slot", "3", "--out", "r.png", "--pose", "nan,nan,nan"), "must be finite"),
    (("render", "--slot", "3", "--out", "r.png", "--pose", "1,2,inf"), "must be finite"),
    (("render", "--slot", "3", "--out", "r.png", "--max-depth", "0"), "--max-depth must be positive"),
    (("render", "--slot", "3", "--out", "r.png", "--max-depth", "-5"), "--max-depth must be positive"),
    (("render", "--slot", "3", "--out", "r.png", "--max-depth", "nan"), "--max-depth must be a finite number"),
    (("generate", "--tasks", "0", "--out", "g"), "--tasks must be at least 1, got 0"),
    (("generate", "--tasks", "1", "--record-hz", "0", "--out", "g"), "--record-hz must be a positive"),
    (("generate", "--tasks", "1", "--record-hz", "-5", "--out", "g"), "--record-hz must be a positive"),
    (("generate", "--tasks", "1", "--record-hz", "nan", "--out", "g"), "--record-hz must be a positive"),
    (("generate", "--tasks", "1", "--record-hz", "inf", "--out", "g"), "--record-hz must be a positive"),
    (("generate", "--tasks", "1", "--record-hz", "3", "--out", "g"), "must divide the physics rate 50 Hz"),
    (("closed-loop", "--checkpoint", "expert", "--slots", "0", "--spawns", "0", "--follower-set", "policy_hz=3"),
     "policy rate 3.0 Hz must divide the physics rate 50.0 Hz"),
    (("closed-loop", "--checkpoint", "expert", "--slots", "0", "--spawns", "0", "--follower-set", "policy_hz=0"),
     "policy_hz must be a positive number of Hz"),
    (("closed-loop", "--checkpoint", "expert", "--slots", "0", "--spawns", "0", "--follower-set", "policy_hz=nan"),
     "policy_hz must be a positive number of Hz"),
    (("closed-loop", "--checkpoint", "expert", "--slots", "0", "--spawns", "0", "--follower", "nope"),
     "unknown follower 'nope'"),
    (("dagger", "--checkpoint", "c.pt", "--data", "d", "--out", "g", "--follower-set", "guard.margin=-2"),
     "guard.margin must be a finite number >= 0"),
    (("dagger", "--checkpoint", "c.pt", "--data", "d", "--out", "g", "--lr", "0"), "--lr must be a positive number"),
    (("train", "--data", "d", "--config", "tiny", "--out", "g", "--lr=-1e-4"), "--lr must be a positive number"),
    (("train", "--data", "d", "--config", "tiny", "--out", "g", "--lr", "nan"), "--lr must be a positive number"),
])
def test_bad_numbers_are_refused_before_anything_is_written(capsys, cwd, argv, match):
    _bad(capsys, *argv, match=match)
    assert _listing(cwd) == ["afile"]  # no run.json pinning g/ to a bad rate, no image


def test_a_good_rate_still_runs_after_a_refused_one(cwd):
    from datagen.generation.generate import GenerateOptions, check_record_hz
    from parksim.errors import UserError

    with pytest.raises(UserError):
        GenerateOptions(tasks=1, out=cwd / "g", record_hz=0.0)
    for hz in (1.0, 2.0, 5.0, 10.0, 25.0, 50.0):
        check_record_hz(hz)
    check_record_hz(10.0, "fast")  # 20 Hz physics
    with pytest.raises(UserError, match="20 Hz"):
        check_record_hz(25.0, "fast")


# ------------------------------------------------------------------------------------ plan --scenario
@pytest.fixture
def scenario(capsys, cwd):
    assert _run(capsys, "task", "--slot", "3", "--export", "s.json")[0] == 0
    return json.loads((cwd / "s.json").read_text())


def _write(cwd, name, d) -> str:
    (cwd / name).write_text(json.dumps(d))  # json writes NaN and Infinity, which Python's reader accepts
    return name


@pytest.mark.parametrize("edit, match", [
    (lambda d: d["obstacles"][0].update(x=math.nan), "x must be a finite number"),
    (lambda d: d["obstacles"][0].update(width=math.inf), "width must be a finite number"),
    (lambda d: d["bounds"].update(x_max=math.inf), "bounds must be finite"),
    (lambda d: d["bounds"].update(y_min=math.nan), "bounds must be finite"),
    (lambda d: d["obstacles"][0].update(kind="spaceship"), "kind 'spaceship' is not one of car, curb, wall, pillar"),
    (lambda d: d["obstacles"][0].pop("kind"), "kind None is not one of"),
    (lambda d: d["vehicle"].update(length=math.inf), "every dimension must be a finite number"),
    (lambda d: d["start"].update(yaw=math.nan), "start and goal must be finite"),
])
def test_plan_refuses_non_finite_and_unknown_fields(capsys, cwd, scenario, edit, match):
    edit(scenario)
    _bad(capsys, "plan", "--scenario", _write(cwd, "bad.json", scenario), match=match)


def test_plan_refuses_a_binary_file(capsys, cwd):
    (cwd / "bin.json").write_bytes(b"\x89PNG\r\n\x1a\n\xff\xfe\x00\x01" * 20)
    _bad(capsys, "plan", "--scenario", "bin.json", match="not a text (UTF-8 JSON) file")


def test_plan_exit_status_contract(capsys, cwd, scenario):
    """0 solved, 1 a valid scenario without a path (a result, ``parksim: no path: ...``), 2 bad input."""
    o = scenario["obstacles"][0]
    scenario["start"].update(x=o["x"], y=o["y"])  # the start inside a parked car
    name = _write(cwd, "blocked.json", scenario)
    rc, out, err = _run(capsys, "plan", "--scenario", name)
    assert rc == 1 and err == "" and out.startswith("parksim: no path: start pose overlaps obstacle")
    rc, out, _ = _run(capsys, "plan", "--scenario", name, "--json")
    assert rc == 1 and json.loads(out)["success"] is False
    _bad(capsys, "plan", "--scenario", "missing.json", match="not found")


# ----------------------------------------------------------------------------------------------- stats
@pytest.mark.parametrize("broken, text", [
    ("selection.json", '{"pool_size": 4, "chosen": [1, 2'),
    ("selection.json", "[1, 2, 3]"),
    ("selection.json", '{"pool_size": 4}'),
    ("run.json", '{"tasks": 1, "se'),
    ("run.json", "\xff\xfe"),
])
def test_stats_on_truncated_json_is_one_line(capsys, cwd, broken, text):
    d = cwd / "gen"
    d.mkdir()
    (d / "raw.jsonl").write_text("")
    (d / "selection.json").write_text(json.dumps({"pool_size": 0, "chosen": [], "quota": {"1": 1}}))
    (d / "run.json").write_text(json.dumps({"tasks": 1}))
    (d / broken).write_text(text, encoding="latin-1")
    _bad(capsys, "stats", "gen", match=f"gen/{broken}")


# ----------------------------------------------------------------------------------------- the process
def test_the_process_prints_one_line_and_exits_2(tmp_path):
    """The same through a real process (what a shell user sees), no traceback."""
    (tmp_path / "afile").write_text("")
    r = subprocess.run([sys.executable, "-m", "parksim.cli", "lot", "--slot", "3", "--out", "afile/x.png"],
                       capture_output=True, text=True, cwd=tmp_path)
    assert r.returncode == 2 and r.stdout == ""
    assert r.stderr.strip().splitlines() == [f"parksim: error: --out 'afile/x.png': {tmp_path}/afile is a file, "
                                             "not a folder"]


def test_train_from_missing_init_weights_is_a_one_line_error(capsys, cwd):
    (cwd / "data").mkdir()
    _bad(capsys, "train", "--data", "data", "--config", "tiny", "--out", "run", "--init-weights", "nope.pt",
         match="--init-weights nope.pt: no such checkpoint")
    assert not (cwd / "run").exists()
