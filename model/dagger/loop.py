"""``parksim dagger``: rounds of on-policy collection with the expert in the loop, then fine-tuning.

Round ``r`` (0-based) of a run directory ``RUN``:

1. **tasks** (:func:`round_tasks`): ``tasks_per_round`` training tasks -- a target slot of ``slots`` (default
   all 16 training slots, 0-15), any spawn
   cell, a fresh scene seed in [2^30, 2^31) -- drawn from ``(seed, r)``; a draw whose scene seed the
   dataset used (a ``_S<seed>_`` in one of its episode names), the closed-loop evaluation seed 100, or an
   invalid spawn is drawn again;
2. **collect** (:mod:`model.dagger.collect`): the current planner (the ``--checkpoint`` in round 0, then
   the previous round's fine-tuned one) drives each task, the expert acting at a tick with probability
   ``beta_r = beta0 * decay ** r`` (mixed per tick), every tick labelled with the expert's future; each
   task becomes ``RUN/round_<r>/episodes/<name>.mcap`` (atomic) and ``RUN/round_<r>/collect/<name>.json``
   (its outcome, frames, on-policy L2s; written after the episode: its presence marks a finished task);
3. **aggregate and fine-tune**: ``RUN/round_<r>/data/`` links every episode of the dataset ``DIR`` and of
   rounds 0..r (one symbolic link per file); :func:`model.training.train.train` trains it into
   ``RUN/round_<r>/train/`` for ``epochs_per_round`` epochs (or ``max_steps`` steps), starting from the
   current checkpoint's weights with its config (training seed ``+ r``); the preprocessing cache is
   ``DIR/.model_cache`` unless ``cache_dir`` says otherwise, so the dataset is preprocessed once;
4. **probe**: the fine-tuned planner on the fixed probe tasks (seed 100), closed loop; the round's row
   goes to ``RUN/round_<r>/round.json`` (its presence marks a finished round) and ``RUN/rounds.json``.

``RUN/dagger.json`` holds the run's settings (:class:`model.dagger.config.DaggerConfig`); ``--resume``
checks them and continues at the first unfinished round, task (finished episodes are kept) or training (``train``'s own resume: the same
weights as an uninterrupted run). ``--rounds`` alone may differ on resume, upwards: a finished run of 3
rounds resumed with ``--rounds 5`` runs rounds 3 and 4 -- the same run as one of 5 rounds, since round
``r`` depends on nothing but the seed, ``r`` and round ``r - 1``'s weights. Everything is a function of
the seed and the inputs: the same seed gives the same episode bytes and, on the CPU, the same weights. ``RUN/checkpoint_final.pt`` is the last
round's checkpoint.
"""

from __future__ import annotations

import json
import os
import re
import shutil
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from model.dagger.config import (  # noqa: F401 - the settings and flag parsers, importable from here too
    EVAL_SEED,
    SEED_HI,
    SEED_LO,
    TRAIN_SLOTS,
    DaggerConfig,
    lot_train_slots,
    parse_probe,
    parse_slots,
)
from parksim.errors import UserError

ROUND_COLUMNS = ("round", "beta", "episodes", "frames", "labelled", "expert_ticks", "l2_1s_m", "false_stand_rate",
                 "collect_success", "probe_success", "probe_tasks", "train_steps")


def dataset_seeds(data_dir) -> set[int]:
    """Scene seeds the dataset under ``data_dir`` used (from its episode names, ``..._S<seed>_...``)."""
    out = set()
    for p in Path(data_dir).rglob("*.mcap"):
        m = re.search(r"_S(\d+)_", p.name)
        if m:
            out.add(int(m.group(1)))
    return out


def round_tasks(seed: int, r: int, n: int, exclude: set[int], sim_preset: str = "default",
                slots: tuple = TRAIN_SLOTS, lot: str | None = None) -> list:
    """The ``n`` tasks (:class:`parksim.tasks.Task`) of round ``r`` on target ``slots``: see the module
    docstring (all 16 slots draw exactly the tasks of runs from before the option)."""
    from datagen.generation.generate import N_SPAWNS
    from parksim.config import SimConfig
    from parksim.layouts import with_lot
    from parksim.lot import build_lot
    from parksim.tasks import Task, make_scene

    rng = np.random.default_rng([int(seed), int(r), 0xDA66E])
    cfg = with_lot(SimConfig.preset(sim_preset), lot)
    built = build_lot(cfg.lot)
    tasks, seen = [], set()
    for _ in range(1000 * n):
        if len(tasks) == n:
            break
        slot = slots[int(rng.integers(len(slots)))]
        spawn, sseed = int(rng.integers(N_SPAWNS)), int(rng.integers(SEED_LO, SEED_HI))
        if sseed in exclude or sseed == EVAL_SEED or (slot, spawn, sseed) in seen:
            continue
        t = Task(slot, spawn, sseed, built.reverse_in)
        if make_scene(t, cfg, built).spawn_issue:
            continue
        seen.add((slot, spawn, sseed))
        tasks.append(t)
    if len(tasks) < n:  # pragma: no cover - 1000 draws per task never all fail
        raise RuntimeError(f"round {r}: drew only {len(tasks)} valid tasks of {n}")
    return tasks


def _write_json(path: Path, obj) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(obj, indent=1, sort_keys=True) + "\n")
    os.replace(tmp, path)


def episode_file(i: int, task) -> str:
    from datagen.dataset.schema import episode_name

    return episode_name(i, task.slot, task.spawn, task.seed, "onpolicy")


def collect_task(checkpoint: str, planner_name: str, task: tuple, i: int, r: int, beta: float, dcfg: dict,
                 episodes_dir: str, collect_dir: str) -> dict:
    """One task of a round (a picklable top-level function for the worker pool): drive, label, write the
    episode and its ``collect/<name>.json``; returns that row."""
    from model.closed_loop.runner import _planner
    from model.dagger.collect import OnPolicyInfo, collect_episode, write_on_policy_episode
    from parksim.tasks import task_scene

    cfg = DaggerConfig(**{**dcfg, "probe": tuple(tuple(p) for p in dcfg["probe"])})
    ccfg = cfg.loop_config()
    scene = task_scene(*task[:3], cfg=ccfg.sim)
    t = scene.task
    planner = _planner(checkpoint, "cpu")
    rec = collect_episode(scene, planner, ccfg, beta, [cfg.seed, r, i, 1], t.seed, cfg.moving_labels,
                          cfg.committed_labels)
    name = episode_file(i, t)
    frames = write_on_policy_episode(Path(episodes_dir) / name, scene, rec,
                                     OnPolicyInfo(name[:-5], r, beta, t.seed, planner_name, cfg.driver,
                                                  moving_labels=cfg.moving_labels,
                                                  committed_labels=cfg.committed_labels,
                                                  tracker=cfg.follower.tracker.profile))
    l2 = rec.l2_1s()
    moving, stands = rec.false_stands()
    row = {"moving": moving, "false_stands": stands, "episode": name, "slot": t.slot, "spawn": t.spawn, "seed": t.seed, "outcome": rec.outcome,
           "frames": frames, "labelled": int(sum(bool(tk.label.valid[0]) for tk in rec.ticks)),
           "expert_ticks": int(sum(tk.expert_acted for tk in rec.ticks)), "l2_1s_m": [float(x) for x in l2]}
    _write_json(Path(collect_dir) / (name[:-5] + ".json"), row)
    return row


def link_union(data_dir: Path, round_dirs: list[Path], out: Path, repeat: int = 1) -> int:
    """``out/base/...`` and ``out/round_<k>/...``: a symbolic link per episode of ``data_dir`` and of each
    round's ``episodes`` (the loader does not descend into linked directories); with ``repeat`` K > 1 each
    round's episodes are linked K times (``out/round_<k>``, ``out/round_<k>_copy1``, ...: the loader's cache
    is keyed by the file a link resolves to, so the copies share one entry, and each copy is its own items
    with its own target noise and reflection draws). Returns the link count."""
    from model.data.dataset import find_episodes

    if out.exists():
        shutil.rmtree(out)
    n = 0
    for name, src in [("base", data_dir)] + [(d.name + (f"_copy{c}" if c else ""), d / "episodes")
                                             for d in round_dirs for c in range(repeat)]:
        for p in find_episodes(src):
            dst = out / name / p.relative_to(src)
            dst.parent.mkdir(parents=True, exist_ok=True)
            os.symlink(p.resolve(), dst)
            n += 1
    return n


def finetune(checkpoint: str, union: Path, out: Path, r: int, cfg: DaggerConfig, cache_dir, progress: bool,
             log) -> dict:
    """Fine-tune ``checkpoint``'s network on ``union`` into ``out`` (resuming a stopped fine-tuning);
    returns its summary dict."""
    from model.configs import ExperimentConfig
    from model.predict import load_checkpoint
    from model.presets import with_overrides
    from model.training.train import TrainOptions, train, train_processes

    ck = load_checkpoint(checkpoint)
    ecfg = ExperimentConfig.from_dict(ck["config"])
    ecfg = with_overrides(ecfg, epochs=cfg.epochs_per_round, seed=ecfg.train.seed + r, lr=cfg.lr)
    resume = (out / "checkpoint_last.pt").exists()
    opts = dict(max_steps=cfg.max_steps, anneal_to_stop=cfg.anneal, resume=resume, cache_dir=cache_dir,
                progress=progress, init_weights=None if resume else checkpoint)
    if cfg.procs > 1:  # the ranks print their own progress lines (a log callable does not cross processes)
        summary = train_processes(cfg.procs, 1, ecfg, union, out, **opts)
    else:
        summary = train(ecfg, union, out, TrainOptions(device="cpu", log=log, **opts))
    return summary.to_dict()


def probe(checkpoint: str, cfg: DaggerConfig, ray: str | None = None) -> dict:
    """Closed-loop success of ``checkpoint`` on the probe tasks (seed 100): ``{"success", "tasks",
    "outcomes"}`` (skipped spawns count in neither)."""
    from model.closed_loop.runner import run_closed_loop
    from parksim.tasks import Task

    tasks = [Task(s, j, EVAL_SEED) for s, j in cfg.probe]
    res = run_closed_loop(checkpoint, tasks, cfg.loop_config(), workers=1, progress=False, ray=ray)
    outs = [r.get("outcome") for r in res]
    run = [o for o in outs if o is not None]
    return {"success": sum(o == "success" for o in run) / len(run) if run else None, "tasks": len(run),
            "outcomes": outs}


def _settings(checkpoint, data_dir, cfg: DaggerConfig) -> dict:
    return {"checkpoint": str(Path(checkpoint).resolve()), "data": str(Path(data_dir).resolve()),
            "dagger": cfg.to_dict()}


def _stand_rate(rows: list[dict]) -> float | None:
    """The round's on-policy false-stand rate from its episodes' counts (None without moving labels, or for
    episodes collected before the counts existed)."""
    moving = sum(x.get("moving", 0) for x in rows)
    return sum(x.get("false_stands", 0) for x in rows) / moving if moving else None


def format_table(rows: list[dict]) -> str:
    """The per-round table (one line per round)."""
    head = (f"{'round':>5} {'beta':>6} {'episodes':>8} {'frames':>7} {'l2_1s_m':>8} {'stands':>7} {'collect':>8} "
            f"{'probe':>9} {'steps':>6}")
    lines = [head, "-" * len(head)]
    for r in rows:
        l2 = "" if r["l2_1s_m"] is None else f"{r['l2_1s_m']:.3f}"
        fs = "" if r.get("false_stand_rate") is None else f"{r['false_stand_rate']:.1%}"
        pr = "" if r["probe_success"] is None else f"{r['probe_success']:.0%}/{r['probe_tasks']}"
        lines.append(f"{r['round']:>5} {r['beta']:>6.3f} {r['episodes']:>8} {r['frames']:>7} {l2:>8} {fs:>7} "
                     f"{r['collect_success']:>8.0%} {pr:>9} {r['train_steps']:>6}")
    return "\n".join(lines)


@dataclass
class DaggerResult:
    """A finished run: the ``rows`` of ``rounds.json``, the initial probe and the final checkpoint path."""

    rows: list = field(default_factory=list)
    initial_probe: dict | None = None
    final_checkpoint: str = ""


def _open_run(out: Path, settings: dict, cfg: DaggerConfig, resume: bool) -> None:
    """Check ``out`` against the run's ``settings`` (a new run, or with ``resume`` the same one, ``--rounds``
    alone may grow) and write ``out/dagger.json``; a mismatch is a one-line UserError."""
    spath = out / "dagger.json"
    if spath.exists():
        if not resume:
            raise UserError(f"{out} already holds a DAgger run; pass --resume to continue it or choose another --out")
        stored = json.loads(spath.read_text())
        if "follower" not in stored.get("dagger", {}):
            raise UserError(f"--resume: {out}/dagger.json holds no follower settings (a run of another code version: "
                            f"resume it with the version in its episodes' code_version)")
        # --rounds may grow: a finished run goes on with more rounds (round r is a function of the seed, r
        # and round r-1's weights alone, so 3 rounds then 2 more are the 5 rounds of one run)
        same = {**stored, "dagger": {**stored["dagger"], "rounds": cfg.rounds}}
        if same != settings:
            diff = sorted(k for k in set(stored["dagger"]) | set(settings["dagger"])
                          if k != "rounds" and stored["dagger"].get(k) != settings["dagger"].get(k))
            what = ", ".join(diff) or ", ".join(k for k in ("checkpoint", "data") if stored[k] != settings[k])
            raise UserError(f"--resume: {out} was started with other settings ({what}); use the same ones")
        finished = sum(1 for r in range(stored["dagger"]["rounds"]) if (out / f"round_{r}" / "round.json").exists())
        if cfg.rounds < finished:
            raise UserError(f"--resume --rounds {cfg.rounds}: {out} has {finished} finished rounds; "
                            f"pass --rounds {finished} or more")
    elif resume:
        raise UserError(f"--resume: no DAgger run in {out} (no dagger.json)")
    out.mkdir(parents=True, exist_ok=True)
    _write_json(spath, settings)


def _collect_round(current: str, name: str, tasks: list, r: int, beta: float, cfg: DaggerConfig, rdir: Path,
                   progress: bool, ray: str | None) -> list[dict]:
    """Round ``r``'s collection: every task not yet collected driven by the planner ``current`` (named
    ``name`` in the episodes) with the expert at ``beta``, in this process, on ``cfg.workers`` processes or on
    Ray; returns every task's row (``collect/<name>.json``), in task order."""
    from tqdm import tqdm

    (rdir / "episodes").mkdir(parents=True, exist_ok=True)
    (rdir / "collect").mkdir(parents=True, exist_ok=True)
    todo = {i for i, t in enumerate(tasks) if not (rdir / "collect" / (episode_file(i, t)[:-5] + ".json")).exists()}
    bar = tqdm(total=len(tasks), initial=len(tasks) - len(todo), desc=f"round {r} collect (beta {beta:.2f})",
               unit="ep", disable=not progress, dynamic_ncols=True)
    items = [(i, (current, name, (t.slot, t.spawn, t.seed), i, r, beta, cfg.to_dict(), str(rdir / "episodes"),
                  str(rdir / "collect"))) for i, t in enumerate(tasks) if i in todo]
    try:
        if ray:
            from datagen.generation.ray_backend import run_ray

            run_ray(collect_task, items, lambda i, row, bar=bar: bar.update(), ray, files=[current])
        elif cfg.workers <= 1:
            import torch

            threads = torch.get_num_threads()
            torch.set_num_threads(1)
            try:
                for _, args in items:
                    collect_task(*args)
                    bar.update()
            finally:
                torch.set_num_threads(threads)
        else:
            from datagen.generation.workers import run_local

            run_local(collect_task, items, cfg.workers, lambda i, row, bar=bar: bar.update())
    finally:
        bar.close()
    return [json.loads((rdir / "collect" / (episode_file(i, t)[:-5] + ".json")).read_text())
            for i, t in enumerate(tasks)]


def _round_row(r: int, beta: float, rows: list[dict], pr: dict, summary: dict, current: str, out: Path) -> dict:
    """Round ``r``'s line of ``rounds.json`` from its collection ``rows``, probe ``pr`` and fine-tuning
    ``summary``."""
    l2 = [v for x in rows for v in x["l2_1s_m"]]
    return {"round": r, "beta": beta, "episodes": len(rows), "frames": sum(x["frames"] for x in rows),
            "labelled": sum(x["labelled"] for x in rows), "expert_ticks": sum(x["expert_ticks"] for x in rows),
            "l2_1s_m": float(np.mean(l2)) if l2 else None,
            "false_stand_rate": _stand_rate(rows),
            "collect_success": sum(x["outcome"] == "success" for x in rows) / len(rows),
            "probe_success": pr["success"], "probe_tasks": pr["tasks"], "probe_outcomes": pr["outcomes"],
            "train_steps": summary["steps"], "checkpoint": str(Path(current).relative_to(out))}


def run_dagger(checkpoint, data_dir, out_dir, cfg: DaggerConfig, resume: bool = False, cache_dir=None,
               progress: bool = True, log: Callable[[str], object] = print, ray: str | None = None) -> DaggerResult:
    """Run (or, with ``resume``, continue) a DAgger run into ``out_dir`` (see the module docstring). With
    ``ray`` (an address) the collection rollouts and the probes run as Ray tasks (the checkpoint travels
    through the object store; ``out_dir`` must be storage every node sees); the results are the same."""
    from model.predict import load_checkpoint
    from model.pretrained import resolve_checkpoint

    ckpt, data, out = resolve_checkpoint(checkpoint), Path(data_dir), Path(out_dir)
    if not data.is_dir():
        raise UserError(f"no such data directory: {data}")
    load_checkpoint(ckpt)  # a missing or foreign file fails here, with a one-line message
    settings = _settings(ckpt, data, cfg)
    _open_run(out, settings, cfg, resume)
    cache = Path(cache_dir) if cache_dir else data / ".model_cache"
    exclude = dataset_seeds(data)

    ip = out / "probe_initial.json"
    if not ip.exists():
        _write_json(ip, probe(str(ckpt), cfg, ray))
    result = DaggerResult(initial_probe=json.loads(ip.read_text()))
    current = str(ckpt)
    for r in range(cfg.rounds):
        rdir = out / f"round_{r}"
        done = rdir / "round.json"
        nxt = rdir / "train" / "checkpoint_last.pt"
        if done.exists():
            result.rows.append(json.loads(done.read_text()))
            current = str(nxt)
            continue
        beta = cfg.beta(r)
        tasks = round_tasks(cfg.seed, r, cfg.tasks_per_round, exclude, slots=cfg.slots, lot=cfg.lot)
        rows = _collect_round(current, ckpt.name if r == 0 else f"round_{r - 1}", tasks, r, beta, cfg, rdir,
                              progress, ray)
        n_links = link_union(data, [out / f"round_{k}" for k in range(r + 1)], rdir / "data", cfg.onpolicy_repeat)
        log(f"round {r}: {len(rows)} on-policy episodes, {sum(x['frames'] for x in rows)} frames; fine-tuning on "
            f"{n_links} episodes")
        summary = finetune(current, rdir / "data", rdir / "train", r, cfg, cache, progress, log)
        current = str(nxt)
        row = _round_row(r, beta, rows, probe(current, cfg, ray), summary, current, out)
        _write_json(done, row)
        result.rows.append(row)
        _write_json(out / "rounds.json", {"settings": settings, "initial_probe": result.initial_probe,
                                          "rounds": result.rows})
    final = out / "checkpoint_final.pt"
    tmp = final.with_name(final.name + ".tmp")
    shutil.copyfile(current, tmp)
    os.replace(tmp, final)
    _write_json(out / "rounds.json", {"settings": settings, "initial_probe": result.initial_probe,
                                      "rounds": result.rows})
    result.final_checkpoint = str(final)
    return result
