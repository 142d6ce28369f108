"""The planner call through ONNX Runtime on the CPU (``--device onnx``), behind the same ``Planner`` interface.

    planner = Planner.from_checkpoint("sunnyparking-cpu", device="onnx")   # its predict_batch runs OnnxRuntime

A SunnyParking / ParkingE2E-style planner (:class:`model.nets.yukui.YukuiPlanner`) is exported once per
checkpoint and camera geometry (``torch.onnx.export``) as two graphs: the perception (``encode``: image
encoder, lift-splat with the geometry's splat plan as constants, BEV encoder, target fusion) for one frame,
and the autoregressive decoding with the motion branch (``decode``) for a batch of frames (one graph per
batch size, padded to a power of two: :func:`padded`). A batch runs the perception frame by frame and the
decoding over the stack, each op one ONNX Runtime kernel on one thread instead of a Python-dispatched torch
call -- the decoder's 30 steps are about 150 small ops each.

Outputs are not torch's bit for bit (other kernels, other summation orders): the decoder's greedy tokens
can fall in the neighbouring bin, and with it the rest of the path can take another turn.
``tests/test_onnx_planner.py`` bounds the difference (:data:`TOLERANCE`).
A frame's plan never depends on the frames beside it: from two rows on a decoding graph's rows do not
(:func:`padded`), and :meth:`model.predict.Planner.predict_frames`' probe compares the batched decoding with
the per-frame one bit for bit at each new batch size, as for torch.

The exported files are kept under ``$PARKSIM_CACHE_DIR/onnx`` (``~/.cache/parksim/onnx``), named by the
SHA-256 of the planner's configuration and weights, the geometry, the torch and onnx versions and the source of ``model/nets``:
the same inputs give the same name, and a changed network, geometry or exporter another one.
"""

from __future__ import annotations

import hashlib
import json
import os
from importlib import metadata
from pathlib import Path

import numpy as np
import torch

from parksim.errors import UserError

DEVICE = "onnx"
OPSET = 18  # ScatterElements with reduction="add": the splat's sums
ROOT = Path(__file__).resolve().parents[1]

#: how far ONNX Runtime's plans may lie from torch's (tests/test_onnx_planner.py):
#: the motion-state probabilities, and the waypoints [m] of the frames whose tokens all agree
TOLERANCE = {"motion_prob": 1e-3, "waypoints_m": 1e-4}


def cache_dir() -> Path:
    """``$PARKSIM_CACHE_DIR/onnx``, or ``~/.cache/parksim/onnx``."""
    base = os.environ.get("PARKSIM_CACHE_DIR") or os.path.join(os.path.expanduser("~"), ".cache", "parksim")
    return Path(base) / "onnx"


def _runtime():
    try:
        import onnxruntime
    except ImportError:
        raise UserError("--device onnx needs onnxruntime: pip install 'parksim[onnx]'") from None
    return onnxruntime


def weights_digest(model, cfg) -> bytes:
    """SHA-256 of a planner's configuration and weights (every state-dict tensor, by name)."""
    h = hashlib.sha256(json.dumps(cfg.to_dict(), sort_keys=True).encode())
    for name, t in sorted(model.state_dict().items()):
        h.update(name.encode() + b"\0" + t.detach().cpu().contiguous().numpy().tobytes())
    return h.digest()


def _digest(weights: bytes) -> str:
    """The exports' folder name: SHA-256 of the weights' digest, the exporter's versions and the networks'
    source."""
    h = hashlib.sha256(weights)
    h.update(f"{torch.__version__}|{metadata.version('onnx')}|{OPSET}".encode())
    for p in sorted((ROOT / "model" / "nets").glob("*.py")) + [Path(__file__)]:
        h.update(p.name.encode() + b"\0" + p.read_bytes())
    return h.hexdigest()


class _Encode(torch.nn.Module):
    def __init__(self, model, geometry: torch.Tensor, ego: bool):
        super().__init__()
        self.model, self.ego = model, ego
        self.register_buffer("geometry", geometry, persistent=False)

    def forward(self, images, target, ego=None):
        batch = {"images": images, "target": target, "bev_index": self.geometry}
        if self.ego:
            batch["ego"] = ego
        return self.model.encode(batch)[0]


class _Decode(torch.nn.Module):
    def __init__(self, model):
        super().__init__()
        self.model = model

    def forward(self, memory, target):
        out = self.model.decode_memory(memory, target, rowwise=False)
        return (out["waypoints"], out["valid"]) + ((out["motion_prob"],) if out["motion_prob"] is not None else ())


def _write(module, args, path: Path, inputs: list[str], outputs: list[str]) -> None:
    """``torch.onnx.export`` (the TorchScript tracer) of ``module`` at ``args`` to ``path``, atomically."""
    import warnings

    tmp = path.with_name(f"{path.name}.{os.getpid()}.tmp")
    path.parent.mkdir(parents=True, exist_ok=True)
    with torch.no_grad(), warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the tracer's notes on the Python-side shape checks
        torch.onnx.export(module, args, str(tmp), dynamo=False, opset_version=OPSET, input_names=inputs,
                          output_names=outputs)
    os.replace(tmp, path)


def export_encode(model, cfg, geometry: np.ndarray, path: Path) -> None:
    """The perception of one frame (``images``, ``target``[, ``ego``] -> ``memory``) for the camera geometry
    ``geometry`` (``bev_index`` of one frame; its splat plan becomes constants of the graph)."""
    ego = bool(cfg.data.ego_inputs)
    enc = _Encode(model, torch.from_numpy(np.array(geometry))[None], ego).eval()
    images = torch.zeros((1, len(cfg.data.cameras), 3, cfg.data.image_height, cfg.data.image_width), dtype=torch.uint8)
    args = (images, torch.tensor([[6.0, -3.0, 1.2]])) + ((torch.zeros(1, 3),) if ego else ())
    with torch.no_grad():
        enc(*args)  # the splat plan of this geometry, made before the trace: constants in the graph
    _write(enc, args, path, ["images", "target"] + (["ego"] if ego else []), ["memory"])


def export_decode(model, cfg, b: int, path: Path) -> None:
    """The decoding and the motion branch of ``b`` frames (``memory``, ``target`` -> ``waypoints``, ``valid``
    [, ``motion_prob``]). The traced graph's batch size is fixed: one file per size."""
    h, w = cfg.bev.tokens_hw
    memory = torch.zeros(b, h * w, cfg.model.d_model)
    target = torch.tensor([[6.0, -3.0, 1.2]]).repeat(b, 1)
    outs = ["waypoints", "valid"] + (["motion_prob"] if model.has_motion else [])
    _write(_Decode(model).eval(), (memory, target), path, ["memory", "target"], outs)


def padded(n: int) -> int:
    """The batch size whose decoding graph serves ``n`` frames: the next power of two, at least 2 (the rows
    beyond ``n`` are zeros, whose plans are dropped; the decoder's cost is its ops' dispatch, nearly flat
    in B). ONNX Runtime's CPU MatMul over one row takes a kernel of its own (MLAS's M = 1 path), whose last
    bits differ from those of the same row among others; from two rows on a row's numbers do not depend on
    the rows beside it, so a frame's plan is the same at every batch size."""
    return max(2, 1 << max(0, n - 1).bit_length())


class OnnxRuntime:
    """A YukuiPlanner's forward pass through ONNX Runtime (see the module docstring): :meth:`run` on a
    batch as :meth:`model.predict.Planner.predict_batch` takes it. UserError (one line) without the
    ``onnxruntime`` package or for a TransFuser-style planner."""

    def __init__(self, model, cfg):
        if cfg.model.kind == "transfuser":
            raise UserError("--device onnx runs SunnyParking and ParkingE2E-style planners, not transfuser")
        self._ort = _runtime()
        self.model, self.cfg = model, cfg
        self._digest = _digest(weights_digest(model, cfg))
        self._sessions: dict[str, object] = {}  # file name -> session

    @property
    def name(self) -> str:
        return f"onnxruntime {self._ort.__version__}"

    @property
    def folder(self) -> Path:
        """Where this planner's exported graphs are kept (:func:`cache_dir` / the digest)."""
        return cache_dir() / self._digest

    def _session(self, path: Path):
        so = self._ort.SessionOptions()
        so.intra_op_num_threads = so.inter_op_num_threads = max(1, torch.get_num_threads())
        so.execution_mode = self._ort.ExecutionMode.ORT_SEQUENTIAL
        so.graph_optimization_level = self._ort.GraphOptimizationLevel.ORT_ENABLE_ALL
        return self._ort.InferenceSession(str(path), so, providers=["CPUExecutionProvider"])

    def _load(self, name: str, make):
        """The session of the file ``name`` of this planner's exports, written by ``make(path)`` first when
        it is not there yet."""
        if name not in self._sessions:
            path = self.folder / name
            if not path.is_file():
                make(path)
            self._sessions[name] = self._session(path)
        return self._sessions[name]

    def encoder(self, geometry: np.ndarray):
        """The perception's session for this camera geometry."""
        g = np.ascontiguousarray(geometry, dtype=np.int32)
        name = f"encode_{hashlib.sha256(g.tobytes()).hexdigest()[:16]}.onnx"
        return self._load(name, lambda p: export_encode(self.model, self.cfg, g, p))

    def decoder(self, n: int):
        """The decoding's session for ``n`` frames (its graph's batch size: :func:`padded`)."""
        b = padded(n)
        return self._load(f"decode_{b}.onnx", lambda p: export_decode(self.model, self.cfg, b, p))

    def run(self, batch: dict) -> tuple:
        """``images``, ``target``, ``bev_index`` (and ``ego``) with a leading batch dim (numpy) ->
        ``waypoints`` (B, Q, 3), ``valid`` (B, Q) and ``motion_prob`` (B, Q, 2) or None, numpy."""
        images, target, geo = (np.asarray(batch[k]) for k in ("images", "target", "bev_index"))
        ego = np.asarray(batch["ego"], dtype=np.float32) if self.cfg.data.ego_inputs else None
        target = target.astype(np.float32)
        n = len(target)
        memory = []
        for i in range(n):
            enc = self.encoder(geo[i])
            feed = {"images": images[i:i + 1], "target": target[i:i + 1],
                    "ego": None if ego is None else ego[i:i + 1]}
            memory.append(enc.run(None, {x.name: feed[x.name] for x in enc.get_inputs()})[0])
        dec, b = self.decoder(n), padded(n)
        memory, target = np.concatenate(memory), np.concatenate([target, np.zeros((b - n, 3), np.float32)])
        feed = {"memory": np.concatenate([memory, np.zeros((b - n,) + memory.shape[1:], np.float32)]),
                "target": target}
        out = [o[:n] for o in dec.run(None, {i.name: feed[i.name] for i in dec.get_inputs()})]  # an unread target is no input
        return out[0], out[1], (out[2] if len(out) > 2 else None)
