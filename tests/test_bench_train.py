"""``bench/bench_train.py``: its core runs ``parksim train``'s own loop for a couple of steps on a tiny synthetic
set and prints every line, so the benchmark cannot rot."""

import importlib.util
import subprocess
import sys
from pathlib import Path

import pytest

from model.data.synthetic import NpzEpisodeReader, write_synthetic_episode
from model.presets import get_config

_spec = importlib.util.spec_from_file_location("bench_train", Path(__file__).resolve().parents[1] / "bench" / "bench_train.py")
bench_train = sys.modules["bench_train"] = importlib.util.module_from_spec(_spec)  # its dataclasses look it up
_spec.loader.exec_module(bench_train)

pytestmark = pytest.mark.usefixtures("one_torch_thread")


def test_the_benchmark_times_loader_step_loop_and_each_speed_up(tmp_path):
    data = tmp_path / "eps"
    data.mkdir()
    for s in range(3):
        write_synthetic_episode(data / f"ep{s}.npz", s, shots=2, split="val" if s == 2 else "train")
    cfg = get_config("tiny")  # its loader runs in the training process (0 workers)
    res = bench_train.measure(cfg, data, tmp_path / "work", steps=1, reps=1, workers=(0, 1), log=lambda *_: None,
                              opener=NpzEpisodeReader, pattern="*.npz")
    lines = res["lines"]
    assert set(lines) == {"loader W0", "loader W1", "step", "loop W0"}
    assert all(t.samples > 0 and t.per_s > 0 and t.cpu >= 0 for t in lines.values())  # a worker's: clock ticks
    assert {"channels_last", "threads 2", "loop W1"} <= set(res["pairs"])
    assert ("bf16" in res["pairs"]) == (res["bf16"] is None)
    step_arms = [a for a in res["pairs"] if not a.startswith("loop")]  # the baseline step runs beside each
    assert lines["step"].samples == len(step_arms) * cfg.train.batch_size
    out = []
    bench_train.report(res, out.append)
    assert any(s.startswith("channels_last") for s in out) and any(s.startswith("loop W1") for s in out)


def test_cpu_seconds_count_a_live_child():
    """A DataLoader worker's CPU time counts while it lives (it is reaped only when its loader goes)."""
    c0 = bench_train.cpu_seconds()
    burn = "import time\nwhile time.process_time() < 0.5: pass\nprint('done', flush=True)\ntime.sleep(60)"
    child = subprocess.Popen([sys.executable, "-c", burn], stdout=subprocess.PIPE, text=True)
    try:
        assert child.stdout.readline().strip() == "done"
        assert bench_train.cpu_seconds() - c0 >= 0.45
    finally:
        child.kill()
        child.wait()
