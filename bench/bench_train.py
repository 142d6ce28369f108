"""Training throughput: real optimisation steps of ``parksim train``'s own loop on a real dataset.

    python bench/bench_train.py [--data DIR] [--cache DIR] [--config cpu/closed_loop_reflect] [--steps 4]
                                [--reps 2] [--workers 0,1,2] [--arms channels_last,bf16,threads 2]
                                [--no-procs] [--json FILE]

Without ``--data`` a small set is generated first (``parksim generate --tasks 4 --seed 0``) into a temporary
folder. Every figure is samples per second, wall-clock and per CPU-second (``cpu/s``: the CPU time of this
process and of its children -- DataLoader workers, training processes -- so a loaded machine's wall figures
can be read beside them). The lines:

* ``loader Wn``: the DataLoader alone (``--steps`` x 4 batches of the config's batch, ``n`` worker processes):
  far above the step's rate means the loader is never the bottleneck;
* ``step``: the training step alone (``model.training.train._step``: forward, losses, backward, clipping,
  Adam, schedule) on batches fetched beforehand, one torch thread;
* ``loop Wn``: the whole loop (``model.training.train._epoch``: loader + steps, as ``parksim train`` runs it)
  with ``n`` loader workers;
* after them each speed-up against its baseline measured in the same process, the two interleaved
  (baseline, candidate, baseline, candidate, ... ``--reps`` times) so that a drift of the machine's load
  cancels: ``channels_last`` (the conv encoders' weights and activations in NHWC), ``bf16`` (bfloat16
  autocast on the CPU, only where oneDNN has native bf16 kernels -- under the AVX2 pin of ``model`` it
  has none: run with ``PARKSIM_NATIVE_ISA=1`` on an AVX512-BF16 / AMX CPU; "not supported" otherwise),
  ``threads 2`` (one process with two torch threads), and the loop with each ``--workers`` count against
  the preset's; a ratio is the candidate's samples/s over the baseline's (> 1: faster);
* ``procs P``: ``parksim train --procs P --threads 1 --max-steps`` as a user runs it (skip with
  ``--no-procs``): wall samples/s of the loop from its ``metrics.csv``, per CPU-second from two runs
  (1 and 1 + ``--steps`` steps, so start-up and validation cancel).

The machine yardstick (``bench/bench_closed_loop.py``'s fixed pure-Python loop, before and after) and the
load average are printed with the figures: divide by the yardstick to put them on another machine's scale.
"""

from __future__ import annotations

import argparse
import contextlib
import csv
import json
import math
import os
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, replace
from pathlib import Path

import torch

from model.presets import get_config, with_overrides
from model.training.session import TrainOptions, setup_session
from model.training.train import _epoch, _step, teacher_prob

LOADER_FACTOR = 4  # the loader alone is timed over this many times --steps batches (it is cheap)


def cpu_seconds() -> float:
    """CPU seconds (user + system) of this process, its reaped children and its live descendants
    (``/proc``; DataLoader workers live while their loader does)."""
    t = os.times()  # children's times in clock ticks; this process's at process_time's finer resolution
    total = time.process_time() + t.children_user + t.children_system
    try:
        pids = [p for p in os.listdir("/proc") if p.isdigit()]
    except OSError:
        return total
    parent, ticks = {}, {}
    for p in pids:
        try:
            with open(f"/proc/{p}/stat") as f:
                rest = f.read().rsplit(")", 1)[1].split()
        except (OSError, IndexError):
            continue
        parent[int(p)] = int(rest[1])
        ticks[int(p)] = int(rest[11]) + int(rest[12])  # utime, stime
    children: dict[int, list[int]] = {}
    for p, pp in parent.items():
        children.setdefault(pp, []).append(p)
    todo, live = list(children.get(os.getpid(), [])), 0
    while todo:
        p = todo.pop()
        live += ticks.get(p, 0)
        todo.extend(children.get(p, []))
    return total + live / os.sysconf("SC_CLK_TCK")


@dataclass
class Timing:
    """Samples, wall seconds and CPU seconds of one or more timed segments."""

    samples: int = 0
    wall: float = 0.0
    cpu: float = 0.0

    def add(self, samples: int, wall: float, cpu: float) -> None:
        self.samples, self.wall, self.cpu = self.samples + samples, self.wall + wall, self.cpu + cpu

    @property
    def per_s(self) -> float:
        return self.samples / self.wall if self.wall > 0 else math.nan

    @property
    def per_cpu_s(self) -> float:
        return self.samples / self.cpu if self.cpu > 0 else math.nan


@contextlib.contextmanager
def timed(t: Timing, samples: int):
    w0, c0 = time.perf_counter(), cpu_seconds()
    yield
    t.add(samples, time.perf_counter() - w0, cpu_seconds() - c0)


def bf16_support() -> str | None:
    """None when oneDNN has native bfloat16 kernels in this process, else why not."""
    ok = getattr(torch.ops.mkldnn, "_is_mkldnn_bf16_supported", None)
    if not torch.backends.mkldnn.is_available() or ok is None or not ok():
        cap = torch.backends.cpu.get_cpu_capability()
        return (f"not supported (torch's CPU kernels: {cap}"
                + ("; model pins them to AVX2 unless PARKSIM_NATIVE_ISA=1" if os.environ.get(
                    "ATEN_CPU_CAPABILITY") == "avx2" else "") + ")")
    return None


def open_run(cfg, data_dir, out: Path, workers: int, channels_last: bool = False, bf16: bool = False, **opts):
    """A training session of ``parksim train`` (``model.training.session.setup_session``, one process) with ``workers``
    loader workers, optionally channels-last and bf16 autocast."""
    cfg = with_overrides(cfg, num_workers=workers, channels_last=channels_last)  # TrainConfig.channels_last
    run = setup_session(cfg, data_dir, TrainOptions(progress=False, log=lambda *_: None, **opts), out)
    run.t_start, run.last_ckpt = time.time(), math.inf  # no checkpoints while timing
    if bf16:
        run.use_amp, run.amp_dtype = True, torch.bfloat16  # no gradient scaling: bf16 has fp32's range
    return run


def fetch(run, n: int, t: Timing | None = None) -> list[dict]:
    """``n`` batches of ``run``'s loader (timed into ``t``), continuing its sampler's order."""
    run.sampler.set_epoch(run.epoch, run.epoch_step * run.per_rank_batch)
    out = []
    with timed(t or Timing(), n * run.per_rank_batch):
        for b in run.loader:
            out.append(b)
            if len(out) == n:
                break
    return out


def time_steps(run, batches: list[dict], t: Timing) -> None:
    """Training steps (``_step``) on ``batches`` fetched beforehand."""
    with timed(t, sum(b["images"].shape[0] for b in batches)):
        for b in batches:
            _step(run, b, teacher_prob(run.step / max(run.total, 1), run.cfg))
            run.step += 1


def time_loop(run, n: int, t: Timing) -> None:
    """``n`` steps of the training loop itself (``_epoch``: loader and steps)."""
    run.stop, step0 = run.step + n, run.step
    with timed(t, 0):
        _epoch(run, False)
    t.samples += (run.step - step0) * run.per_rank_batch
    if run.epoch_step >= run.steps_per_epoch:
        run.epoch, run.epoch_step = run.epoch + 1, 0


@contextlib.contextmanager
def torch_threads(n: int):
    old = torch.get_num_threads()
    torch.set_num_threads(n)
    try:
        yield
    finally:
        torch.set_num_threads(old)


STEP_ARMS = ("channels_last", "bf16", "threads 2")


def measure(cfg, data_dir, work: Path, steps: int = 4, reps: int = 2, workers: tuple[int, ...] = (0, 1, 2),
            log=print, arms: tuple[str, ...] = STEP_ARMS, **opts) -> dict:
    """The in-process figures: ``{line: Timing}`` for the loader, step and loop lines, and
    ``{candidate: (Timing, baseline Timing)}`` of the interleaved comparisons (see the module docstring) of
    the step ``arms`` and the ``workers`` counts. ``opts``: :class:`TrainOptions` fields (``cache_dir``,
    ``opener``, ``pattern``)."""
    base_w = cfg.train.num_workers
    workers = tuple(dict.fromkeys((base_w, *workers)))
    runs = {f"loop W{w}": open_run(cfg, data_dir, work / f"w{w}", w, **opts) for w in workers}
    base = runs[f"loop W{base_w}"]
    if "channels_last" in arms:
        runs["channels_last"] = open_run(cfg, data_dir, work / "cl", base_w, channels_last=True, **opts)
    no_bf16 = bf16_support()
    if no_bf16 is None and "bf16" in arms:
        runs["bf16"] = open_run(cfg, data_dir, work / "bf16", base_w, bf16=True, **opts)
    if "threads 2" in arms:
        runs["threads 2"] = open_run(cfg, data_dir, work / "t2", base_w, **opts)
    lines = {f"loader W{w}": Timing() for w in workers}
    for w in workers:  # warm the workers, then time the loader alone
        fetch(runs[f"loop W{w}"], 1)
        fetch(runs[f"loop W{w}"], steps * LOADER_FACTOR, lines[f"loader W{w}"])
    batches = fetch(base, steps)
    for name in ("step", "channels_last", "bf16", "threads 2"):  # warm-up step (allocations, kernel choice)
        if name == "step" or name in runs:
            with torch_threads(2 if name == "threads 2" else 1):
                time_steps(base if name == "step" else runs[name], batches[:1], Timing())
    step_arms = [a for a in STEP_ARMS if a in runs]
    loop_arms = [f"loop W{w}" for w in workers if w != base_w]
    lines["step"], lines[f"loop W{base_w}"] = Timing(), Timing()
    pairs = {a: (Timing(), Timing()) for a in step_arms + loop_arms}
    for r in range(reps):
        for a in step_arms:
            for who, t in ((base, pairs[a][1]), (runs[a], pairs[a][0])):
                with torch_threads(2 if who is runs.get("threads 2") else 1):
                    time_steps(who, batches, t)
            log(f"  rep {r + 1}/{reps} {a}: x{pairs[a][0].per_cpu_s / pairs[a][1].per_cpu_s:.3f} per cpu-s")
        for a in loop_arms:
            with torch_threads(1):
                time_loop(base, steps, pairs[a][1])
                time_loop(runs[a], steps, pairs[a][0])
            log(f"  rep {r + 1}/{reps} {a}: x{pairs[a][0].per_cpu_s / pairs[a][1].per_cpu_s:.3f} per cpu-s")
    for a in step_arms:
        for k in ("samples", "wall", "cpu"):
            setattr(lines["step"], k, getattr(lines["step"], k) + getattr(pairs[a][1], k))
    for a in loop_arms:
        for k in ("samples", "wall", "cpu"):
            setattr(lines[f"loop W{base_w}"], k, getattr(lines[f"loop W{base_w}"], k) + getattr(pairs[a][1], k))
    if not loop_arms:
        with torch_threads(1):
            time_loop(base, steps, lines[f"loop W{base_w}"])
    if not step_arms:
        with torch_threads(1):
            time_steps(base, batches, lines["step"])
    return {"lines": lines, "pairs": pairs, "bf16": no_bf16, "per_rank_batch": base.per_rank_batch,
            "train_samples": len(base.train_ds)}


def _train_cli(cfg_json: Path, data_dir, out: Path, procs: int, steps: int, cache_dir) -> tuple[float, float]:
    """``parksim train --procs P --threads 1`` for ``steps`` steps: (loop samples/s from metrics.csv, CPU s)."""
    argv = [sys.executable, "-m", "parksim.cli", "train", "--data", str(data_dir), "--config", str(cfg_json),
            "--out", str(out), "--max-steps", str(steps), "--procs", str(procs), "--threads", "1", "--quiet"]
    argv += ["--cache", str(cache_dir)] if cache_dir else []
    t = os.times()
    c0 = t.children_user + t.children_system
    subprocess.run(argv, check=True, stdout=subprocess.DEVNULL)
    t = os.times()
    with open(out / "metrics.csv") as f:
        row = list(csv.DictReader(f))[-1]
    return float(row["samples_per_s"]), t.children_user + t.children_system - c0


def measure_procs(cfg, data_dir, work: Path, steps: int, reps: int, procs=(1, 2), cache_dir=None,
                  log=print) -> dict:
    """``{procs: (loop samples/s wall, samples per CPU-second)}`` of ``parksim train`` runs, interleaved."""
    cfg_json = work / "procs_config.json"
    cfg_json.write_text(replace(cfg, train=replace(cfg.train, val_samples=1)).to_json())  # validation: 1 sample
    got = {p: ([], Timing()) for p in procs}
    k = 0
    for r in range(reps):
        for p in procs:
            sps, cpu_long = _train_cli(cfg_json, data_dir, work / f"p{k}", p, 1 + steps, cache_dir)
            _, cpu_short = _train_cli(cfg_json, data_dir, work / f"p{k + 1}", p, 1, cache_dir)
            k += 2
            got[p][0].append(sps)
            got[p][1].add(steps * cfg.train.batch_size, 0.0, cpu_long - cpu_short)
            log(f"  rep {r + 1}/{reps} procs {p}: {sps:.2f} samples/s, {cpu_long - cpu_short:.1f} cpu-s")
    return {p: (sum(v[0]) / len(v[0]), v[1].per_cpu_s) for p, v in got.items()}


def generate_default(out: Path) -> Path:
    """A 4-task set (``parksim generate --tasks 4 --seed 0``) in ``out``."""
    subprocess.run([sys.executable, "-m", "parksim.cli", "generate", "--tasks", "4", "--seed", "0", "--out", str(out),
                    "--quiet"], check=True)
    return out


def report(res: dict, log=print) -> None:
    """Print the lines and the ratios of :func:`measure`'s result."""
    log(f"{'line':<16} {'samples/s':>10} {'per cpu-s':>10}")
    for name, t in res["lines"].items():
        log(f"{name:<16} {t.per_s:>10.2f} {t.per_cpu_s:>10.2f}")
    log(f"{'speed-up':<16} {'x wall':>10} {'x cpu-s':>10}   (candidate / baseline, interleaved)")
    for name, (c, b) in res["pairs"].items():
        log(f"{name:<16} {c.per_s / b.per_s:>10.3f} {c.per_cpu_s / b.per_cpu_s:>10.3f}")
    if res["bf16"]:
        log(f"{'bf16':<16} {res['bf16']}")


def main() -> None:
    from bench_closed_loop import yardstick  # bench/ is this script's folder

    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--data", help="episodes (default: generate 4 tasks into a temporary folder)")
    ap.add_argument("--cache", help="preprocessed-shard cache (default: DATA/.model_cache)")
    ap.add_argument("--config", default="cpu/closed_loop_reflect")
    ap.add_argument("--steps", type=int, default=4, help="steps per timed segment")
    ap.add_argument("--reps", type=int, default=2, help="interleaved repetitions of each comparison")
    ap.add_argument("--workers", default="0,1,2", help="DataLoader worker counts to compare")
    ap.add_argument("--arms", default=",".join(STEP_ARMS), help="the step speed-ups to compare")
    ap.add_argument("--no-procs", action="store_true", help="skip the parksim train --procs 1 / 2 runs")
    ap.add_argument("--json", help="also write the figures here")
    a = ap.parse_args()
    cfg = get_config(a.config)
    y0 = yardstick()
    load0 = os.getloadavg()[0]
    with tempfile.TemporaryDirectory(prefix="bench_train_") as tmp:
        work = Path(tmp)
        data = Path(a.data) if a.data else generate_default(work / "data")
        print(f"torch {torch.__version__}, cpu kernels {torch.backends.cpu.get_cpu_capability()}; config {a.config} "
              f"(batch {cfg.train.batch_size}, preset loader workers {cfg.train.num_workers}); data {data}; "
              f"{os.cpu_count()} cores, load average {load0:.1f}; yardstick {y0:.3f} s", flush=True)
        res = measure(cfg, data, work, a.steps, a.reps, tuple(int(w) for w in a.workers.split(",")),
                      arms=tuple(x for x in a.arms.split(",") if x), cache_dir=a.cache)
        procs = {} if a.no_procs else measure_procs(cfg, data, work, a.steps, a.reps, cache_dir=a.cache)
    y1 = yardstick()
    print(f"{res['train_samples']} train samples; batch {res['per_rank_batch']}; load average now "
          f"{os.getloadavg()[0]:.1f}; yardstick after {y1:.3f} s")
    report(res)
    for p, (sps, cps) in procs.items():
        print(f"{f'procs {p}':<16} {sps:>10.2f} {cps:>10.2f}   (parksim train --procs {p} --threads 1)")
    if a.json:
        Path(a.json).write_text(json.dumps({
            "config": a.config, "data": str(data), "yardstick_s": [y0, y1], "load": load0,
            "lines": {k: [t.per_s, t.per_cpu_s] for k, t in res["lines"].items()},
            "ratios": {k: [c.per_s / b.per_s, c.per_cpu_s / b.per_cpu_s] for k, (c, b) in res["pairs"].items()},
            "bf16": res["bf16"], "procs": {str(p): list(v) for p, v in procs.items()}}, indent=1) + "\n")


if __name__ == "__main__":
    main()
