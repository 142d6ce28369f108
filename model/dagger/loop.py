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

``RUN/dagger.json`` holds the run's settings; ``--resume`` checks them and continues at the first
unfinished round, task (finished episodes are kept) or training (``train``'s own resume: the same
weights as an uninterrupted run). ``--rounds`` alone may differ on resume, upwards: a finished run of 3
rounds resumed with ``--rounds 5`` runs rounds 3 and 4 -- the same run as one of 5 rounds, since round
``r`` depends on nothing but the seed, ``r`` and round ``r - 1``'s weights. Everything is a function of
the seed and the inputs: the same seed gives the same episode bytes and, on the CPU, the same weights. ``RUN/checkpoint_final.pt`` is the last
round's checkpoint.
"""

from __future__ import annotations

import json
import math
import os
import re
import shutil
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from model.closed_loop.follower_config import PRESETS, FollowerConfig
from model.closed_loop.follower_config import from_dict as follower_from_dict
from parksim.errors import UserError
from parksim.visual import check_look_name

EVAL_SEED = 100  # the closed-loop evaluation seed: never a DAgger scene seed
SEED_LO, SEED_HI = 1 << 30, 1 << 31  # DAgger scene seeds (the dataset's are 1000 * seed + r)
TRAIN_SLOTS = tuple(str(i) for i in range(16))
ROUND_COLUMNS = ("round", "beta", "episodes", "frames", "labelled", "expert_ticks", "l2_1s_m", "false_stand_rate",
                 "collect_success", "probe_success", "probe_tasks", "train_steps")


def parse_probe(text: str) -> tuple[tuple[str, int], ...]:
    """``"0,5,H3:16"`` -> ((slot, spawn), ...): SLOT or SLOT:SPAWN (spawn 0 by default)."""
    out = []
    for part in str(text).split(","):
        part = part.strip()
        m = re.fullmatch(r"(H?\d+)(?::(\d+))?", part, flags=re.IGNORECASE)
        if not m:
            raise UserError(f"--probe item {part!r}: write SLOT or SLOT:SPAWN (e.g. 0,5,H3:16)")
        out.append((m.group(1).upper(), int(m.group(2) or 0)))
    if not out:
        raise UserError("--probe needs at least one task")
    return tuple(out)


@dataclass(frozen=True)
class DaggerConfig:
    """The settings of a run (``RUN/dagger.json``). ``beta0`` in [0, 1], ``beta_decay`` in [0, 1]:
    ``beta_r = beta0 * beta_decay ** r``; ``epochs_per_round``: fine-tuning epochs over the union;
    ``max_steps``: stop each fine-tuning after this many optimiser steps (None: every epoch); ``anneal``
    (off by default): each fine-tuning's learning-rate schedule spans the steps it takes, so one stopped by
    ``max_steps`` ends annealed (off: the schedule spans every epoch and such a round stops part-way);
    ``max_time`` [s]: the time limit of a collection rollout and of a probe; ``probe``: (slot, spawn)
    tasks at seed 100; ``driver``: the expert's profile (its labels; ``ClosedLoopConfig.driver``);
    ``follower``: the :class:`~model.closed_loop.follower_config.FollowerConfig` of the collection rollouts
    and the probes (default: the ``dagger`` preset, every rule off, so the states the planner alone
    collides from are labelled; ``parksim dagger --follower default`` collects through the closed loop's
    default follower); ``workers``: collection processes (1: in this process);
    ``slots``: the training slots the collection tasks are drawn from (default all 16; e.g. row 2 only;
    with ``lot`` they must be that lot's target slots); ``lot``: the layout of every rollout and probe, a
    ``--lot`` name (None: the default lot, ``town04_opt``); ``visual``: the look the cameras draw every rollout,
    probe and on-policy episode with, a ``--visual`` name (:data:`parksim.visual.LOOKS`);
    ``lr``: the fine-tunings' peak learning rate (None: the checkpoint's training config's);
    ``onpolicy_repeat``: each on-policy episode counts this many times in a fine-tuning's union (1: once,
    as a dataset episode does; the collections are a few dozen episodes beside the dataset's hundreds, so
    K > 1 weights the states the planner's own driving reaches K times as high); ``moving_labels`` (on by
    default): a moving car's label is the expert driving on from its speed, steer and gear
    (:func:`model.closed_loop.oracle.label_motion`); off: every label from rest (its first waypoint lies
    ~1 cm ahead at any speed, which teaches standing);
    ``committed_labels`` (off by default): label with one expert episode kept while the car stays on it
    (:class:`model.dagger.collect.MixedPolicy`), not a new one from every state;
    ``procs``: fine-tuning processes -- DDP over local CPU processes of one torch thread each, as
    ``parksim train --procs`` (1: in this process; a fine-tuning on P processes averages P batches' gradients a
    step, so it is another training than the one-process one, chosen as part of the run's settings)."""

    rounds: int = 3
    tasks_per_round: int = 16
    beta0: float = 0.5
    beta_decay: float = 0.5
    epochs_per_round: int = 1
    max_steps: int | None = None
    seed: int = 0
    max_time: float = 60.0
    probe: tuple = (("0", 0), ("5", 0), ("H3", 16))
    driver: str = "steady"
    follower: FollowerConfig = PRESETS["dagger"]
    workers: int = 1
    anneal: bool = False
    slots: tuple = TRAIN_SLOTS
    procs: int = 1
    lr: float | None = None
    onpolicy_repeat: int = 1
    moving_labels: bool = True
    committed_labels: bool = False
    lot: str | None = None
    visual: str = "plain"

    def __post_init__(self) -> None:
        if (self.rounds < 1 or self.tasks_per_round < 1 or self.epochs_per_round < 1 or self.workers < 1
                or self.procs < 1):
            raise UserError("--rounds, --tasks-per-round, --epochs-per-round, --workers and --procs must be at "
                            "least 1")
        if not (0.0 <= self.beta0 <= 1.0 and 0.0 <= self.beta_decay <= 1.0):
            raise UserError(f"--beta {self.beta0:g},{self.beta_decay:g}: both must lie in [0, 1]")
        if self.max_steps is not None and self.max_steps < 1:
            raise UserError("--max-steps must be at least 1")
        if not (self.max_time > 0 and math.isfinite(self.max_time)):
            raise UserError("--max-time must be a positive number of seconds")
        if self.seed < 0:
            raise UserError(f"--seed must be non-negative, got {self.seed}")
        if isinstance(self.onpolicy_repeat, bool) or not isinstance(self.onpolicy_repeat, int) \
                or self.onpolicy_repeat < 1:
            raise UserError(f"--onpolicy-repeat must be a whole number of at least 1, got {self.onpolicy_repeat!r}")
        from model.training.cli import check_lr

        check_lr(self.lr)
        check_look_name(self.visual)
        if isinstance(self.follower, dict):  # the to_dict form (a worker's copy, dagger.json)
            object.__setattr__(self, "follower", follower_from_dict(self.follower))
        if not isinstance(self.follower, FollowerConfig):
            raise UserError(f"follower must be a FollowerConfig, got {type(self.follower).__name__}")
        object.__setattr__(self, "probe", tuple((str(s), int(j)) for s, j in self.probe))
        object.__setattr__(self, "slots", tuple(str(s) for s in self.slots))
        allowed = lot_train_slots(self.lot)
        bad = [s for s in self.slots if s not in allowed]
        if not self.slots or bad or len(set(self.slots)) != len(self.slots):
            raise UserError(f"--slots {','.join(self.slots)}: give distinct training slots 0-{len(allowed) - 1}"
                            + (f" ({', '.join(bad)} is not one)" if bad else ""))
        if self.lot is not None:
            from parksim.layouts import lot_config
            from parksim.lot import build_lot

            built = build_lot(lot_config(self.lot))
            for slot, _ in self.probe:
                built.slot_by_label(slot)  # a probe slot the lot lacks is a UserError

    def loop_config(self):
        """The :class:`model.closed_loop.runner.ClosedLoopConfig` of the collection rollouts and the probes."""
        from model.closed_loop.runner import ClosedLoopConfig

        return ClosedLoopConfig(follower=self.follower, max_time=self.max_time, driver=self.driver,
                                compare_expert=False, lot=self.lot, visual=self.visual)

    def beta(self, r: int) -> float:
        return float(self.beta0 * self.beta_decay ** r)

    def to_dict(self) -> dict:
        d = asdict(self)
        d["probe"] = [list(p) for p in self.probe]
        d["slots"] = list(self.slots)
        d["follower"] = self.follower.to_dict()
        if self.lot is None:
            del d["lot"]  # the default lot: the settings of runs without the option
        if self.visual == "plain":
            del d["visual"]  # the default look, likewise
        return d


def lot_train_slots(lot: str | None) -> tuple[str, ...]:
    """The target slots' labels of the lot named by ``lot`` (None: the default lot's, 0-15)."""
    if lot is None:
        return TRAIN_SLOTS
    from model.closed_loop.runner import slot_sets

    return slot_sets(lot)["train"]


def parse_slots(text: str) -> tuple[str, ...]:
    """``"8-15"``, ``"0,3,5-7"`` -> training slot labels ("8", ..., "15"), in order, each once."""
    out: list[str] = []
    for part in str(text).split(","):
        m = re.fullmatch(r"\s*(\d+)\s*(?:-\s*(\d+)\s*)?", part)
        if not m or int(m.group(2) or m.group(1)) < int(m.group(1)):
            raise UserError(f"--slots item {part.strip()!r}: write K or K-L with training slots 0-15 (e.g. 8-15)")
        for k in range(int(m.group(1)), int(m.group(2) or m.group(1)) + 1):
            if str(k) not in out:
                out.append(str(k))
    return tuple(out)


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
