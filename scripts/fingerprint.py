#!/usr/bin/env python3
"""A layout-independent behaviour fingerprint of ParkSim, taken only through the `parksim` CLI.

Runs a few small, seeded jobs through the command line (never importing datagen / model) and
reads what they write with generic readers (the `mcap` library, json, csv, numpy, torch.load),
then writes one JSON with

* ``fingerprint``: everything that must not change when the code is only restructured
  (episode channel hashes, filter/selection records, trained weights, open-loop metrics,
  closed-loop outcomes, expert-grid outcomes), wall-clock timings removed, floats rounded;
* ``info``: what may legitimately change and explains a diff (code_version strings, file sizes,
  library versions, channel ids, message interleaving, wall-clock timings, repeat checks);
* ``digest``: the SHA-256 of the canonical ``fingerprint`` part.

    .venv/bin/python scripts/fingerprint.py --out before.json [--sections gen,train,closed,grid]
    .venv/bin/python scripts/fingerprint_diff.py before.json after.json

Sections: ``gen`` (generate with and without rendering), ``train`` (train tiny + evaluate;
``--train-repeats 2`` trains twice and checks the two runs agree bit for bit), ``closed``
(closed loop with the expert and with the tiny checkpoint; needs ``train``'s checkpoint, which is
trained silently when ``train`` is not requested), ``grid`` (expert-grid on a few slots).
Only needs the `parksim` CLI, so it runs unchanged before and after a restructuring.
"""

from __future__ import annotations

import argparse
import csv
import hashlib
import io
import json
import math
import os
import platform
import re
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

SCHEMA = "parksim.fingerprint/1"
SECTIONS = ("gen", "train", "closed", "grid")

# keys holding wall-clock measurements (simulated times such as time_s, duration_s, episode_sim_s
# and parking_time_s are behaviour and stay)
TIMING_KEY = re.compile(r"(_ms$|_ms_|^wall_s$|_wall_s$|wall_time|solve_time|_solve_s$|^plan_s$|elapsed|"
                        r"eval_seconds|samples_per_s|epoch_time_s|^seconds$|^timings?$)")
# keys holding code-version strings (legitimately differ between layouts)
VERSION_KEY = re.compile(r"^(code_version|foxglove_sdk|library|.*_version_string)$")

ENV = {"OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "NUMBA_NUM_THREADS": "1",
       "PYTHONHASHSEED": "0", "TOKENIZERS_PARALLELISM": "false"}


# ----------------------------------------------------------------------------------------------
# generic helpers

def sha(b: bytes) -> str:
    return hashlib.sha256(b).hexdigest()


def canon(obj) -> bytes:
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), allow_nan=False).encode()


def norm(obj, nd: int = 9, work: str | None = None, drop=TIMING_KEY):
    """Recursively: drop wall-clock keys, round floats to ``nd`` decimals, replace the work
    directory in strings by ``<work>``, tuples to lists, non-finite floats to strings."""
    if isinstance(obj, dict):
        return {str(k): norm(v, nd, work, drop) for k, v in obj.items() if not (drop and drop.search(str(k)))}
    if isinstance(obj, (list, tuple)):
        return [norm(v, nd, work, drop) for v in obj]
    if isinstance(obj, bool) or obj is None or isinstance(obj, int):
        return obj
    if isinstance(obj, float):
        if not math.isfinite(obj):
            return repr(obj)
        r = round(obj, nd)
        return 0.0 if r == 0 else r  # no -0.0
    if isinstance(obj, str):
        return obj.replace(work, "<work>") if work else obj
    if hasattr(obj, "item"):  # numpy / torch scalars
        return norm(obj.item(), nd, work, drop)
    return repr(obj)


def pick(obj, rx):
    """Every (dotted path, value) of ``obj`` whose key matches ``rx``."""
    out = {}

    def walk(o, p):
        if isinstance(o, dict):
            for k, v in o.items():
                q = f"{p}.{k}" if p else str(k)
                if rx.search(str(k)):
                    out[q] = v if isinstance(v, (int, float, str, bool)) or v is None else repr(v)[:200]
                else:
                    walk(v, q)
        elif isinstance(o, list):
            for i, v in enumerate(o):
                walk(v, f"{p}[{i}]")

    walk(obj, "")
    return out


def strip_keys(obj, rx):
    if isinstance(obj, dict):
        return {k: strip_keys(v, rx) for k, v in obj.items() if not rx.search(str(k))}
    if isinstance(obj, list):
        return [strip_keys(v, rx) for v in obj]
    return obj


def _fmt(x) -> str:
    return f"{x:.3f}" if isinstance(x, (int, float)) else str(x)


def parse_json_stdout(text: str):
    i = text.find("{")
    if i < 0:
        raise ValueError("no JSON object on stdout:\n" + text[-2000:])
    return json.JSONDecoder().raw_decode(text[i:])[0]


class Runner:
    def __init__(self, work: Path, verbose: bool):
        self.work, self.verbose = work, verbose
        self.timings: dict[str, float] = {}
        self.commands: list[str] = []
        self.env = {**os.environ, **ENV}

    def __call__(self, label: str, *args: str, timeout: float = 900) -> str:
        cmd = [sys.executable, "-c", "import sys; from parksim.cli import main; sys.exit(main())", *map(str, args)]
        shown = "parksim " + " ".join(str(a).replace(str(self.work), "<work>") for a in args)
        self.commands.append(shown)
        if self.verbose:
            print(f"  $ {shown}", flush=True)
        t0 = time.perf_counter()
        r = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, env=self.env)
        dt = time.perf_counter() - t0
        self.timings[label] = round(self.timings.get(label, 0.0) + dt, 2)
        if r.returncode != 0:
            raise SystemExit(f"fingerprint: `{shown}` exited {r.returncode}\n--- stdout\n{r.stdout[-3000:]}\n"
                             f"--- stderr\n{r.stderr[-3000:]}")
        return r.stdout

    def flag(self, command: str, new: str, old: str) -> str:
        """``new`` when ``parksim COMMAND --help`` lists it, else ``old``: the same fingerprint runs on code
        from before and after a flag was renamed (e.g. ``--workers`` -> ``--loader-workers`` in train)."""
        cmd = [sys.executable, "-c", "import sys; from parksim.cli import main; sys.exit(main())", command, "--help"]
        r = subprocess.run(cmd, capture_output=True, text=True, timeout=120, env=self.env)
        return new if new in r.stdout.split() or f"{new}," in r.stdout or f"[{new}" in r.stdout else old


# ----------------------------------------------------------------------------------------------
# readers

def read_mcap(path: Path) -> tuple[dict, dict]:
    """(behaviour part, info part) of one MCAP file."""
    from mcap.reader import make_reader

    chans: dict[int, dict] = {}
    order = hashlib.sha256()
    with open(path, "rb") as fh:
        r = make_reader(fh)
        header = r.get_header()
        hashers: dict[int, list] = {}
        for schema, ch, msg in r.iter_messages(log_time_order=False):
            if ch.id not in hashers:
                hashers[ch.id] = [hashlib.sha256(), hashlib.sha256(), 0, 0, ch, schema]
            h = hashers[ch.id]
            h[0].update(msg.data)
            h[1].update(f"{msg.log_time},{msg.publish_time},{msg.sequence};".encode())
            h[2] += 1
            h[3] += len(msg.data)
            order.update(ch.topic.encode() + b"\n")
        summary = r.get_summary()
        for h in hashers.values():
            ch, schema = h[4], h[5]
            chans[ch.topic] = {"records": h[2], "bytes": h[3], "data_sha256": h[0].hexdigest(),
                               "times_sha256": h[1].hexdigest(), "message_encoding": ch.message_encoding,
                               "schema": schema.name if schema else None,
                               "schema_encoding": schema.encoding if schema else None,
                               "schema_sha256": sha(schema.data) if schema else None,
                               "channel_metadata": dict(ch.metadata)}
        # channels without messages
        if summary is not None:
            for ch in summary.channels.values():
                if ch.topic not in chans:
                    sc = summary.schemas.get(ch.schema_id)
                    chans[ch.topic] = {"records": 0, "bytes": 0, "data_sha256": sha(b""), "times_sha256": sha(b""),
                                       "message_encoding": ch.message_encoding, "schema": sc.name if sc else None,
                                       "schema_encoding": sc.encoding if sc else None,
                                       "schema_sha256": sha(sc.data) if sc else None,
                                       "channel_metadata": dict(ch.metadata)}
        metas, meta_info = {}, {}
        for m in r.iter_metadata():
            vals, raw = {}, {}
            for k, v in m.metadata.items():
                if VERSION_KEY.search(k):
                    raw[k] = v
                    continue
                try:
                    pv = json.loads(v)
                    if isinstance(pv, (dict, list)):
                        vals[k] = norm(strip_keys(pv, VERSION_KEY), 12)
                        vv = pick(pv, VERSION_KEY)
                        if vv:
                            raw[k] = vv
                        continue
                except (ValueError, TypeError):
                    pass
                vals[k] = v
            metas[m.name] = vals
            meta_info[m.name] = {"raw_sha256": sha(canon(dict(m.metadata))), **raw}
        atts, att_info = {}, {}
        for a in r.iter_attachments():
            entry = {"media_type": a.media_type, "bytes": len(a.data), "log_time": a.log_time,
                     "create_time": a.create_time}
            try:
                pv = json.loads(a.data)
                entry["json_sha256_without_versions"] = sha(canon(norm(strip_keys(pv, VERSION_KEY), 12)))
                vv = pick(pv, VERSION_KEY)
            except (ValueError, UnicodeDecodeError):
                vv = {}
            atts[a.name] = entry
            att_info[a.name] = {"raw_sha256": sha(a.data), **({"versions": vv} if vv else {})}
        stats = summary.statistics if summary is not None else None
    beh = {"profile": header.profile, "channels": dict(sorted(chans.items())), "metadata": metas,
           "attachments": atts, "message_count": sum(c["records"] for c in chans.values())}
    info = {"file_sha256": sha(path.read_bytes()), "file_bytes": path.stat().st_size, "library": header.library,
            "metadata": meta_info, "attachments": att_info, "interleaving_sha256": order.hexdigest(),
            "channel_ids": {c.topic: cid for cid, c in (summary.channels.items() if summary else [])},
            "chunk_count": stats.chunk_count if stats else None}
    return beh, info


def npz_hashes(path: Path) -> dict:
    import numpy as np

    with np.load(path, allow_pickle=False) as d:
        return {k: f"{d[k].dtype.str}{list(d[k].shape)}:{sha(np.ascontiguousarray(d[k]).tobytes())}"
                for k in sorted(d.files)}


def read_csv(path: Path, nd: int, work: str) -> list[dict]:
    rows = list(csv.DictReader(io.StringIO(path.read_text())))
    out = []
    for r in rows:
        o = {}
        for k, v in r.items():
            if TIMING_KEY.search(k):
                continue
            try:
                f = float(v)
                o[k] = norm(f, nd) if (("." in v) or ("e" in v.lower())) else int(v)
            except (ValueError, TypeError):
                o[k] = v.replace(work, "<work>") if isinstance(v, str) else v
        out.append(o)
    return out


def tensor_sha(t) -> str:
    import torch

    t = t.detach().cpu().contiguous()
    b = t.reshape(-1).view(torch.uint8).numpy().tobytes() if t.numel() else b""
    return f"{str(t.dtype).replace('torch.', '')}{list(t.shape)}:{sha(b)}"


def read_checkpoint(path: Path, work: str) -> dict:
    import torch

    try:
        ck = torch.load(path, map_location="cpu", weights_only=True)
    except Exception:  # noqa: BLE001 - older formats may need the full unpickler
        ck = torch.load(path, map_location="cpu", weights_only=False)

    def is_sd(d):
        return isinstance(d, dict) and d and all(isinstance(v, torch.Tensor) for v in d.values())

    sd_key = next((k for k in ("model", "state_dict", "model_state_dict") if k in ck and is_sd(ck[k])), None)
    if sd_key is None:
        sd_key = next((k for k, v in ck.items() if is_sd(v)), None)
    out: dict = {}
    if sd_key is not None:
        sd = ck[sd_key]
        h = hashlib.sha256()
        per = {}
        for k in sorted(sd):
            ts = tensor_sha(sd[k])
            per[k] = ts
            h.update(k.encode() + b"\0" + ts.encode() + b"\n")
        out["state_dict_sha256"] = h.hexdigest()
        out["state_dict_tensors"] = len(sd)
        out["state_dict_params"] = int(sum(v.numel() for v in sd.values()))
        out["tensors"] = per
    # every other tensor (optimizer moments, calibration, ...) by its path; scalars normalised
    others, scal = {}, {}

    def walk(o, p):
        if isinstance(o, torch.Tensor):
            others[p] = tensor_sha(o)
        elif isinstance(o, dict):
            for k, v in o.items():
                walk(v, f"{p}.{k}" if p else str(k))
        elif isinstance(o, (list, tuple)) and any(isinstance(x, (torch.Tensor, dict, list, tuple)) for x in o):
            for i, v in enumerate(o):
                walk(v, f"{p}[{i}]")
        else:
            scal[p] = o

    walk({k: v for k, v in ck.items() if k != sd_key}, "")
    out["other_tensors"] = dict(sorted(others.items()))
    out["other_values"] = norm(dict(sorted(scal.items())), 9, work)
    return out


# ----------------------------------------------------------------------------------------------
# sections

def generate(run: Runner, out: Path, render: bool, args) -> None:
    if (out / "manifest.csv").exists():
        return
    a = ["generate", "--tasks", args.gen_tasks, "--seed", args.gen_seed, "--out", out, "--workers", "1", "--quiet"]
    run("generate" + ("" if render else "_no_render"), *(a + ([] if render else ["--no-render"])))


def gen_fingerprint(d: Path, work: str) -> tuple[dict, dict]:
    beh: dict = {}
    info: dict = {}
    if (d / "run.json").exists():
        rj = json.loads((d / "run.json").read_text())
        beh["run.json"] = norm(strip_keys(rj, VERSION_KEY), 9, work)
        info["run.json"] = pick(rj, VERSION_KEY)
    for name in ("selection.json", "stats/filtering_table.json"):
        if (d / name).exists():
            beh[name] = norm(json.loads((d / name).read_text()), 9, work)
    if (d / "manifest.csv").exists():
        rows = read_csv(d / "manifest.csv", 9, work)
        info["manifest_bytes"] = {r.get("file", str(i)): r.pop("bytes", None) for i, r in enumerate(rows)}
        beh["manifest.csv"] = rows
    if (d / "raw.jsonl").exists():
        raw = [json.loads(line) for line in (d / "raw.jsonl").read_text().splitlines() if line.strip()]
        # in task-index order: the file is in completion order, which depends on the worker count
        info["raw_jsonl_order"] = [r.get("index") for r in raw]
        beh["raw.jsonl"] = sorted((norm(r, 9, work) for r in raw), key=lambda r: (str(type(r.get("index"))),
                                                                                  r.get("index") or 0))
        ps = [r.get("plan_s") for r in raw if isinstance(r.get("plan_s"), (int, float))]
        if ps:
            info["raw_plan_wall_s_max"] = round(max(ps), 3)
            info["raw_plan_wall_s_argmax"] = int(max(range(len(ps)), key=ps.__getitem__))
    sims = sorted((d / "sim").glob("*.npz")) if (d / "sim").is_dir() else []
    if sims:
        beh["sim_npz"] = {p.name: npz_hashes(p) for p in sims}
    eps = {}
    info["episodes"] = {}
    for p in sorted((d / "episodes").glob("*.mcap")):
        b, i = read_mcap(p)
        eps[p.name] = b
        info["episodes"][p.name] = i
    beh["episodes"] = eps
    beh["episode_files"] = sorted(eps)
    other = sorted(str(p.relative_to(d)) for p in d.rglob("*") if p.is_file() and ".model_cache" not in p.parts)
    info["files"] = other
    return beh, info


def train_once(run: Runner, data: Path, rundir: Path, args, label: str, cache: Path) -> Path:
    if rundir.exists():
        shutil.rmtree(rundir)
    run(label, "train", "--data", data, "--config", "tiny", "--out", rundir, "--max-steps", args.train_steps,
        run.flag("train", "--loader-workers", "--workers"), "0", "--procs", "1", "--threads", "1", "--cache", cache,
        run.flag("train", "--quiet", "--no-progress"))
    ck = rundir / "checkpoint_last.pt"
    if not ck.is_file():
        raise SystemExit(f"fingerprint: training wrote no {ck}")
    return ck


def train_fingerprint(run: Runner, data: Path, rundir: Path, ck: Path, work: str, label: str, cache: Path) -> dict:
    fp: dict = {"checkpoint": read_checkpoint(ck, work)}
    for name in ("summary.json", "config.json"):
        if (rundir / name).exists():
            fp[name] = norm(json.loads((rundir / name).read_text()), 9, work)
    if (rundir / "metrics.csv").exists():
        fp["metrics.csv"] = read_csv(rundir / "metrics.csv", 6, work)
    npz = rundir.parent / f"{rundir.name}_preds.npz"
    js = run(label, "evaluate", "--checkpoint", ck, "--data", data, "--split", "train", "--json",
             "--dump-predictions", npz, "--threads", "1", "--cache", cache, run.flag("evaluate", "--quiet", "--no-progress"))
    fp["evaluate"] = norm(parse_json_stdout(js), 6, work)
    if npz.exists():
        fp["predictions_npz"] = npz_hashes(npz)
    return fp


def closed_fingerprint(js: dict, work: str) -> dict:
    return norm(js, 9, work)


def diff_paths(a, b, p="") -> list[str]:
    if isinstance(a, dict) and isinstance(b, dict):
        out = []
        for k in sorted(set(a) | set(b)):
            q = f"{p}.{k}" if p else k
            if k not in a or k not in b:
                out.append(q)
            else:
                out += diff_paths(a[k], b[k], q)
        return out
    if isinstance(a, list) and isinstance(b, list) and len(a) == len(b):
        return [x for i, (u, v) in enumerate(zip(a, b)) for x in diff_paths(u, v, f"{p}[{i}]")]
    return [] if a == b else [p]


# ----------------------------------------------------------------------------------------------

def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", required=True, help="fingerprint JSON to write")
    ap.add_argument("--sections", default=",".join(SECTIONS), help=f"comma list of {', '.join(SECTIONS)}")
    ap.add_argument("--work", help="keep the intermediate outputs here (default: a temporary directory, removed)")
    ap.add_argument("--train-repeats", type=int, default=1,
                    help="train + evaluate this many times; >1 checks training is bitwise reproducible")
    ap.add_argument("--gen-tasks", type=int, default=2)
    ap.add_argument("--gen-seed", type=int, default=3)
    ap.add_argument("--train-steps", type=int, default=3)
    ap.add_argument("--grid-slots", default="0 9", help="expert-grid slots (space separated, 0-15)")
    ap.add_argument("--grid-seeds", default="0")
    ap.add_argument("--no-nice", action="store_true", help="do not lower the priority (default: nice 10)")
    ap.add_argument("-v", "--verbose", action="store_true", help="print each command")
    args = ap.parse_args(argv)

    sections = [s.strip() for s in args.sections.split(",") if s.strip()]
    bad = [s for s in sections if s not in SECTIONS]
    if bad:
        ap.error(f"unknown section(s) {bad}; choose from {SECTIONS}")
    if not args.no_nice:
        try:
            os.nice(10)
        except OSError:
            pass

    t_start = time.perf_counter()
    tmp = None
    if args.work:
        work = Path(args.work).resolve()
        work.mkdir(parents=True, exist_ok=True)
    else:
        tmp = tempfile.mkdtemp(prefix="parksim_fp_")
        work = Path(tmp)
    ws = str(work)
    run = Runner(work, args.verbose)
    fp: dict = {}
    info: dict = {"sections": sections}
    summary: list[str] = []
    try:
        # warm the numba caches (parksim plan calls the planner's warm-up) so that JIT compilation
        # never eats into a wall-clock-limited plan of the first generated or driven task
        if any(s in sections for s in ("gen", "train", "closed", "grid")):
            run("warmup", "task", "--slot", "0", "--spawn", "16", "--seed", "0", "--export", work / "warm.json")
            run("warmup", "plan", "--scenario", work / "warm.json", "--json")

        data = work / "data"
        need_data = any(s in sections for s in ("gen", "train", "closed"))
        if need_data:
            generate(run, data, True, args)
        if "gen" in sections:
            beh, inf = gen_fingerprint(data, ws)
            data_nr = work / "data_no_render"
            generate(run, data_nr, False, args)
            beh_nr, inf_nr = gen_fingerprint(data_nr, ws)
            fp["gen"] = {"render": beh, "no_render": beh_nr}
            info["gen"] = {"render": inf, "no_render": inf_nr}
            for tag, b in (("render", beh), ("no-render", beh_nr)):
                outs = [f"{r.get('task')}:{r.get('driver')}:{r.get('shots')}sh" for r in b.get("manifest.csv", [])]
                raw = b.get("raw.jsonl", [])
                nsucc = sum(r.get("outcome") == "success" for r in raw)
                summary.append(f"gen/{tag}: {len(b['episodes'])} episodes {outs}; raw tasks {len(raw)} "
                               f"({nsucc} success); {sum(e['message_count'] for e in b['episodes'].values())} msgs")
            pm = inf.get("raw_plan_wall_s_max")
            if pm is not None and pm > 2.0:
                summary.append(f"gen: WARNING a raw task's plans took {pm} s wall (raw index "
                               f"{inf.get('raw_plan_wall_s_argmax')}); near the planner's wall-clock limits, "
                               "outcomes may depend on machine load")

        ck = None
        if "train" in sections or "closed" in sections:
            reps = max(1, args.train_repeats) if "train" in sections else 1
            runs = []
            for k in range(reps):
                rd = work / f"run{k}"
                cache = work / f"cache{k}"
                ck_k = train_once(run, data, rd, args, "train", cache)
                if "train" in sections:
                    runs.append(train_fingerprint(run, data, rd, ck_k, ws, "evaluate", cache))
                if k == 0:
                    ck = ck_k
            if runs:
                # run directories differ by name only; normalise them before comparing
                runs = [json.loads(json.dumps(r).replace(f"<work>/run{k}", "<work>/run").replace(
                    f"<work>/cache{k}", "<work>/cache")) for k, r in enumerate(runs)]
                fp["train"] = runs[0]
                ev = runs[0]["evaluate"]
                summary.append(f"train: state_dict {runs[0]['checkpoint'].get('state_dict_sha256', '?')[:16]}; "
                               f"eval l2_m {ev.get('l2_m')} motion_acc {ev.get('motion_accuracy')} "
                               f"samples {ev.get('samples')}")
                if reps > 1:
                    diffs = sorted({p for r in runs[1:] for p in diff_paths(runs[0], r)})
                    info["train_repeats"] = reps
                    info["train_repeat_identical"] = not diffs
                    info["train_repeat_diffs"] = diffs[:200]
                    summary.append(f"train: {reps} repeats " + ("IDENTICAL (bitwise weights, metrics, predictions)"
                                                               if not diffs else f"DIFFER in {len(diffs)} keys, "
                                                               f"e.g. {diffs[:5]}"))

        if "closed" in sections:
            fp["closed"] = {}
            for name, ckpt, slots in (("expert", "expert", "0,H3"), ("tiny", ck, "0")):
                js = run("closed_" + name, "closed-loop", "--checkpoint", ckpt, "--slots", slots, "--spawns", "0,16",
                         "--seeds", "100", "--workers", "1", "--json", run.flag("closed-loop", "--quiet", "--no-progress"))
                res = parse_json_stdout(js)
                fp["closed"][name] = closed_fingerprint(res, ws)
                tasks = res.get("tasks", [])
                summary.append(f"closed/{name}: " + ", ".join(
                    f"{t.get('slot')}/{t.get('spawn')}:{t.get('outcome')}"
                    f"(pos {_fmt(t.get('pos_err_m'))} m, shifts {t.get('gear_shifts')})" for t in tasks))

        if "grid" in sections:
            gj = work / "grid.json"
            run("grid", "expert-grid", "--slots", *args.grid_slots.split(), "--seeds", *args.grid_seeds.split(),
                "--workers", "1", run.flag("expert-grid", "--out", "--json"), gj)
            recs = json.loads(gj.read_text())
            fp["grid"] = {"records": norm(recs, 9, ws)}
            valid = [r for r in recs if r.get("valid")]
            ok = sum(r.get("outcome") == "success" for r in valid)
            shots = {}
            for r in valid:
                if r.get("outcome") == "success":
                    shots[r.get("shots")] = shots.get(r.get("shots"), 0) + 1
            summary.append(f"grid: slots {args.grid_slots} seeds {args.grid_seeds}: {len(recs)} tasks, "
                           f"{len(valid)} valid, {ok} parked; shots {dict(sorted(shots.items()))}")
    finally:
        if tmp:
            shutil.rmtree(tmp, ignore_errors=True)

    import numpy
    try:
        import torch
        tv = torch.__version__
    except ImportError:
        tv = None
    try:
        import mcap
        mv = getattr(mcap, "__version__", None)
    except ImportError:
        mv = None
    info["env"] = {"python": sys.version.split()[0], "platform": platform.platform(), "machine": platform.machine(),
                   "numpy": numpy.__version__, "torch": tv, "mcap": mv, "cpu_count": os.cpu_count(),
                   "thread_env": ENV}
    info["commands"] = run.commands
    info["wall_s"] = {**run.timings, "total": round(time.perf_counter() - t_start, 1)}
    info["parameters"] = {"gen_tasks": args.gen_tasks, "gen_seed": args.gen_seed, "train_steps": args.train_steps,
                          "grid_slots": args.grid_slots, "grid_seeds": args.grid_seeds}
    digest = sha(canon(fp))
    per = {k: sha(canon(v))[:16] for k, v in fp.items()}
    doc = {"schema": SCHEMA, "digest": digest, "section_digests": per, "fingerprint": fp, "info": info}
    outp = Path(args.out)
    outp.parent.mkdir(parents=True, exist_ok=True)
    outp.write_text(json.dumps(doc, indent=1, sort_keys=True, allow_nan=False) + "\n")

    print("\n".join(summary))
    print("section digests: " + ", ".join(f"{k} {v}" for k, v in per.items()))
    print(f"fingerprint digest {digest[:16]} -> {outp}  ({info['wall_s']['total']} s; "
          + ", ".join(f"{k} {v}" for k, v in run.timings.items()) + ")")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
