"""Open-loop evaluation: a trained planner over every sample of one split, scored by :mod:`model.evaluation.metrics`.

Samples come from :class:`model.data.dataset.EpisodeDataset` (the training data path: episodes whose metadata
``split`` is the chosen one, through the same input builder), predictions from
:meth:`model.predict.Planner.predict_batch`, batched, on CUDA when present and the CPU otherwise.

Predictions file (``--dump-predictions``, ``numpy.savez_compressed``); N samples, Q waypoints, all in
``base_link`` of each sample's current frame:

* ``pred_xy``, ``gt_xy`` (N, Q, 2) float32 [m]; ``pred_yaw``, ``gt_yaw`` (N, Q) float32 [rad]
  (``pred_yaw`` all NaN for planners without a heading output);
* ``pred_motion``, ``gt_motion`` (N, Q) int8: +1 forward, -1 reverse (ground truth also 0 = stationary);
* ``valid`` (N, Q) bool: ground-truth waypoints inside the episode (padding False); ``shots`` (N,) int64:
  the shot category (1..4) of the sample's episode;
* extras: ``pred_valid`` (N, Q) bool (False from the planner's predicted end on — its waypoints there
  repeat its last one, i.e. it stays where it ended); ``target`` (N, 3) float32 the target slot pose
  (x, y [m], yaw [rad]); ``episode`` (N,) int64 index into ``episode_files`` (E,) str; ``frame`` (N,)
  int64 frame index in the episode.

The metrics JSON is ``model.evaluation.metrics.summarize`` of exactly the arrays that are dumped, plus run facts
(``checkpoint``, ``split``, ``episodes``, ``model``, ``motion_source`` = ``head`` or ``path``, timing).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from model.evaluation import metrics as M
from parksim.errors import UserError

NPZ_KEYS = ("pred_xy", "gt_xy", "pred_yaw", "gt_yaw", "pred_motion", "gt_motion", "valid", "shots")
SPLITS = ("train", "val", "test")


@dataclass(frozen=True)
class EvalOptions:
    """``device``: ``auto`` (CUDA when present), or a torch device string; ``workers``: DataLoader worker
    processes (also used to preprocess uncached episodes); ``max_samples``: the first N samples only."""

    batch_size: int = 32
    device: str = "auto"
    workers: int = 0
    max_samples: int | None = None
    progress: bool = True

    def __post_init__(self):
        if self.batch_size < 1 or self.workers < 0 or (self.max_samples is not None and self.max_samples < 1):
            raise ValueError("batch_size and max_samples must be >= 1, workers >= 0")


def model_info(cfg) -> dict:
    """The JSON ``model`` block of an :class:`model.configs.ExperimentConfig` (what the report needs)."""
    return {
        "config": cfg.name,
        "preset": cfg.preset,
        "variant": cfg.variant,
        "kind": cfg.model.kind,
        "target_encoding": cfg.model.target_encoding,
        "predict_heading": bool(cfg.model.predict_heading),
        "motion_branch": bool(cfg.model.motion_branch),
        "scheduled_sampling": bool(cfg.train.scheduled_sampling),
    }


def _np(x) -> np.ndarray:
    return x.cpu().numpy() if isinstance(x, torch.Tensor) else np.asarray(x)


def collect_predictions(planner, dataset, opts: EvalOptions) -> dict[str, np.ndarray]:
    """Run ``planner`` over ``dataset`` (an EpisodeDataset, or a Subset of one) in order, batched.

    Returns the predictions-file arrays (module docstring) except ``episode_files``.
    """
    loader = torch.utils.data.DataLoader(dataset, batch_size=opts.batch_size, shuffle=False,
                                         num_workers=opts.workers, persistent_workers=False)
    parts: dict[str, list] = {k: [] for k in NPZ_KEYS + ("pred_valid", "target", "episode", "frame")}
    for batch in tqdm(loader, desc="evaluate", unit="batch", disable=not opts.progress):
        out = planner.predict_batch(batch)
        wp = _np(batch["waypoints"]).copy()
        target = _np(batch["target"]).copy()
        if "reflected" in batch:  # DataConfig.reflect_left: back from the planner's reflected samples
            r = _np(batch["reflected"]).astype(bool)
            for a in (wp, target[:, None]):
                a[r, ..., 1:3] *= -1
            out["pred_xy"][r, :, 1] *= -1
            out["pred_yaw"][r] *= -1
        parts["pred_xy"].append(out["pred_xy"])
        parts["pred_yaw"].append(out["pred_yaw"])
        parts["pred_motion"].append(out["pred_motion"])
        parts["pred_valid"].append(out["pred_valid"])
        parts["gt_xy"].append(wp[..., :2])
        parts["gt_yaw"].append(wp[..., 2])
        parts["gt_motion"].append(_np(batch["motion"]))
        parts["valid"].append(_np(batch["valid"]))
        parts["shots"].append(_np(batch["shots"]))
        parts["target"].append(target)
        parts["episode"].append(_np(batch["episode"]))
        parts["frame"].append(_np(batch["frame"]))
    if not parts["valid"]:
        raise UserError("no samples to evaluate")
    dtypes = {"pred_xy": np.float32, "gt_xy": np.float32, "pred_yaw": np.float32, "gt_yaw": np.float32,
              "pred_motion": np.int8, "gt_motion": np.int8, "valid": bool, "shots": np.int64, "pred_valid": bool,
              "target": np.float32, "episode": np.int64, "frame": np.int64}
    return {k: np.concatenate(v).astype(dtypes[k]) for k, v in parts.items()}


def check_predictions(arrays: dict) -> None:
    """ValueError unless ``arrays`` holds the predictions-file keys with consistent shapes."""
    missing = [k for k in NPZ_KEYS if k not in arrays]
    if missing:
        raise ValueError(f"predictions lack {missing}")
    n, q = arrays["valid"].shape
    want = {"pred_xy": (n, q, 2), "gt_xy": (n, q, 2), "pred_yaw": (n, q), "gt_yaw": (n, q), "pred_motion": (n, q),
            "gt_motion": (n, q), "valid": (n, q), "shots": (n,)}
    for k, shape in want.items():
        if arrays[k].shape != shape:
            raise ValueError(f"predictions: {k} has shape {arrays[k].shape}, expected {shape}")
    M.check_prefix(arrays["valid"])


def metrics_from_arrays(arrays: dict) -> dict:
    """``model.evaluation.metrics.summarize`` of a predictions dict (the figures of the evaluation JSON)."""
    check_predictions(arrays)
    a = arrays
    return M.summarize(a["pred_xy"], a["gt_xy"], a["pred_yaw"], a["gt_yaw"], a["pred_motion"], a["gt_motion"],
                       a["valid"], a["shots"])


def dump_predictions(path, arrays: dict) -> Path:
    """Write a predictions dict as ``.npz`` (compressed; atomically through a temporary name)."""
    check_predictions(arrays)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp.npz")
    np.savez_compressed(tmp, **arrays)
    tmp.replace(path)
    return path


def load_predictions(path) -> dict[str, np.ndarray]:
    """Read a predictions file (UserError when missing or malformed)."""
    try:
        with np.load(Path(path)) as z:
            arrays = {k: z[k] for k in z.files}
    except (OSError, ValueError) as e:
        raise UserError(f"{path}: not a predictions file ({e})") from None
    try:
        check_predictions(arrays)
    except ValueError as e:
        raise UserError(f"{path}: {e}") from None
    return arrays


def evaluate_planner(planner, data_dir, split: str = "test", opts: EvalOptions = EvalOptions(), opener=None,
                     pattern: str = "*.mcap", cache_dir=None) -> tuple[dict, dict]:
    """Evaluate a :class:`model.predict.Planner` on the episodes of ``split`` (``all``: every episode) under
    ``data_dir``.

    ``opener`` / ``pattern`` select the episode reader and files (default: ``datagen.dataset.reader`` on
    ``*.mcap``). Returns (the JSON-ready result, the predictions dict).
    """
    from model.data.dataset import EpisodeDataset, load_split

    if split not in SPLITS and split != "all":
        raise UserError(f"unknown split {split!r}; use one of {', '.join(SPLITS)} or all")
    try:
        episodes = load_split(data_dir, None if split == "all" else split, planner.cfg, cache_dir=cache_dir, workers=opts.workers,
                              opener=opener, progress=opts.progress, pattern=pattern)
    except FileNotFoundError as e:
        raise UserError(str(e)) from None
    if not episodes:
        raise UserError(f"no episodes of split {split!r} under {data_dir}")
    dataset = EpisodeDataset(episodes, planner.cfg, train=False)
    if opts.max_samples is not None and opts.max_samples < len(dataset):
        dataset = torch.utils.data.Subset(dataset, range(opts.max_samples))
    t0 = time.perf_counter()
    arrays = collect_predictions(planner, dataset, opts)
    seconds = time.perf_counter() - t0
    arrays["episode_files"] = np.array([Path(e.source).name for e in episodes])
    result = metrics_from_arrays(arrays)
    has_motion = bool(getattr(planner.model, "has_motion", planner.cfg.model.motion_branch))
    result.update({
        "split": split,
        "data": str(data_dir),
        "episodes": int(len(np.unique(arrays["episode"]))),
        "model": model_info(planner.cfg),
        "motion_source": "head" if has_motion else "path",
        "device": str(planner.device),
        "runtime": planner.runtime,
        "eval_seconds": round(seconds, 3),
        "samples_per_s": round(arrays["valid"].shape[0] / max(seconds, 1e-9), 2),
    })
    return result, arrays


def evaluate(checkpoint, data_dir, split: str = "test", opts: EvalOptions = EvalOptions(), **kwargs
             ) -> tuple[dict, dict]:
    """Load ``checkpoint`` (a ``parksim train`` checkpoint) and :func:`evaluate_planner` it."""
    from model.predict import Planner, load_checkpoint, resolve_device

    planner = Planner.from_checkpoint(checkpoint, device=str(resolve_device(opts.device)))
    ck = load_checkpoint(checkpoint)
    result, arrays = evaluate_planner(planner, data_dir, split, opts, **kwargs)
    result["checkpoint"] = str(checkpoint)
    result["training"] = {k: ck[k] for k in ("step", "epoch", "elapsed_s") if isinstance(ck.get(k), (int, float))}
    return result, arrays


def write_outputs(result: dict, arrays: dict, dump=None, report=None, name: str | None = None) -> None:
    """Write the predictions file and/or add the run to a report directory (rebuilding the report)."""
    from model.evaluation.report import run_name, save_run, write_report

    if dump is not None:
        dump_predictions(dump, arrays)
    if report is not None:
        name = run_name(name or result.get("model", {}).get("config", "run"))
        dump_predictions(Path(report) / "predictions" / f"{name}.npz", arrays)
        save_run(report, name, result)
        write_report(report)
