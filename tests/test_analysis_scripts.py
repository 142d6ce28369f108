"""``scripts/standing_frames.py``: what a standing car in the expert's episodes does next (golden classes), and
its one-line error on a folder without episodes; ``scripts/trace_drive.py``: a line a policy tick."""

import importlib.util
from pathlib import Path

import numpy as np
import pytest

_spec = importlib.util.spec_from_file_location(
    "standing_frames", Path(__file__).resolve().parents[1] / "scripts" / "standing_frames.py")
standing_frames = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(standing_frames)


def test_standing_frames_are_classified_by_what_follows():
    #           0  1  2  3  4  5   6   7  8  9 10 11 12
    m = np.array([0, 1, 1, 0, 0, -1, -1, 0, -1, 0, 0, 1, 0], np.int8)
    valid = np.ones(len(m), bool)
    valid[12] = False  # outside the slice: not counted
    got = dict(standing_frames.classify(m, valid))
    assert got == {0: "start", 3: "turns", 4: "turns", 7: "continues", 9: "turns", 10: "turns"}
    valid[11:] = False  # the forward run after 9, 10 leaves the slice: they stay
    assert dict(standing_frames.classify(m, valid))[9] == "stays"


def test_a_folder_without_episodes_is_a_one_line_error(tmp_path, capsys):
    assert standing_frames.main([str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no episodes" in err[0]


# ----------------------------------------------------------------------------- scripts/trace_drive.py

_tspec = importlib.util.spec_from_file_location(
    "trace_drive", Path(__file__).resolve().parents[1] / "scripts" / "trace_drive.py")


@pytest.mark.usefixtures("needs_renderer", "one_torch_thread")
def test_trace_drive_prints_a_line_a_tick_and_the_outcome(capsys):
    trace_drive = importlib.util.module_from_spec(_tspec)
    _tspec.loader.exec_module(trace_drive)
    assert trace_drive.main(["sunnyparking-cpu", "H0", "8", "100", "--max-time", "2"]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    ticks = [ln for ln in lines if ln.lstrip()[0].isdigit()]
    assert len(ticks) == 10 and lines[-1].startswith("outcome: timeout")  # 2 s at 5 Hz
    first = ticks[0].split()
    assert first[0] == "0.0" and first[first.index("gear") + 1] == "0"  # the spawn: standing in P
    assert trace_drive.main(["sunnyparking-cpu", "H77", "8", "100"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "H77" in err[0]
