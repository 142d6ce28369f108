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


def test_first_move_counts_the_standing_waypoints_before_the_target_moves():
    xy = np.array([[0.0, 0.0], [0.01, 0.0], [0.03, 0.03], [0.2, 0.0], [0.6, 0.1]])
    assert standing_frames.first_move(xy, (0.0, 0.0)) == 3  # 4 cm off is still standing
    assert standing_frames.first_move(xy + 5.0, (5.0, 5.0)) == 3  # any frame, the car's position given in it
    assert standing_frames.first_move(xy[:3], (0.0, 0.0)) is None


def test_waits_read_an_expert_episode_s_own_future_and_an_on_policy_label():
    from types import SimpleNamespace

    # a car stands at frames 3-5 after a forward run, 10 m from the goal, then reverses at 0.5 m a frame
    x = np.array([0.0, 0.5, 1.0, 1.5, 1.5, 1.5, 1.0, 0.5, 0.0])
    tl = SimpleNamespace(motion=np.array([0, 1, 1, 0, 0, 0, -1, -1, -1], np.int8), valid=np.ones(9, bool),
                         pose=np.column_stack([x, np.zeros(9), np.zeros(9)]))
    goal = np.array([10.0, 0.0])
    assert standing_frames.waits(tl, None, goal, 0.3) == [2, 1, 0]  # the wait shortens as the car stands
    wp = np.zeros((9, 30, 3), np.float32)
    wp[:, 4:, 0] = -0.5  # every label waits 4 waypoints, however long the car has stood
    valid = np.ones((9, 30), bool)
    valid[4] = False  # an unlabelled frame makes no sample
    future = SimpleNamespace(waypoints=wp, valid=valid)
    assert standing_frames.waits(tl, future, goal, 0.3) == [4, 4]
    assert standing_frames.waits(tl, None, np.array([1.5, 0.0]), 0.3) == []  # standing in the goal: not counted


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
