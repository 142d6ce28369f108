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
import json
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from fingerprint_readers import (
    VERSION_KEY,
    canon,
    norm,
    npz_hashes,
    pick,
    read_checkpoint,
    read_csv,
    read_mcap,
    sha,
    strip_keys,
)

SCHEMA = "parksim.fingerprint/1"
SECTIONS = ("gen", "train", "closed", "grid")

ENV = {"OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "NUMBA_NUM_THREADS": "1",
       "PYTHONHASHSEED": "0", "TOKENIZERS_PARALLELISM": "false"}


# ----------------------------------------------------------------------------------------------
# the runner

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
# the command

def _parse_args(argv) -> tuple[argparse.Namespace, list[str]]:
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
    return args, sections


def _work_dir(args) -> tuple[Path, str | None]:
    """The work directory and, when it is a temporary one (to remove at the end), its name."""
    if args.work:
        work = Path(args.work).resolve()
        work.mkdir(parents=True, exist_ok=True)
        return work, None
    tmp = tempfile.mkdtemp(prefix="parksim_fp_")
    return Path(tmp), tmp


def _gen_section(run: Runner, work: Path, data: Path, args, fp: dict, info: dict, summary: list[str]) -> None:
    ws = str(work)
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


def _train_section(run: Runner, work: Path, data: Path, args, sections: list[str], fp: dict, info: dict,
                   summary: list[str]) -> Path | None:
    """Train (``--train-repeats`` times when ``train`` is asked for) and fingerprint the runs; returns the
    first run's checkpoint (the closed section drives it)."""
    ws = str(work)
    ck = None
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
        _train_summary(runs, reps, fp, info, summary)
    return ck


def _train_summary(runs: list[dict], reps: int, fp: dict, info: dict, summary: list[str]) -> None:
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


def _closed_section(run: Runner, ck: Path | None, ws: str, fp: dict, summary: list[str]) -> None:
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


def _grid_section(run: Runner, work: Path, args, fp: dict, summary: list[str]) -> None:
    gj = work / "grid.json"
    run("grid", "expert-grid", "--slots", *args.grid_slots.split(), "--seeds", *args.grid_seeds.split(),
        "--workers", "1", run.flag("expert-grid", "--out", "--json"), gj)
    recs = json.loads(gj.read_text())
    fp["grid"] = {"records": norm(recs, 9, str(work))}
    valid = [r for r in recs if r.get("valid")]
    ok = sum(r.get("outcome") == "success" for r in valid)
    shots = {}
    for r in valid:
        if r.get("outcome") == "success":
            shots[r.get("shots")] = shots.get(r.get("shots"), 0) + 1
    summary.append(f"grid: slots {args.grid_slots} seeds {args.grid_seeds}: {len(recs)} tasks, "
                   f"{len(valid)} valid, {ok} parked; shots {dict(sorted(shots.items()))}")


def _run_sections(run: Runner, work: Path, args, sections: list[str], fp: dict, info: dict,
                  summary: list[str]) -> None:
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
        _gen_section(run, work, data, args, fp, info, summary)
    ck = None
    if "train" in sections or "closed" in sections:
        ck = _train_section(run, work, data, args, sections, fp, info, summary)
    if "closed" in sections:
        _closed_section(run, ck, str(work), fp, summary)
    if "grid" in sections:
        _grid_section(run, work, args, fp, summary)


def _env_info() -> dict:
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
    return {"python": sys.version.split()[0], "platform": platform.platform(), "machine": platform.machine(),
            "numpy": numpy.__version__, "torch": tv, "mcap": mv, "cpu_count": os.cpu_count(),
            "thread_env": ENV}


def _write(args, fp: dict, info: dict, run: Runner, summary: list[str]) -> None:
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


def main(argv=None) -> int:
    args, sections = _parse_args(argv)
    if not args.no_nice:
        try:
            os.nice(10)
        except OSError:
            pass

    t_start = time.perf_counter()
    work, tmp = _work_dir(args)
    run = Runner(work, args.verbose)
    fp: dict = {}
    info: dict = {"sections": sections}
    summary: list[str] = []
    try:
        _run_sections(run, work, args, sections, fp, info, summary)
    finally:
        if tmp:
            shutil.rmtree(tmp, ignore_errors=True)

    info["env"] = _env_info()
    info["commands"] = run.commands
    info["wall_s"] = {**run.timings, "total": round(time.perf_counter() - t_start, 1)}
    info["parameters"] = {"gen_tasks": args.gen_tasks, "gen_seed": args.gen_seed, "train_steps": args.train_steps,
                          "grid_slots": args.grid_slots, "grid_seeds": args.grid_seeds}
    _write(args, fp, info, run, summary)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
