"""``parksim generate``: the paper's dataset, resumable and deterministic.

Two phases (both run on the local process pool, :mod:`datagen.generation.workers`, or on Ray,
:mod:`datagen.generation.ray_backend`):

1. **Simulate** raw tasks without rendering, in batches of ``batch_size`` raw indices. Raw index
   ``i`` is a task of round ``r = i // 528`` (16 target slots x 33 spawn cells): position
   ``i % 528`` of a permutation of the 528 (slot, spawn) pairs drawn from ``(seed, r)``, scene
   seed ``1000 * seed + r``, driver profile ``(position + r) mod n_drivers`` (balanced) and
   driver seed ``2**20 * seed + i``. Rows go to ``raw.jsonl``. With ``lots`` (``--lot`` /
   ``--lots``, L layouts in the order given), raw index ``i`` belongs to lot ``j = i mod L`` and is
   task ``k = i // L`` of that lot, drawn as above with the lot's own target count in place of 16
   (rounds of ``n_targets x 33``, permutations from ``(seed, r, 7, j)`` when L > 1) and driver
   ``(position + r + j) mod n_drivers``: the lots take turns, so any prefix of the pool holds
   every lot about equally often, and the draw depends on the seed and the list alone. The pool is the smallest prefix
   of whole batches whose filtering (:mod:`datagen.dataset.filtering`) meets the quota: prefixes are
   tested in order as their batches finish, no new task starts once one is complete, and rows
   computed beyond it are ignored, so the result never depends on timing or worker count.
2. **Record**: each chosen episode is rendered and written to ``episodes/<name>.mcap``
   (atomically: temporary name, fsync, rename) from the frames phase 1 kept in ``sim/<index>.npz``
   (the physics samples at the recorded frames and their labels). Where those are missing, or
   with ``resimulate``, the task is driven again instead (deterministic: its statistics must
   equal the phase-1 row or the run stops). The cameras draw every scene under the look ``visual``
   (``--visual``, :mod:`parksim.visual`: ``varied`` draws one per scene from its seed and target slot);
   the look changes only the images, so phase 1 is the same under every look.

Resuming: ``run.json`` pins the options and code version; rows already in ``raw.jsonl`` (a
trailing partial line is dropped) and finished ``.mcap`` files (checked with the reader) are
kept, ``*.mcap.tmp`` leftovers are deleted, and the rest is completed.

Outputs in ``--out DIR``: ``run.json``, ``raw.jsonl``, ``sim/``, ``selection.json``, ``episodes/``,
``manifest.csv`` (one row per episode with its statistics) and ``stats/`` (filtering table and
plots, :mod:`datagen.generation.stats`).
"""

from __future__ import annotations

import csv
import functools
import io
import json
import math
import os
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from datagen.dataset import filtering as F
from datagen.dataset import schema as S
from datagen.dataset.reader import EpisodeFormatError, EpisodeReader
from datagen.generation import job as job
from datagen.generation.raw_rows import load_rows
from parksim.config import SimConfig
from parksim.errors import UserError, check_out_dir
from parksim.lot import N_TARGETS
from parksim.visual import check_look_name

N_SPAWNS = SimConfig().spawn.n_cells  # spawn cells per target slot (33)
ROUND = N_TARGETS * N_SPAWNS  # target slots x spawn cells
MANIFEST_FIELDS = ("episode_id", "file", "split", "task", "slot", "spawn", "seed", "driver", "driver_seed", "shots",
                   "gear_shifts", "num_frames", "frame_start", "frame_end", "slice_frames", "avg_speed_kmh",
                   "traj_len_m", "duration_s", "episode_s", "pos_err_m", "yaw_err_deg", "min_clearance_m", "bytes",
                   "raw_index")


@dataclass(frozen=True)
class GenerateOptions:
    """Options of one generation (see the module doc). ``workers`` ``None`` = all cores."""

    tasks: int
    out: Path
    seed: int = 0
    workers: int | None = None
    render: bool = True
    ray: str | None = None
    lots: tuple[str, ...] = ()
    record_hz: float = 5.0
    visual: str = "plain"
    sim_preset: str = "default"
    batch_size: int = 48
    max_raw: int | None = None
    progress: bool = True
    resimulate: bool = False

    def __post_init__(self) -> None:
        object.__setattr__(self, "out", Path(self.out))
        if self.tasks < 1:
            raise UserError(f"--tasks must be at least 1, got {self.tasks}")
        if self.seed < 0:
            raise UserError(f"--seed must be non-negative, got {self.seed}")
        if self.workers is not None and self.workers < 1:
            raise UserError(f"--workers must be at least 1, got {self.workers}")
        if self.batch_size < 1:
            raise UserError("batch_size must be at least 1")
        check_record_hz(self.record_hz, self.sim_preset)
        check_look_name(self.visual)
        object.__setattr__(self, "lots", tuple(self.lots))
        from parksim.layouts import lot_config

        for name in self.lots:
            lot_config(name)  # an unknown name is a UserError

    def pinned(self) -> dict[str, Any]:
        """The options a resumed run must share (worker count and backend may change); ``lots`` and
        ``visual`` only where they are not the default (the pins of runs without the options)."""
        return {"tasks": self.tasks, "seed": self.seed, "render": self.render, "record_hz": self.record_hz,
                "sim_preset": self.sim_preset, "batch_size": self.batch_size, "schema_version": S.SCHEMA_VERSION,
                "code_version": S.code_version(), "drivers": list(job.driver_names()),
                **({"lots": list(self.lots)} if self.lots else {}),
                **({"visual": self.visual} if self.visual != "plain" else {})}


def check_record_hz(record_hz: float, sim_preset: str = "default") -> None:
    """A :class:`UserError` unless ``record_hz`` is a finite positive rate that divides the
    preset's physics rate (every recorded frame is a physics step)."""
    from parksim.config import SimConfig

    physics_hz = SimConfig.preset(sim_preset).physics_hz
    if not (isinstance(record_hz, (int, float)) and math.isfinite(record_hz) and record_hz > 0):
        raise UserError(f"--record-hz must be a positive number of Hz, got {record_hz}")
    ratio = physics_hz / record_hz
    if abs(ratio - round(ratio)) > 1e-9:
        divisors = [physics_hz / k for k in range(1, int(physics_hz) + 1) if (physics_hz / k) % 1 == 0]
        raise UserError(f"--record-hz {record_hz:g} must divide the physics rate {physics_hz:g} Hz "
                        f"(e.g. {', '.join(f'{v:g}' for v in divisors[:8])})")


def raw_spec(i: int, seed: int, drivers: tuple[str, ...], lots: tuple[str, ...] = ()) -> job.RawSpec:
    """The raw task at raw index ``i`` (see the module doc); ``lots`` empty: the default lot."""
    if not lots:
        r, pos = divmod(i, ROUND)
        cell = int(np.random.default_rng([seed, r, 7]).permutation(ROUND)[pos])
        slot, spawn = divmod(cell, N_SPAWNS)
        return job.RawSpec(index=i, slot=str(slot), spawn=spawn, seed=1000 * seed + r,
                           driver=drivers[(pos + r) % len(drivers)], driver_seed=(seed << 20) + i)
    j, k = i % len(lots), i // len(lots)
    size = lot_targets(lots[j]) * N_SPAWNS
    r, pos = divmod(k, size)
    key = [seed, r, 7] + ([j] if len(lots) > 1 else [])
    cell = int(np.random.default_rng(key).permutation(size)[pos])
    slot, spawn = divmod(cell, N_SPAWNS)
    return job.RawSpec(index=i, slot=str(slot), spawn=spawn, seed=1000 * seed + r,
                       driver=drivers[(pos + r + j) % len(drivers)], driver_seed=(seed << 20) + i, lot=lots[j])


@functools.lru_cache(maxsize=1024)
def lot_targets(name: str) -> int:
    """Target slots of the lot named ``name`` (a ``--lot`` name)."""
    from parksim.layouts import lot_config

    return lot_config(name).n_targets


# ------------------------------------------------------------------------------------------------ files
def _write_atomic(path: Path, text: str) -> None:
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "w") as f:
        f.write(text)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def _check_run(opts: GenerateOptions) -> None:
    out = opts.out
    check_out_dir(out, "--out")
    out.mkdir(parents=True, exist_ok=True)
    run = out / "run.json"
    pinned = opts.pinned()
    if run.exists():
        try:
            old = json.loads(run.read_text())
        except json.JSONDecodeError:
            old = None
        if old is not None and old != pinned:
            diff = ", ".join(f"{k} {old.get(k)!r} -> {v!r}" for k, v in pinned.items() if old.get(k) != v)
            raise UserError(f"{out} holds a generation with other options ({diff}); use a new --out or the same options")
    _write_atomic(run, json.dumps(pinned, indent=1))


# ------------------------------------------------------------------------------------------------ engine
def _runner(opts: GenerateOptions) -> Callable:
    if opts.ray:
        from datagen.generation.ray_backend import run_ray

        return lambda fn, items, on_result, crash, stop=None: run_ray(fn, items, on_result, opts.ray, crash, stop=stop)
    from datagen.generation.workers import default_workers, run_local

    w = opts.workers or default_workers()
    return lambda fn, items, on_result, crash, stop=None: run_local(fn, items, w, on_result, crash, stop=stop)


class _Progress:
    def __init__(self, enabled: bool, desc: str, total: int):
        self.bar = None
        if enabled:
            from tqdm import tqdm

            self.bar = tqdm(total=total, desc=desc, unit="task", dynamic_ncols=True, smoothing=0.05)

    def update(self, n: int = 1) -> None:
        if self.bar is not None:
            self.bar.update(n)

    def set_total(self, total: int) -> None:
        if self.bar is not None:
            self.bar.total = total
            self.bar.refresh()

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


def _estimate_raw(n: int, rows: dict[int, dict], pool: int) -> int:
    """Raw tasks likely needed to fill the quota for ``n`` (from the pass rates seen so far)."""
    q = F.quota(n)
    if not rows or pool == 0:
        return int(math.ceil(2.2 * n))
    sel = F.select([rows[i] for i in range(pool) if i in rows], n)
    need = pool
    for c in F.CATEGORIES:
        if q[c] == 0:
            continue
        rate = sel.kept[c] / pool
        need = max(need, int(math.ceil(1.15 * q[c] / rate)) if rate > 0 else 2 * pool)
    return need


def phase1(opts: GenerateOptions, run: Callable) -> F.Selection:
    """Simulate raw tasks until a prefix of whole batches meets the quota; write ``selection.json``."""
    out = opts.out
    raw_path = out / "raw.jsonl"
    rows = load_rows(raw_path)
    drivers = job.driver_names()
    cfg = job.JobConfig(sim_preset=opts.sim_preset, record_hz=opts.record_hz, render=False, visual=opts.visual)
    B = opts.batch_size
    max_raw = opts.max_raw or max(40 * opts.tasks, 4 * ROUND)
    target = min(max_raw, _estimate_raw(opts.tasks, rows, 0))
    total = int(math.ceil(target / B)) * B
    bar = _Progress(opts.progress, "simulate", total)
    bar.update(sum(1 for i in rows if i < total))
    sim_dir = out / "sim"
    sim_dir.mkdir(exist_ok=True)
    found: list[F.Selection] = []
    checked = [0]  # whole batches whose prefix has been tested

    def prefix_complete() -> bool:
        """Test each new prefix of whole, finished batches in order; remember the first complete one."""
        while not found and all(i in rows for i in range(checked[0] * B, (checked[0] + 1) * B)):
            checked[0] += 1
            sel = F.select([rows[i] for i in range(checked[0] * B)], opts.tasks)
            if sel.complete:
                found.append(sel)
        return bool(found)

    with open(raw_path, "a") as log:
        def on_result(i, result) -> None:
            raw_row, frames = result
            if frames is not None:  # the frames first: a row in raw.jsonl implies its frames file
                _save_frames(sim_dir / f"{i:06d}.npz", frames)
            rows[i] = row = raw_row.to_dict()
            log.write(json.dumps(row, sort_keys=True) + "\n")
            log.flush()
            bar.update()

        def crash(i) -> tuple:
            return job.failure_row(raw_spec(i, opts.seed, drivers, opts.lots), "worker_crash"), None

        while not prefix_complete():
            n_batches = int(math.ceil(target / B))
            todo = [i for i in range(n_batches * B) if i not in rows]
            bar.set_total(n_batches * B)
            if todo:
                run(job.simulate_raw, [(i, (raw_spec(i, opts.seed, drivers, opts.lots), cfg)) for i in todo], on_result, crash,
                    stop=prefix_complete)
            if prefix_complete():
                break
            if n_batches * B >= max_raw:
                bar.close()
                sel = F.select([rows[i] for i in range(n_batches * B)], opts.tasks)
                short = ", ".join(f"{c}-shot {m}" for c, m in sel.shortfall().items())
                raise UserError(f"after {n_batches * B} raw tasks the quota is still short ({short}); "
                                f"see {raw_path} for the outcomes")
            target = min(max_raw, max(_estimate_raw(opts.tasks, rows, n_batches * B), (n_batches + 1) * B))
    bar.close()
    sel = found[0]
    _write_atomic(out / "selection.json", json.dumps(_selection_json(sel), indent=1))
    return sel


def _save_frames(path: Path, frames: dict) -> None:
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as f:
        np.savez(f, **frames)
    os.replace(tmp, path)


def _load_frames(path: Path) -> dict | None:
    try:
        with np.load(path) as z:
            out = {k: z[k] for k in job.FRAME_KEYS}
    except (OSError, KeyError, ValueError, EOFError):
        return None
    return out


def _selection_json(sel: F.Selection) -> dict:
    return {"pool_size": sel.pool_size, "quota": sel.quota, "raw": sel.raw, "kept": sel.kept,
            "chosen_counts": sel.chosen_counts, "rejections": sel.rejections,
            "thresholds": {str(c): v for c, v in sel.thresholds.items()},
            "chosen": [r["index"] for r in sel.chosen]}


def chosen_episodes(sel: F.Selection, opts: GenerateOptions) -> list[job.EpisodeSpec]:
    """The chosen rows as phase-2 jobs, in raw order, with their file names and splits."""
    out = []
    for k, row in enumerate(sel.chosen):
        spec = job.RawSpec(**{f: row[f] for f in ("index", "slot", "spawn", "seed", "driver", "driver_seed")},
                           lot=row.get("lot", ""))
        out.append(job.EpisodeSpec(raw=spec, episode_id=f"ep{k:04d}", split=F.split_of(spec.slot, spec.spawn),
                                   path=str(opts.out / "episodes" / S.episode_name(k, spec.slot, spec.spawn, spec.seed,
                                                                                   spec.driver)),
                                   expect=dict(row)))
    return out


def phase2(opts: GenerateOptions, run: Callable, eps: list[job.EpisodeSpec]) -> dict[str, int]:
    """Write every chosen episode that is not already complete; returns counters."""
    ep_dir = opts.out / "episodes"
    ep_dir.mkdir(parents=True, exist_ok=True)
    for tmp in ep_dir.glob("*.mcap.tmp"):
        tmp.unlink()
    todo = []
    kept = 0
    for e in eps:
        p = Path(e.path)
        if p.exists():
            try:
                EpisodeReader(p).close()
                kept += 1
                continue
            except EpisodeFormatError:
                p.unlink()
        todo.append(e)
    cfg = job.JobConfig(sim_preset=opts.sim_preset, record_hz=opts.record_hz, render=opts.render,
                        visual=opts.visual, code_version=S.code_version(), n_tasks=opts.tasks, master_seed=opts.seed)
    bar = _Progress(opts.progress, "record", len(eps))
    bar.update(kept)
    failures: list[str] = []

    def on_result(key, res: job.WriteResult) -> None:
        if res.error:
            failures.append(f"{key}: {res.error}")
        bar.update()

    def crash(key) -> job.WriteResult:
        return job.WriteResult(error="crashed its worker 3 times")

    # grouped by scene (lot, scene seed, slot): a worker reuses its renderer within a group
    todo.sort(key=lambda e: (e.raw.lot, e.raw.seed, int(e.raw.slot), e.raw.index))
    sim_dir = opts.out / "sim"
    items = [(e.episode_id, (e, cfg, None if opts.resimulate else _load_frames(sim_dir / f"{e.raw.index:06d}.npz")))
             for e in todo]
    run(job.write_episode, items, on_result, crash)
    bar.close()
    if failures:
        raise UserError(f"{len(failures)} episode(s) could not be written: {failures[0]}")
    return {"kept": kept, "written": len(todo)}


def write_manifest(opts: GenerateOptions, sel: F.Selection, eps: list[job.EpisodeSpec]) -> Path:
    """``manifest.csv``: one row per episode (phase-1 statistics plus its file size)."""
    buf = io.StringIO()
    names = MANIFEST_FIELDS + (("lot",) if opts.lots else ())
    w = csv.DictWriter(buf, fieldnames=names, lineterminator="\n")
    w.writeheader()
    for e, row in zip(eps, sel.chosen):
        p = Path(e.path)
        rec = {k: row.get(k, "") for k in names}
        rec.update(episode_id=e.episode_id, file=str(p.relative_to(opts.out)), split=e.split, raw_index=row["index"],
                   task=S.task_id(row["slot"], row["spawn"], row["seed"]), bytes=p.stat().st_size)
        w.writerow({k: (f"{v:.6g}" if isinstance(v, float) else v) for k, v in rec.items()})
    path = opts.out / "manifest.csv"
    _write_atomic(path, buf.getvalue())
    return path


@dataclass
class GenerateReport:
    """What one call of :func:`generate` did."""

    selection: F.Selection
    episodes: int
    written: int
    kept: int
    raw_simulated: int
    seconds: dict[str, float] = field(default_factory=dict)
    bytes: int = 0
    frames: int = 0


def generate(opts: GenerateOptions) -> GenerateReport:
    """Run (or resume) a generation end to end; see the module doc."""
    t0 = time.perf_counter()
    _check_run(opts)
    run = _runner(opts)
    sel = phase1(opts, run)
    t1 = time.perf_counter()
    eps = chosen_episodes(sel, opts)
    counts = phase2(opts, run, eps)
    t2 = time.perf_counter()
    write_manifest(opts, sel, eps)
    from datagen.generation import stats

    stats.write_stats(opts.out)
    rows = load_rows(opts.out / "raw.jsonl")
    size = sum(Path(e.path).stat().st_size for e in eps)
    frames = sum(int(r["num_frames"]) for r in sel.chosen)
    return GenerateReport(sel, len(eps), counts["written"], counts["kept"], len(rows),
                          {"simulate": t1 - t0, "record": t2 - t1, "total": time.perf_counter() - t0}, size, frames)


__all__ = ["GenerateOptions", "GenerateReport", "generate", "raw_spec", "load_rows", "chosen_episodes"]
