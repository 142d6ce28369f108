"""End to end: `parksim generate` on a few tasks — read back, determinism across worker counts and
backends, resuming after SIGKILL, stats and replay."""

import hashlib
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from datagen.dataset import schema as S
from datagen.dataset.reader import EpisodeReader
from datagen.generation.generate import GenerateOptions, generate, load_rows

N_TASKS = 4  # quota 0 / 1 / 1 / 2
BATCH = 8
ROOT = Path(__file__).resolve().parent.parent


FAST = dict(sim_preset="fast", record_hz=2.5)  # 20 Hz physics, 2.5 Hz frames: same rules, less work


def _opts(out, **kw):
    return GenerateOptions(tasks=N_TASKS, out=out, seed=0, batch_size=BATCH, progress=False, **FAST, **kw)


def _digests(out: Path) -> dict[str, str]:
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted((out / "episodes").glob("*.mcap"))}


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    out = tmp_path_factory.mktemp("gen2w")
    rep = generate(_opts(out, workers=2))
    return out, rep


def test_generated_episodes_read_back_whole(reference):
    out, rep = reference
    assert rep.selection.complete and rep.episodes == N_TASKS
    assert rep.selection.chosen_counts == {1: 0, 2: 1, 3: 1, 4: 2}
    files = sorted((out / "episodes").glob("*.mcap"))
    assert len(files) == N_TASKS and not list((out / "episodes").glob("*.tmp"))
    rows = {r["episode_id"]: r for r in _manifest(out)}
    assert len(rows) == N_TASKS
    for f in files:
        with EpisodeReader(f) as ep:
            row = rows[ep.metadata["episode_id"]]
            assert ep.num_frames == int(row["num_frames"]) > 10
            assert ep.metadata["shots"] == int(row["shots"]) and ep.metadata["rendered"] is True
            assert ep.metadata["split"] == row["split"] and ep.metadata["code_version"] == S.code_version()
            for t in S.PER_FRAME_TOPICS + S.CAMERA_TOPICS + (S.TOPIC_BEV,):
                assert ep.topics[t] == ep.num_frames, t
            for t in S.STATIC_TOPICS:
                assert ep.topics[t] == 1, t
            tl = ep.timeline()
            assert tl.valid.sum() == int(row["frame_end"]) - int(row["frame_start"]) + 1
            assert tl.shift.sum() == ep.metadata["gear_shifts"]
            # slice length in 0.1 s frames (10 Hz ticks inside the slice): within one of 10 x its duration
            assert abs(int(row["slice_frames"]) - 10 * float(row["duration_s"])) <= 1 + 1e-6
            assert tl.shot.max() == ep.metadata["shots"]
            assert set(np.unique(tl.motion[tl.valid])) <= {-1, 0, 1} and (tl.motion[tl.valid] != 0).any()
            n = 0
            for fr in ep.frames(images=True, depth=True):
                n += 1
                assert fr.rgb["front"].shape == (300, 400, 3) and fr.depth["rear"].shape == (300, 400)
            assert n == ep.num_frames
            # the last frame: parked in the slot, so the rear camera sees something near (< 5 m)
            assert 0 < np.median(fr.depth["rear"][fr.depth["rear"] > 0]) < 8.0
            assert float(row["pos_err_m"]) < 0.25
    table = (out / "stats" / "filtering_table.txt").read_text()
    assert "4-shot" in table and "(2.83-6.00)" in table
    for png in ("distributions.png", "start_points.png"):
        assert (out / "stats" / png).stat().st_size > 10_000


def _manifest(out: Path):
    import csv

    with open(out / "manifest.csv") as f:
        return list(csv.DictReader(f))


@pytest.mark.slow
def test_one_worker_gives_identical_episodes(reference, tmp_path):
    out, _ = reference
    generate(_opts(tmp_path, workers=1))
    assert _digests(tmp_path) == _digests(out)
    assert (tmp_path / "manifest.csv").read_text().replace(str(tmp_path), "") == \
        (out / "manifest.csv").read_text().replace(str(out), "")


@pytest.mark.slow
def test_resimulated_episodes_are_identical(reference, tmp_path):
    """Without phase 1's cached frames, phase 2 drives the chosen tasks again: same files."""
    import shutil

    out, _ = reference
    for name in ("run.json", "raw.jsonl"):
        shutil.copy(out / name, tmp_path / name)
    rep = generate(_opts(tmp_path, workers=2))
    assert rep.written == N_TASKS and not any((tmp_path / "sim").glob("*.npz"))
    assert _digests(tmp_path) == _digests(out)


def _spawn(out: Path) -> subprocess.Popen:
    code = ("import sys; from datagen.generation.generate import GenerateOptions, generate; "
            f"generate(GenerateOptions(tasks={N_TASKS}, out=sys.argv[1], seed=0, batch_size={BATCH}, workers=2, "
            f"progress=False, **{FAST!r}))")
    return subprocess.Popen([sys.executable, "-c", code, str(out)], cwd=ROOT, start_new_session=True,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)


def _kill_when(proc: subprocess.Popen, cond, timeout: float = 240.0) -> None:
    t0 = time.monotonic()
    while not cond():
        assert proc.poll() is None, "the generation ended before it could be killed"
        assert time.monotonic() - t0 < timeout, "timed out waiting to kill the generation"
        time.sleep(0.05)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()


@pytest.mark.slow
def test_sigkill_and_restart_completes_with_no_invalid_file(reference, tmp_path):
    out, _ = reference
    # killed in phase 1, with some raw tasks done
    p = _spawn(tmp_path)
    _kill_when(p, lambda: len(load_rows(tmp_path / "raw.jsonl")) >= 3)
    assert not (tmp_path / "selection.json").exists()
    # killed again in phase 2, while an episode file is being written
    p = _spawn(tmp_path)
    ep_dir = tmp_path / "episodes"
    _kill_when(p, lambda: ep_dir.is_dir() and any(ep_dir.glob("*.mcap.tmp")))
    assert any(ep_dir.glob("*.mcap.tmp")) and not (tmp_path / "manifest.csv").exists()
    rep = generate(_opts(tmp_path, workers=2))
    assert rep.episodes == N_TASKS and not list(ep_dir.glob("*.tmp")) and not list(tmp_path.rglob("*.tmp"))
    for f in ep_dir.glob("*.mcap"):
        with EpisodeReader(f) as ep:
            assert sum(1 for _ in ep.frames(images=False, depth=False)) == ep.num_frames
    assert _digests(tmp_path) == _digests(out)
    assert len(_manifest(tmp_path)) == N_TASKS


def test_resume_refuses_other_options(reference):
    from parksim.errors import UserError

    out, _ = reference
    with pytest.raises(UserError, match="other options"):
        generate(GenerateOptions(tasks=N_TASKS + 1, out=out, seed=0, batch_size=BATCH, progress=False, **FAST))


@pytest.mark.slow
def test_ray_backend_on_a_local_instance(reference, tmp_path):
    if os.environ.get("CI"):
        import ray  # noqa: F401  (CI installs the `ray` extra: the Ray backend must be tested there)
    else:
        pytest.importorskip("ray")
    from datagen.generation.ray_backend import shutdown

    out, _ = reference
    try:
        rep = generate(_opts(tmp_path, ray="local", render=False))
    finally:
        shutdown()
    ref = json.loads((out / "selection.json").read_text())
    assert json.loads((tmp_path / "selection.json").read_text()) == ref
    assert sorted(p.name for p in (tmp_path / "episodes").glob("*.mcap")) == sorted(_digests(out))
    for f in (tmp_path / "episodes").glob("*.mcap"):
        with EpisodeReader(f) as ep:
            assert ep.metadata["rendered"] is False and ep.cameras == ()
    assert rep.episodes == N_TASKS


def _cli(monkeypatch):
    """parksim's own main() with this package's commands plugged in as the entry points will."""
    from importlib.metadata import EntryPoint

    import parksim.cli

    eps = [EntryPoint(n, f"datagen.generation.cli:register_{n}", "parksim.commands") for n in ("generate", "stats", "replay")]
    monkeypatch.setattr(parksim.cli, "entry_points", lambda group: eps if group == "parksim.commands" else [])
    return parksim.cli.main


def test_cli_stats_and_replay(reference, tmp_path, monkeypatch, capsys):
    import cv2

    out, _ = reference
    main = _cli(monkeypatch)
    assert main(["stats", str(out)]) == 0
    assert "4-shot" in capsys.readouterr().out
    ep = sorted((out / "episodes").glob("*.mcap"))[0]
    still = tmp_path / "still.png"
    assert main(["replay", str(ep), "--frame", "10", "--png", str(still)]) == 0
    img = cv2.imread(str(still))
    assert img.shape == (600, 1400, 3) and img[:, :800].std() > 10  # the camera mosaic is not blank
    video = tmp_path / "replay.mp4"
    assert main(["replay", str(ep), "--out", str(video)]) == 0
    cap = cv2.VideoCapture(str(video))
    with EpisodeReader(ep) as e:
        assert int(cap.get(cv2.CAP_PROP_FRAME_COUNT)) == e.num_frames
    cap.release()
    from parksim.video import probe

    assert probe(video)["codec"] == "h264"  # plays in browsers (not MPEG-4 Part 2)
    capsys.readouterr()
    assert main(["replay", str(ep), "--summary"]) == 0
    assert "gear_shifts" in capsys.readouterr().out


@pytest.mark.parametrize("damage", ["truncate", "flip", "foreign"])
def test_replay_of_a_bad_file_is_a_one_line_error(reference, tmp_path, monkeypatch, capsys, damage):
    out, _ = reference
    data = sorted((out / "episodes").glob("*.mcap"))[0].read_bytes()
    bad = tmp_path / "bad.mcap"
    if damage == "truncate":
        bad.write_bytes(data[: len(data) // 2])
    elif damage == "flip":
        b = bytearray(data)
        b[len(b) // 3] ^= 0x40
        bad.write_bytes(bytes(b))
    else:
        bad.write_bytes(b"PK\x03\x04 not an episode at all" * 10)
    main = _cli(monkeypatch)
    assert main(["replay", str(bad), "--out", str(tmp_path / "x.mp4")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("parksim: error: bad.mcap:") and "\n" not in err and "Traceback" not in err
    assert not (tmp_path / "x.mp4").exists()


def test_mixed_lots_generate_episodes_that_carry_their_layout(tmp_path, capsys):
    """``--lots``: the lots take turns in the raw pool, every episode's metadata holds its own layout (the
    lot its manifest row names), the episode lies in that lot, and ``parksim stats`` splits by kind."""
    from datagen.generation.stats import cmd_stats
    from parksim.layouts import lot_config

    lots = ("angled60", "parallel")
    out = tmp_path / "mixed"
    rep = generate(GenerateOptions(tasks=2, out=out, seed=0, batch_size=BATCH, progress=False, render=False,
                                   workers=1, lots=lots, **FAST))
    assert rep.episodes == 2 and json.loads((out / "run.json").read_text())["lots"] == list(lots)
    raw = load_rows(out / "raw.jsonl")
    assert all(r["lot"] == lots[i % 2] for i, r in raw.items())
    for row in _manifest(out):
        with EpisodeReader(out / row["file"]) as ep:
            lot = ep.lot()
            assert lot == lot_config(row["lot"]) and ep.metadata["lot"]["name"] == row["lot"]
            assert ep.metadata["config"]["sim"]["lot"] == lot.to_dict()
            assert ep.scenario["lot"] == lot.to_dict()  # the scenario attachment carries the same layout
    assert cmd_stats(type("A", (), {"dir": str(out), "json": True})()) == 0
    layouts = json.loads(capsys.readouterr().out)["layouts"]
    assert set(layouts["by_kind"]) == {"angled", "parallel"} and set(layouts["by_lot"]) == set(lots)
    assert sum(c["raw"] for c in layouts["by_kind"].values()) == rep.selection.pool_size
