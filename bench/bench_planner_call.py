"""Planner-call benchmark: where a closed-loop tick's planner time goes, and the decoder's memory layout.

    python bench/bench_planner_call.py [--checkpoint sunnyparking-cpu] [--batches 1,8,16] [--repeats 5]

On one core with one torch thread, for frames of four random 400 x 300 images (the cost does not depend on
the pixels: decoding always runs all Q steps), per frame and batch size: the input building (resize to the
planner's size), the perception (``encode``: image encoder, lift-splat, BEV encoder, target fusion -- run
sample by sample, as :meth:`model.nets.yukui.YukuiPlanner.predict` does), the autoregressive decoder (30 steps,
batched row-wise) and the motion branch, and the whole ``Planner.predict_frames`` call.

Baseline in the same process: the decoder with the memory's keys and values left as strided views against the
contiguous cache :meth:`model.nets.layers.Decoder.start` keeps;
both give the same numbers bit for bit (checked here), the ratio is printed.

The runtimes (with ``onnxruntime`` installed; ``--no-onnx`` skips them): the same frames' ``predict_frames``
call through torch and through ONNX Runtime (``--device onnx``, :mod:`model.onnx_runtime`; exported first,
or read from the cache), interleaved, per frame: torch, ONNX Runtime, their ratio, ONNX Runtime's perception
and decoding apart, and how far its plans lie from torch's (the largest waypoint and motion-probability
differences; ``TOLERANCE`` bounds them).

Best of ``--repeats`` interleaved runs. The machine yardstick (a fixed pure-Python loop, before and after)
puts the figures on another machine's scale.
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np
import torch
from bench_closed_loop import yardstick  # the same pure-Python loop as the closed-loop benchmark

import model.nets.layers as layers
from model.onnx_runtime import padded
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


def bench_runtimes(torch_planner: Planner, onnx_planner: Planner, b: int, repeats: int) -> dict:
    """ms per frame of the ``predict_frames`` call at batch ``b`` through torch and ONNX Runtime (after a
    first call each: the export or the cache read, and the batch probe), ONNX Runtime's perception and
    decoding apart; the largest differences of their plans: ``d_xy`` [m], ``d_prob``."""
    frames = frames_for(torch_planner, b, np.random.default_rng(100 + b))
    want, got = torch_planner.predict_frames(frames), onnx_planner.predict_frames(frames)
    rt = onnx_planner.onnx
    keys = ("images", "target", "bev_index") + (("ego",) if torch_planner.cfg.data.ego_inputs else ())
    inps = [torch_planner.inputs(*f) for f in frames]
    batch = {k: np.stack([x[k] for x in inps]) for k in keys}
    enc = rt.encoder(batch["bev_index"][0])
    feeds = [{i.name: batch[i.name][j:j + 1].astype(np.uint8 if i.name == "images" else np.float32)
              for i in enc.get_inputs()} for j in range(b)]
    memory = np.concatenate([enc.run(None, f)[0] for f in feeds])
    n = padded(b)
    dec = rt.decoder(b)
    dfeed = {"memory": np.concatenate([memory, np.zeros((n - b,) + memory.shape[1:], np.float32)]),
             "target": np.concatenate([batch["target"].astype(np.float32), np.zeros((n - b, 3), np.float32)])}
    dfeed = {i.name: dfeed[i.name] for i in dec.get_inputs()}
    calls = {"torch": [], "onnx": []}
    for _ in range(repeats):
        for name, p in (("torch", torch_planner), ("onnx", onnx_planner)):
            calls[name].append(best_ms(lambda p=p: p.predict_frames(frames), 1, 1) / b)
    probs = [(a.motion_prob, c.motion_prob) for a, c in zip(want, got) if a.motion_prob is not None]
    return {"torch": min(calls["torch"]), "onnx": min(calls["onnx"]),
            "encode": best_ms(lambda: [enc.run(None, f) for f in feeds], repeats) / b,
            "decode": best_ms(lambda: dec.run(None, dfeed), repeats) / b,
            "d_xy": max(float(np.nanmax(np.abs(a.waypoints[:, :2] - c.waypoints[:, :2]))) for a, c in zip(want, got)),
            "d_prob": max((float(np.abs(x - y).max()) for x, y in probs), default=0.0)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--checkpoint", default="sunnyparking-cpu")
    ap.add_argument("--batches", default="1,8,16")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--no-onnx", action="store_true", help="skip the torch / ONNX Runtime comparison")
    ap.add_argument("--no-layout", action="store_true", help="skip the per-stage table (the decoder layouts)")
    args = ap.parse_args()
    torch.set_num_threads(1)
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})
    planner = Planner.from_checkpoint(args.checkpoint, device="cpu")
    y0 = yardstick()
    print(f"torch {torch.__version__}, 1 thread, core {sorted(os.sched_getaffinity(0))}; planner {args.checkpoint}")
    batches = [int(x) for x in args.batches.split(",")]
    if not args.no_layout:
        print(f"{'batch':>5} {'inputs':>7} {'encode':>7} {'decoder':>8} {'motion':>7} {'call':>7} "
              f"{'call, strided kv':>17} {'x':>6} {'same bits':>9}   (ms per frame)")
        for b in batches:
            r = bench_batch(planner, b, args.repeats)
            print(f"{b:>5} {r['inputs']:7.2f} {r['encode']:7.2f} {r['decoder']:8.2f} {r['motion']:7.2f} "
                  f"{r['call']:7.2f} {r['strided']:17.2f} {r['call'] / r['strided']:6.2f} "
                  f"{'yes' if r['same'] else 'NO':>9}")
    if not args.no_onnx:
        onnx = Planner.from_checkpoint(args.checkpoint, device="onnx")
        print(f"\nthe planner call: {planner.runtime} vs {onnx.runtime} (ms per frame; ONNX Runtime's "
              "perception and decoding apart; the largest plan differences)")
        print(f"{'batch':>5} {'torch':>7} {'onnx':>7} {'onnx/torch':>10} {'encode':>7} {'decode':>7} "
              f"{'d_xy [m]':>9} {'d_prob':>9}")
        for b in batches:
            r = bench_runtimes(planner, onnx, b, args.repeats)
            print(f"{b:>5} {r['torch']:7.2f} {r['onnx']:7.2f} {r['onnx'] / r['torch']:10.2f} {r['encode']:7.2f} "
                  f"{r['decode']:7.2f} {r['d_xy']:9.2g} {r['d_prob']:9.2g}")
    print(f"yardstick (pure-Python loop): {y0:.3f} s before, {yardstick():.3f} s after")


if __name__ == "__main__":
    main()
