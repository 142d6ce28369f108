"""What pinning torch's CPU kernels to AVX2 costs (``model.pin_cpu_isa``), against the CPU's own choice.

    python bench/bench_isa.py [--steps 6] [--calls 6] [--batch 8] [--repeats 3]

The kernel choice is fixed when a process starts, so each setting runs in child processes (the pinned
default, and ``PARKSIM_NATIVE_ISA=1``), interleaved, best of ``--repeats``; each child times, on one
core with one torch thread, ``--steps`` training steps of the ``cpu`` preset on a synthetic batch of 4
and ``--calls`` planner calls of the shipped planner on ``--batch`` frames, after one warm-up of each.
Prints each setting's kernels (``torch.backends.cpu.get_cpu_capability()``), the times and the ratio native /
pinned, and the machine yardstick (a fixed pure-Python loop) before and after. On a CPU without AVX-512 the
two settings are the same kernels and the ratio is ~1.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys

from bench_closed_loop import yardstick

from model import ISA_VARS

CHILD = r"""
import json, sys, time
import numpy as np, torch
torch.set_num_threads(1)
from model.presets import get_config
from model.data.synthetic import synthetic_batch
from model.nets.factory import build_model
from model.training.losses import compute_losses
from model.predict import Planner
from bench_planner_call import frames_for
steps, calls, batch = map(int, sys.argv[1:4])
cfg = get_config("cpu")
torch.manual_seed(0)
m = build_model(cfg)
b = synthetic_batch(cfg, 4, np.random.default_rng(0))
opt = torch.optim.AdamW(m.parameters(), 1e-4)
def step():
    loss, _ = compute_losses(m(b), b, cfg)
    opt.zero_grad(); loss.backward(); opt.step()
    return float(loss.detach())
step()
t = time.perf_counter()
for _ in range(steps):
    loss = step()
train_s = (time.perf_counter() - t) / steps
p = Planner.from_checkpoint("sunnyparking-cpu", device="cpu")
fr = frames_for(p, batch, np.random.default_rng(0))
p.predict_frames(fr)
t = time.perf_counter()
for _ in range(calls):
    p.predict_frames(fr)
call_ms = (time.perf_counter() - t) / calls / batch * 1e3
print(json.dumps({"isa": torch.backends.cpu.get_cpu_capability(), "train_step_s": train_s,
                  "call_ms_per_frame": call_ms, "loss": loss}))
"""


def run(native: bool, steps: int, calls: int, batch: int) -> dict:
    env = dict(os.environ)
    for k in (*ISA_VARS, "PARKSIM_NATIVE_ISA"):
        env.pop(k, None)
    if native:
        env["PARKSIM_NATIVE_ISA"] = "1"
    here = os.path.dirname(os.path.abspath(__file__))
    env["PYTHONPATH"] = os.pathsep.join([here, os.path.dirname(here), env.get("PYTHONPATH", "")])
    out = subprocess.run([sys.executable, "-c", CHILD, str(steps), str(calls), str(batch)], env=env,
                         capture_output=True, text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=6)
    ap.add_argument("--calls", type=int, default=6)
    ap.add_argument("--batch", type=int, default=8)
    ap.add_argument("--repeats", type=int, default=3)
    a = ap.parse_args()
    y0 = yardstick()
    best: dict[str, dict] = {}
    for _ in range(a.repeats):
        for name, native in (("pinned", False), ("native", True)):
            r = run(native, a.steps, a.calls, a.batch)
            b = best.setdefault(name, r)
            for k in ("train_step_s", "call_ms_per_frame"):
                b[k] = min(b[k], r[k])
    y1 = yardstick()
    print(f"yardstick {y0:.3f} s before, {y1:.3f} s after (a fixed pure-Python loop; one core)")
    print(f"| setting | kernels | train step s (cpu, batch 4) | planner call ms / frame (batch {a.batch}) | loss after the steps |")
    print("|---|---|---:|---:|---:|")
    for name in ("pinned", "native"):
        r = best[name]
        print(f"| {name} | {r['isa']} | {r['train_step_s']:.3f} | {r['call_ms_per_frame']:.2f} | {r['loss']:.6f} |")
    p, n = best["pinned"], best["native"]
    print(f"native / pinned: train step x{n['train_step_s'] / p['train_step_s']:.2f}, "
          f"planner call x{n['call_ms_per_frame'] / p['call_ms_per_frame']:.2f}")


if __name__ == "__main__":
    main()
