"""Inference: a trained checkpoint behind one ``Planner`` object, for evaluation and closed-loop driving.

    planner = Planner.from_checkpoint("runs/sp/checkpoint_best.pt")
    pred = planner.predict(images, target_ego)      # images: camera name -> (300, 400, 3) uint8 RGB
    pred.waypoints  (Q, 3) x, y [m], yaw [rad] in base_link of the current frame (yaw NaN when the
                    planner predicts no heading); pred.motion (Q,) int8 +1 forward / -1 reverse;
                    pred.valid (Q,) bool (False from the predicted end of the manoeuvre on)

``predict`` builds its inputs with :func:`model.data.features.inputs_from_frame` — the same functions the
training samples went through. ``predict_batch`` runs a collated batch of the training Dataset.
``predict_frames`` plans many live frames (the closed loop's lockstep rollouts) in one forward pass when
that gives bit for bit what one pass per frame gives (:meth:`Planner.batch_invariant`), else frame by frame:
a frame's plan never depends on the frames beside it.
Planners without a motion branch (ParkingE2E-style, TransFuser-style) get their motion states from the
geometry of the predicted path (``model.data.motion.motion_from_path``).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from model.configs import ExperimentConfig
from model.data.features import calibration_from_arrays, calibration_key, inputs_from_frame
from model.data.mirror import mirror_permutation, mirror_pose, mirror_views, reflects
from model.data.motion import motion_from_path, motion_from_probs
from model.nets.factory import build_model
from model.pretrained import resolve_checkpoint
from parksim.errors import UserError

CHECKPOINT_FORMAT = "parksim.model/1"


@dataclass(frozen=True)
class Prediction:
    """One frame's plan (shapes in the module docstring); motion_prob (Q, 2) forward / backward or None."""

    waypoints: np.ndarray
    motion: np.ndarray
    valid: np.ndarray
    motion_prob: np.ndarray | None


def load_checkpoint(path, map_location="cpu") -> dict:
    """A checkpoint dict from a file or a shipped planner's name (``model.pretrained``, e.g.
    ``sunnyparking-cpu``); UserError with a one-line message when the file is missing or foreign."""
    p = resolve_checkpoint(path)
    if not p.is_file():
        raise UserError(f"no such checkpoint: {p}")
    try:
        ck = torch.load(p, map_location=map_location, weights_only=True)
    except Exception as e:  # torch raises many types for truncated / foreign files
        raise UserError(f"{p}: not a readable checkpoint ({type(e).__name__})") from None
    if not isinstance(ck, dict) or ck.get("format") != CHECKPOINT_FORMAT:
        raise UserError(f"{p}: not a parksim model checkpoint (format {CHECKPOINT_FORMAT} expected)")
    return ck


# what a slim planner file keeps of a training checkpoint (no optimiser, scheduler or scaler state)
PLANNER_KEYS = ("format", "config", "model", "calibration", "variant", "step", "epoch", "elapsed_s", "best")


def export_planner(src, dst, provenance: dict | None = None) -> dict:
    """Write the planner of checkpoint ``src`` to ``dst`` without its optimiser state (a ``cpu`` SunnyParking:
    18 MB -> 6 MB), bit for bit the same weights, with ``provenance`` (commands, code version, ...) stored under
    ``"provenance"``. Returns what it wrote, less the weights. UserError on a missing or foreign ``src``."""
    ck = load_checkpoint(src)
    out = {k: ck[k] for k in PLANNER_KEYS if k in ck}
    out["provenance"] = dict(provenance or {})
    Path(dst).parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(str(dst) + ".tmp")
    torch.save(out, tmp)
    tmp.replace(dst)
    return {k: v for k, v in out.items() if k not in ("model", "calibration")}


ONNX = "onnx"  # the --device value of ONNX Runtime on the CPU (model.onnx_runtime)


def resolve_device(device: str) -> torch.device | str:
    """A ``--device`` value -> a torch device: ``auto`` = CUDA when present, else CPU; otherwise a torch
    device string (``cpu``, ``cuda``, ``cuda:N``); ``onnx`` (ONNX Runtime on the CPU,
    :mod:`model.onnx_runtime`) stays ``"onnx"``. UserError when unknown or when CUDA is absent."""
    if device == ONNX:
        return ONNX
    if device == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    try:
        dev = torch.device(device)
    except RuntimeError:
        raise UserError(f"unknown torch device {device!r}") from None
    if dev.type == "cuda" and not torch.cuda.is_available():
        raise UserError(f"device {device!r} asked for, but CUDA is not available here")
    return dev


def runtime_name(device: str) -> str:
    """What a :class:`Planner` on ``device`` (a resolved ``--device`` value) runs its forward pass with, as its
    ``runtime`` names it, without building one: ``torch <version> <device>`` or ``onnxruntime <version>``
    (``onnxruntime (not installed)`` when the extra is missing)."""
    if device == ONNX:
        from importlib import metadata

        try:
            return f"onnxruntime {metadata.version('onnxruntime')}"
        except metadata.PackageNotFoundError:
            return "onnxruntime (not installed)"
    return f"torch {torch.__version__} {torch.device(device)}"


def to_device(batch: dict, device) -> dict:
    """numpy / tensor values -> tensors on ``device`` (other values are kept)."""
    out = {}
    for k, v in batch.items():
        if isinstance(v, np.ndarray):
            v = torch.from_numpy(np.array(v) if not v.flags.writeable else np.ascontiguousarray(v))
        out[k] = v.to(device, non_blocking=True) if isinstance(v, torch.Tensor) else v
    return out


class Planner:
    """``device``: a torch device, or ``"onnx"``: the forward pass through ONNX Runtime on the CPU
    (:class:`model.onnx_runtime.OnnxRuntime`; the torch model, on the CPU, is what it exports; ``runtime``
    names it)."""

    def __init__(self, model: torch.nn.Module, cfg: ExperimentConfig, calibration: dict | None = None,
                 device: str | torch.device = "cpu"):
        self.cfg, self.calibration = cfg, calibration
        self.onnx = None
        if str(device) == ONNX:
            from model.onnx_runtime import OnnxRuntime

            device = "cpu"
            self.onnx = OnnxRuntime(model.eval(), cfg)
        self.device = torch.device(device)
        self.model = model.to(self.device).eval()
        self._invariant: dict[int, bool] = {}  # batch size -> batched forward == per-frame forward, bitwise
        self._mirror: dict[str, tuple[int, ...]] = {}  # calibration key -> mirror permutation (reflect_left)

    @classmethod
    def from_checkpoint(cls, path, device: str | None = None, calibration: dict | None = None) -> Planner:
        """Load a training checkpoint; ``calibration`` defaults to the rig stored with it (from training data)."""
        device = device or ("cuda" if torch.cuda.is_available() else "cpu")
        ck = load_checkpoint(path)
        cfg = ExperimentConfig.from_dict(ck["config"])
        model = build_model(cfg)
        model.load_state_dict(ck["model"])
        if calibration is None and ck.get("calibration"):
            calibration = calibration_from_arrays({k: v.numpy() for k, v in ck["calibration"].items()},
                                                  cfg.data.cameras)
        return cls(model, cfg, calibration, device)

    @property
    def name(self) -> str:
        return self.cfg.variant

    @property
    def runtime(self) -> str:
        """What runs the forward pass: ``torch <version> <device>`` or ``onnxruntime <version>``."""
        return self.onnx.name if self.onnx is not None else f"torch {torch.__version__} {self.device}"

    @property
    def predicts_heading(self) -> bool:
        return bool(self.model.predicts_heading)

    def predict(self, images: dict, target_ego, calibration: dict | None = None,
                ego: tuple[float, int] | None = None) -> Prediction:
        """Plan from one frame: camera dict of RGB images, the target slot pose (3,) in base_link and the
        car's ``ego`` = (signed speed [m/s], gear int), which a planner with ``DataConfig.ego_inputs`` needs
        (the others ignore it)."""
        return self.predict_frames([(images, target_ego, calibration, ego)])[0]

    def inputs(self, images: dict, target_ego, calibration: dict | None = None,
               ego: tuple[float, int] | None = None) -> dict:
        """The model inputs of one frame (no batch dim; :func:`model.data.features.inputs_from_frame`)."""
        calibration = calibration or self.calibration
        if calibration is None:
            raise ValueError("no camera calibration: pass one or load a checkpoint that stores it")
        return inputs_from_frame(images, target_ego, calibration, self.cfg.data, self.cfg.bev, ego)

    def predict_frames(self, frames) -> list[Prediction]:
        """Plan from many frames, each ``(images, target_ego, calibration or None[, ego])`` as for :meth:`predict`
        -> one :class:`Prediction` per frame, each exactly what :meth:`predict` gives for that frame alone
        (a planner with ``DataConfig.reflect_left`` plans a frame with its target on the left as its
        reflection, and reflects the plan back).
        One forward pass for all of them when :meth:`batch_invariant` holds for their number, else one
        per frame."""
        inps = [self.inputs(*f) for f in frames]
        flip = [self._reflect(f, x) for f, x in zip(frames, inps)]
        n = len(inps)
        stack = lambda xs: {k: np.stack([x[k] for x in xs]) for k in xs[0]}  # noqa: E731
        if n == 1 or self._invariant.get(n) is False:
            outs = [self.predict_batch(stack([x])) for x in inps]
        elif n in self._invariant:
            together = self.predict_batch(stack(inps))
            outs = [_row(together, i) for i in range(n)]
        else:
            outs = self._probe(stack(inps), [stack([x]) for x in inps])
        preds = []
        for o, r in zip(outs, flip):
            wp = np.concatenate([o["pred_xy"][0], o["pred_yaw"][0][:, None]], 1)
            preds.append(Prediction(mirror_pose(wp) if r else wp, o["pred_motion"][0], o["pred_valid"][0],
                                    None if o["motion_prob"] is None else o["motion_prob"][0]))
        return preds

    def _reflect(self, frame, inp: dict) -> bool:
        """With ``DataConfig.reflect_left``: whether this frame's target lies on the car's left; if so, ``inp``
        becomes the reflected frame's inputs (cameras swapped to their mirror partners and flipped, target
        y and theta negated), in place, and the caller reflects the plan back."""
        if not self.cfg.data.reflect_left or not reflects(inp["target"]):
            return False
        cal = frame[2] if len(frame) > 2 and frame[2] is not None else self.calibration
        key = calibration_key(cal, self.cfg.data.cameras)
        if key not in self._mirror:
            try:
                self._mirror[key] = mirror_permutation(cal, self.cfg.data.cameras)
            except ValueError as e:
                raise UserError(f"planner {self.name} reflects left targets (reflect_left): {e}") from None
        inp["images"] = mirror_views(inp["images"], self._mirror[key])
        inp["target"] = mirror_pose(inp["target"])
        return True

    def batch_invariant(self, n: int) -> bool | None:
        """Whether a forward pass over ``n`` frames gave, on its first use, bit for bit the per-frame passes
        (None: not tried yet; 1 always holds). Batched CPU kernels may sum in another order for another
        batch size (oneDNN picks its convolution algorithm, the BLAS its GEMM kernel, by shape); the kernels
        are chosen by the shapes, not the values, so one exact comparison per batch size decides for that
        planner. SunnyParking and the ParkingE2E-style planner pass by construction
        (:meth:`model.nets.yukui.YukuiPlanner.predict`); the TransFuser-style planner's convolutions do
        not, and it runs frame by frame. The comparison is of the decoded outputs: where they are all
        discrete a probe could match while the logits differ -- the construction, not the probe, is what
        makes the yukui planners exact."""
        return True if n == 1 else self._invariant.get(n)

    def _probe(self, batch: dict, singles: list[dict]) -> list[dict]:
        """First forward pass at this batch size: batched and per frame, compared bitwise; the per-frame
        outputs are returned either way."""
        outs = [self.predict_batch(x) for x in singles]
        together = self.predict_batch(batch)
        self._invariant[len(singles)] = all(_same(_row(together, i), o) for i, o in enumerate(outs))
        return outs

    @torch.inference_mode()  # no autograd bookkeeping: about 10 % faster than no_grad at batch 1, same numbers
    def predict_batch(self, batch: dict) -> dict:
        """A batch with ``images``, ``target``, ``bev_index`` (and ``ego`` with ``DataConfig.ego_inputs``;
        numpy or tensors, leading batch dim) ->
        numpy ``pred_xy`` (B, Q, 2), ``pred_yaw`` (B, Q) (NaN without heading), ``pred_motion`` (B, Q) int8,
        ``pred_valid`` (B, Q) bool and ``motion_prob`` (B, Q, 2) or None."""
        keys = ("images", "target", "bev_index") + (("ego",) if self.cfg.data.ego_inputs else ())
        if self.onnx is not None:
            wp, valid, prob = self.onnx.run({k: batch[k] for k in keys})
        else:
            out = self.model.predict(to_device({k: batch[k] for k in keys}, self.device))
            wp, valid = out["waypoints"].float().cpu().numpy(), out["valid"].cpu().numpy()
            prob = None if out["motion_prob"] is None else out["motion_prob"].float().cpu().numpy()
        xy, yaw = wp[..., :2], wp[..., 2]
        if prob is not None:
            motion = motion_from_probs(prob)
        else:
            motion = motion_from_path(xy, valid, yaw if self.predicts_heading else None)
        return {"pred_xy": xy, "pred_yaw": yaw, "pred_motion": motion, "pred_valid": valid, "motion_prob": prob}


def _row(out: dict, i: int) -> dict:
    """Row ``i`` of a :meth:`Planner.predict_batch` output, as a batch of one."""
    return {k: None if v is None else v[i:i + 1] for k, v in out.items()}


def _same(a: dict, b: dict) -> bool:
    """Two predict_batch outputs equal bit for bit (NaN yaw equal to NaN)."""
    return all((a[k] is None and b[k] is None) or
               (a[k] is not None and b[k] is not None and a[k].dtype == b[k].dtype and
                np.array_equal(a[k], b[k], equal_nan=a[k].dtype.kind == "f")) for k in a)
