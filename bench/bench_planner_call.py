"""Planner-call benchmark: where a closed-loop tick's planner time goes, and the decoder's memory layout.

    python bench/bench_planner_call.py [--checkpoint sunnyparking-cpu] [--batches 1,8,16] [--repeats 5]

On one core with one torch thread, for frames of four random 400 x 300 images (the cost does not depend on
the pixels: decoding always runs all Q steps), per frame and batch size: the input building (resize to the
planner's size), the perception (``encode``: image encoder, lift-splat, BEV encoder, target fusion -- run
sample by sample, as :meth:`model.nets.yukui.YukuiPlanner.predict` does), the autoregressive decoder (30 steps,
batched row-wise) and the motion branch, and the whole ``Planner.predict_frames`` call.

Baseline in the same process: the decoder with the memory's keys and values left as strided views against the
contiguous cache :meth:`model.nets.layers.Decoder.start` keeps;
both give the same numbers bit for bit (checked here), the ratio is printed. Best of ``--repeats``
interleaved runs. The machine yardstick (a fixed pure-Python loop, before and after) puts the figures on
another machine's scale.
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np
import torch
from bench_closed_loop import yardstick  # the same pure-Python loop as the closed-loop benchmark

import model.nets.layers as layers
from model.predict import Planner, to_device


def _strided_start(self, memory, rowwise=False):  # the baseline layout: the keys / values as strided views
    return [{"mem": layer.ca.keys_values(memory, rowwise)} for layer in self.layers]


def frames_for(planner: Planner, n: int, rng: np.random.Generator) -> list:
    out = []
    for i in range(n):
        imgs = {c: rng.integers(0, 256, (300, 400, 3), dtype=np.uint8) for c in planner.cfg.data.cameras}
        out.append((imgs, np.array([6.0 - 0.5 * i, -3.0 + 0.4 * i, 1.2 - 0.2 * i]), None, (0.4 - 0.1 * i, 3)))
    return out


def best_ms(fn, repeats: int, inner: int = 2) -> float:
    fn()
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(inner):
            fn()
        best = min(best, (time.perf_counter() - t0) / inner)
    return 1000 * best


def bench_batch(planner: Planner, b: int, repeats: int) -> dict:
    """ms per frame at batch ``b``: inputs, encode, decoder, motion, the call, the call with the strided
    layout; ``same``: both layouts gave the same outputs bit for bit."""
    m = planner.model
    frames = frames_for(planner, b, np.random.default_rng(b))
    inps = [planner.inputs(*f) for f in frames]
    keys = ("images", "target", "bev_index") + (("ego",) if planner.cfg.data.ego_inputs else ())
    batch = to_device({k: np.stack([x[k] for x in inps]) for k in keys}, "cpu")
    one = lambda i: {k: v[i:i + 1] for k, v in batch.items()}  # noqa: E731
    new_start = layers.Decoder.start
    with torch.inference_mode():
        memory = torch.cat([m.encode(one(i))[0] for i in range(b)])

        def decode():
            caches = m.traj.start(memory, rowwise=True)
            tok = torch.full((b, 1, m.k), m.tok.bos, dtype=torch.long)
            hs = []
            for step in range(m.q):
                h = m.traj.step(m._embed(tok, step), caches, rowwise=True)
                tok = m._greedy(m._logits(h, rowwise=True))
                hs.append(h)
            return torch.cat(hs, 1)

        hid = decode()
        r = {"inputs": best_ms(lambda: [planner.inputs(*f) for f in frames], repeats) / b,
             "encode": best_ms(lambda: [m.encode(one(i)) for i in range(b)], repeats) / b,
             "decoder": best_ms(decode, repeats) / b,
             "motion": (best_ms(lambda: [m._motion(hid[i:i + 1], memory[i:i + 1]) for i in range(b)], repeats) / b
                        if m.has_motion else 0.0)}
        calls = {"contiguous": [], "strided": []}
        outs = {}
        try:
            for _ in range(repeats):
                for name, start in (("contiguous", new_start), ("strided", _strided_start)):
                    layers.Decoder.start = start
                    outs[name] = m.predict(batch)
                    calls[name].append(best_ms(lambda: planner.predict_frames(frames), 1, 1) / b)
        finally:
            layers.Decoder.start = new_start
    r["same"] = all(torch.equal(v, outs["strided"][k]) for k, v in outs["contiguous"].items() if v is not None)
    r["call"], r["strided"] = min(calls["contiguous"]), min(calls["strided"])
    return r


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--checkpoint", default="sunnyparking-cpu")
    ap.add_argument("--batches", default="1,8,16")
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()
    torch.set_num_threads(1)
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})
    planner = Planner.from_checkpoint(args.checkpoint, device="cpu")
    y0 = yardstick()
    print(f"torch {torch.__version__}, 1 thread, core {sorted(os.sched_getaffinity(0))}; planner {args.checkpoint}")
    print(f"{'batch':>5} {'inputs':>7} {'encode':>7} {'decoder':>8} {'motion':>7} {'call':>7} "
          f"{'call, strided kv':>17} {'x':>6} {'same bits':>9}   (ms per frame)")
    for b in [int(x) for x in args.batches.split(",")]:
        r = bench_batch(planner, b, args.repeats)
        print(f"{b:>5} {r['inputs']:7.2f} {r['encode']:7.2f} {r['decoder']:8.2f} {r['motion']:7.2f} {r['call']:7.2f} "
              f"{r['strided']:17.2f} {r['call'] / r['strided']:6.2f} {'yes' if r['same'] else 'NO':>9}")
    print(f"yardstick (pure-Python loop): {y0:.3f} s before, {yardstick():.3f} s after")


if __name__ == "__main__":
    main()
