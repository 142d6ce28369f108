"""A torch Dataset over generated MCAP episodes, with a preprocessed shard cache.

Episodes are read only through ``datagen.dataset.reader.EpisodeReader`` (CRC- and schema-checked). The
first use of an episode runs it once through :func:`model.data.features.prepare_images` (resize) and
:func:`model.data.features.depth_labels` (depth bins on the feature grid) and stores, per episode, under
``CACHE/v<PREPROC_VERSION>-<key>/``:

* ``<name>.images.npy`` (S, Ncam, 3, H, W) uint8 and ``<name>.depth.npy`` (S, Ncam, h, w) uint8 — the S
  sample frames (memory-mapped when training);
* ``<name>.npz`` — the timeline (poses, motion, valid), the goal, the sample frame indices, the
  calibration, split, shots and the source file's size and mtime (written last: its presence marks a
  complete entry); for an on-policy episode (``parksim dagger``, schema 2.1) also the expert's future of
  each sample frame (``label_waypoints`` (S, Q, 3), ``label_motion``, ``label_valid``), which is then the
  target instead of the episode's own future, and the sample frames are the frames k with k % ``frame_stride``
  == 0 whose label has a valid first waypoint.

``key`` hashes the reader's schema version and the preprocessing fields of ``DataConfig``, so changing
either starts a new cache; a changed source file (size or mtime) is re-processed. ``index.json`` keeps
each file's split and shot count so that choosing a split opens no file twice.

Each item is a dict of numpy arrays (``model.data.features`` inputs plus ground truth): ``images``, ``target``,
``bev_index``, ``depth_labels`` (Ncam, h, w) uint8, ``waypoints`` (Q, 3) float32, ``motion`` (Q,) int8,
``valid`` (Q,) bool, ``shots``, ``episode``, ``frame`` (ints), ``reflected`` (bool: the item is the
reflection, by ``mirror_prob`` or ``reflect_left``); ``ego`` (3,) with ``DataConfig.ego_inputs``
(from the timeline's ``speed`` and ``gear``, which the cache stores). An index may be ``(epoch, i)`` (what
:class:`EpochSampler` yields) so the training target noise differs per epoch yet is reproducible. A training
item may be the sample's left-right reflection (``DataConfig.mirror_prob``, :mod:`model.data.mirror`), and a moving
car's item may show speed 0 (``DataConfig.speed_dropout``).
"""

from __future__ import annotations

import hashlib
import json
import os
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from multiprocessing import get_context
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from model.configs import ExperimentConfig
from model.data.features import (
    assemble_inputs,
    bev_index,
    calibration_from_arrays,
    calibration_to_arrays,
    depth_labels,
    ego_features,
    prepare_images,
)
from model.data.mirror import mirror_permutation, mirror_pose, mirror_views, reflects
from model.data.samples import (
    PAUSE_LOOKAHEAD,
    FutureTargets,
    future_targets,
    noisy_target,
    sample_frames,
    target_in_ego,
    without_pauses,
)
from parksim.errors import UserError
from parksim.vehicle import MOTION_THRESHOLD

PREPROC_VERSION = 1
SPLITS = ("train", "val", "test")


def default_opener():
    from datagen.dataset.reader import EpisodeReader

    return EpisodeReader


def schema_version(opener) -> str:
    """The schema version the reader code implements (part of the cache key)."""
    v = getattr(opener, "SCHEMA_VERSION", None)
    if v is None:
        from datagen.dataset.schema import SCHEMA_VERSION as v  # the real reader's schema module
    return str(v)


def find_episodes(data_dir, pattern: str = "*.mcap") -> list[Path]:
    """Every finished episode file (``pattern``, recursively; temporary files excluded) under ``data_dir``."""
    d = Path(data_dir)
    if not d.is_dir():
        raise FileNotFoundError(f"no such data directory: {d}")
    return sorted(p for p in d.rglob(pattern) if p.is_file() and ".model_cache" not in p.parts)


@dataclass(frozen=True)
class CachedEpisode:
    """One preprocessed episode: ``prefix`` + ``.npz`` / ``.images.npy`` / ``.depth.npy``."""

    source: str
    prefix: str
    split: str
    shots: int
    n_samples: int


def _identity(path: Path) -> dict:
    st = path.stat()
    return {"size": st.st_size, "mtime_ns": st.st_mtime_ns}


def _save_npy(path: str, arr: np.ndarray) -> None:
    tmp = path + ".tmp.npy"
    np.save(tmp, arr)
    os.replace(tmp, path)


def preprocess_episode(path: str, prefix: str, cfg: ExperimentConfig, opener) -> dict:
    """Read one episode through the reader and write its cache entry. Returns its index record."""
    d = cfg.data
    src = Path(path)
    ident = _identity(src)
    with opener(src) as ep:
        meta = ep.metadata
        tl = ep.timeline()
        scen = ep.scenario
        calib = ep.calibration
        missing = [c for c in d.cameras if c not in calib]
        if missing:
            raise UserError(f"{src.name}: no camera {', '.join(missing)} in this episode (generated with "
                            "--no-render?); the planners need rendered episodes")
        fut = ep.expert_future() if hasattr(ep, "expert_future") else None  # openers without on-policy labels
        labels = {}
        if fut is not None:  # on-policy: the targets are the expert's future from each visited state
            if fut.waypoints.shape[1] < d.horizon:
                raise UserError(f"{src.name}: expert labels of {fut.waypoints.shape[1]} waypoints, the config "
                                f"predicts {d.horizon}")
            every = np.arange(len(fut.valid)) % d.frame_stride == 0  # DAgger labels these ticks (and expert ones)
            frames = np.flatnonzero(fut.valid[:, 0] & every).astype(np.int64)
            if not len(frames):
                raise UserError(f"{src.name}: no frame has a valid expert label")
            labels = dict(label_waypoints=fut.waypoints[frames, :d.horizon], label_motion=fut.motion[frames, :d.horizon],
                          label_valid=fut.valid[frames, :d.horizon])
        else:
            try:
                frames = sample_frames(tl.valid, d.frame_stride, d.standstill_samples)
            except ValueError as e:
                raise UserError(f"{src.name}: {e}") from None
        want = {int(j): k for k, j in enumerate(frames)}
        h, w = d.feature_hw
        images = np.zeros((len(frames), len(d.cameras), 3, d.image_height, d.image_width), np.uint8)
        depth = np.zeros((len(frames), len(d.cameras), h, w), np.uint8)
        seen = np.zeros(len(frames), bool)
        for fr in ep.frames(images=True, depth=True):
            k = want.get(int(fr.index))
            if k is None:
                continue
            images[k] = prepare_images(fr.rgb, d)
            depth[k] = depth_labels(fr.depth, d)
            seen[k] = True
    if not seen.all():
        raise UserError(f"{src.name}: {int((~seen).sum())} sample frames have no images")
    split = str(meta.get("split", ""))
    if split not in SPLITS:
        raise UserError(f"{src.name}: metadata split {split!r} is not one of {SPLITS}")
    shots = int(meta["shots"])
    goal = np.asarray(scen["goal"], dtype=np.float64) if not isinstance(scen["goal"], dict) else np.array(
        [scen["goal"]["x"], scen["goal"]["y"], scen["goal"]["yaw"]], dtype=np.float64)
    _save_npy(prefix + ".images.npy", images)
    _save_npy(prefix + ".depth.npy", depth)
    cal = calibration_to_arrays(calib, d.cameras)
    tmp = prefix + ".tmp.npz"
    np.savez(tmp, poses=np.asarray(tl.pose, np.float64), motion=np.asarray(tl.motion, np.int8),
             valid=np.asarray(tl.valid, bool), speed=np.asarray(tl.speed, np.float64),
             gear=np.asarray(tl.gear, np.int8), goal=goal, frames=frames, shots=shots, split=split,
             source_size=ident["size"], source_mtime_ns=ident["mtime_ns"],
             cal_size=cal["size"], cal_K=cal["K"], cal_T=cal["T_base_cam"], **labels)
    os.replace(tmp, prefix + ".npz")
    return {**ident, "split": split, "shots": shots, "n_samples": len(frames), "prefix": prefix}


def _preprocess_job(args):
    return args[0], preprocess_episode(*args)


class EpisodeCache:
    """The preprocessed shards of one (schema version, preprocessing config) under ``cache_dir``."""

    def __init__(self, cache_dir, cfg: ExperimentConfig, opener=None):
        self.cfg = cfg
        self.opener = opener or default_opener()
        key_src = json.dumps({"schema": schema_version(self.opener), "preproc": cfg.data.cache_dict(),
                              "version": PREPROC_VERSION}, sort_keys=True)
        self.key = hashlib.sha1(key_src.encode()).hexdigest()[:12]
        self.root = Path(cache_dir) / f"v{PREPROC_VERSION}-{self.key}"
        try:
            self.root.mkdir(parents=True, exist_ok=True)
            (self.root / "key.json").write_text(key_src + "\n")
        except OSError as e:
            raise UserError(f"cannot write the preprocessing cache in {cache_dir} ({e.strerror}); "
                            "choose another with --cache DIR") from None
        self.index_path = self.root / "index.json"
        self.index = json.loads(self.index_path.read_text()) if self.index_path.exists() else {}

    def _prefix(self, path: Path) -> str:
        return str(self.root / f"{path.stem}-{hashlib.sha1(str(path.resolve()).encode()).hexdigest()[:8]}")

    def _fresh(self, path: Path) -> bool:
        rec = self.index.get(str(path.resolve()))
        return bool(rec) and rec.get("size") == _identity(path)["size"] and rec.get(
            "mtime_ns") == _identity(path)["mtime_ns"] and os.path.exists(rec["prefix"] + ".npz")

    def _save_index(self) -> None:
        tmp = self.index_path.with_suffix(".tmp")
        tmp.write_text(json.dumps(self.index, indent=0, sort_keys=True))
        os.replace(tmp, self.index_path)

    def episodes(self, paths, split: str | None = None, workers: int = 0, progress: bool = False
                 ) -> list[CachedEpisode]:
        """Cache entries of ``paths`` (preprocessing the missing or stale ones), those of ``split`` only."""
        paths = [Path(p) for p in paths]
        todo = list({p.resolve(): p for p in paths if not self._fresh(p)}.values())  # links to one file: once
        if todo:
            jobs = [(str(p), self._prefix(p), self.cfg, self.opener) for p in todo]
            bar = tqdm(total=len(jobs), desc="preprocess", unit="ep", disable=not progress)
            try:
                if workers > 0 and len(jobs) > 1:
                    with ProcessPoolExecutor(workers, mp_context=get_context("forkserver")) as pool:
                        for src, rec in pool.map(_preprocess_job, jobs):
                            self.index[str(Path(src).resolve())] = rec
                            bar.update()
                else:
                    for job in jobs:
                        src, rec = _preprocess_job(job)
                        self.index[str(Path(src).resolve())] = rec
                        bar.update()
            finally:
                bar.close()
                self._save_index()
        out = []
        for p in paths:
            rec = self.index[str(p.resolve())]
            if split is None or rec["split"] == split:
                out.append(CachedEpisode(str(p), rec["prefix"], rec["split"], int(rec["shots"]), int(rec["n_samples"])))
        return out


class EpisodeDataset(torch.utils.data.Dataset):
    """Samples of cached episodes. ``train`` adds the target noise (seeded by seed, epoch and index)."""

    def __init__(self, episodes: list[CachedEpisode], cfg: ExperimentConfig, train: bool = False, seed: int = 0):
        if not episodes:
            raise ValueError("no episodes for this dataset")
        self.episodes, self.cfg, self.train, self.seed = list(episodes), cfg, train, seed
        counts = np.array([e.n_samples for e in self.episodes], dtype=np.int64)
        self.offsets = np.concatenate([[0], np.cumsum(counts)])
        self._open: dict = {}
        self._pid = None

    def __len__(self) -> int:
        return int(self.offsets[-1])

    def episode_of(self, i: int) -> tuple[int, int]:
        e = int(np.searchsorted(self.offsets, i, side="right") - 1)
        return e, int(i - self.offsets[e])

    def _load(self, e: int) -> dict:
        if self._pid != os.getpid():  # memory maps are per process (DataLoader workers)
            self._open, self._pid = {}, os.getpid()
        if e not in self._open:
            pre = self.episodes[e].prefix
            with np.load(pre + ".npz") as z:
                meta = {k: z[k] for k in z.files}
            cal = calibration_from_arrays({"size": meta["cal_size"], "K": meta["cal_K"], "T_base_cam": meta["cal_T"]},
                                          self.cfg.data.cameras)
            meta["calibration"] = cal
            meta["geometry"] = bev_index(cal, self.cfg.data, self.cfg.bev)
            meta["images"] = np.load(pre + ".images.npy", mmap_mode="r")
            meta["depth"] = np.load(pre + ".depth.npy", mmap_mode="r")
            if (self.train and self.cfg.data.mirror_prob > 0) or self.cfg.data.reflect_left:
                try:
                    meta["mirror"] = mirror_permutation(cal, self.cfg.data.cameras)
                except ValueError as err:
                    raise UserError(f"{Path(self.episodes[e].source).name}: {err}") from None
            self._open[e] = meta
        return self._open[e]

    def calibration(self, e: int = 0) -> dict:
        return self._load(e)["calibration"]

    def shots(self) -> np.ndarray:
        """(len,) the shot category of each sample's episode."""
        return np.repeat([e.shots for e in self.episodes], [e.n_samples for e in self.episodes])

    def __getitem__(self, index) -> dict:
        epoch, i = index if isinstance(index, tuple) else (0, index)
        if not 0 <= i < len(self):
            raise IndexError(i)
        e, s = self.episode_of(i)
        m = self._load(e)
        d = self.cfg.data
        j = int(m["frames"][s])
        if "label_waypoints" in m:  # an on-policy episode: the expert's future from this state
            fut = FutureTargets(np.array(m["label_waypoints"][s]), np.array(m["label_motion"][s]),
                                np.array(m["label_valid"][s]))
        else:
            ahead = d.horizon * (PAUSE_LOOKAHEAD if d.drop_pauses else 1)
            fut = future_targets(m["poses"], m["motion"], m["valid"], j, ahead, d.standstill_samples > 0)
        if d.drop_pauses:
            fut = without_pauses(fut, d.horizon)
        target = target_in_ego(m["goal"], m["poses"][j])
        if self.train:
            rng = np.random.default_rng([self.seed, epoch, i])
            target = noisy_target(target, rng, d.target_noise_xy, d.target_noise_yaw, d.goal_noise_radius,
                                  d.goal_noise_xy, d.goal_noise_yaw)
        images, depth = np.array(m["images"][s]), np.array(m["depth"][s])
        reflect = (self.train and d.mirror_prob > 0 and rng.random() < d.mirror_prob) or (
            d.reflect_left and reflects(target))
        if reflect:  # the left-right reflection
            images, depth = mirror_views(images, m["mirror"]), mirror_views(depth, m["mirror"])
            target = mirror_pose(target)
            fut = FutureTargets(mirror_pose(fut.waypoints), fut.motion, fut.valid)
        speed = float(m["speed"][j])
        if self.train and d.speed_dropout > 0 and abs(speed) > MOTION_THRESHOLD and rng.random() < d.speed_dropout:
            speed = 0.0  # a moving state shown standing (DataConfig.speed_dropout); its label kept
        ego = ego_features(speed, m["gear"][j]) if d.ego_inputs else None
        item = assemble_inputs(images, target, np.array(m["geometry"]), ego)
        item.update(depth_labels=depth, waypoints=fut.waypoints, motion=fut.motion,
                    valid=fut.valid, shots=int(self.episodes[e].shots), episode=e, frame=j, reflected=bool(reflect))
        return item


class EpochSampler(torch.utils.data.Sampler):
    """Yields ``(epoch, index)``: a permutation fixed by (seed, epoch) (identity when not shuffling), the
    ``rank``-th of ``world`` interleaved shards (padded by wrapping so every rank gets as many), from
    position ``start`` on (to resume inside an epoch)."""

    def __init__(self, n: int, seed: int = 0, shuffle: bool = True, rank: int = 0, world: int = 1):
        self.n, self.seed, self.shuffle, self.rank, self.world = n, seed, shuffle, rank, world
        self.epoch, self.start = 0, 0

    def set_epoch(self, epoch: int, start: int = 0) -> None:
        self.epoch, self.start = epoch, start

    def _indices(self) -> np.ndarray:
        if self.shuffle:
            order = np.random.default_rng([self.seed, self.epoch]).permutation(self.n)
        else:
            order = np.arange(self.n)
        per = -(-self.n // self.world)
        order = np.resize(order, per * self.world)
        return order[self.rank::self.world]

    def __len__(self) -> int:
        return max(len(self._indices()) - self.start, 0)

    def __iter__(self):
        for i in self._indices()[self.start:]:
            yield (self.epoch, int(i))


def load_split(data_dir, split: str | None, cfg: ExperimentConfig, cache_dir=None, workers: int = 0,
               opener=None, progress: bool = False, pattern: str = "*.mcap") -> list[CachedEpisode]:
    """Cached episodes of ``split`` (None: all) found under ``data_dir``; the cache defaults to
    ``DATA/.model_cache``."""
    paths = find_episodes(data_dir, pattern)
    if not paths:
        raise FileNotFoundError(f"no episode files (*.mcap) under {data_dir}")
    cache = EpisodeCache(cache_dir or Path(data_dir) / ".model_cache", cfg, opener)
    return cache.episodes(paths, split, workers=workers, progress=progress)
