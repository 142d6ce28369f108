"""SunnyParking: LSS BEV perception, target fusion and the YUKUI planner (trajectory + motion branches).

The same class with other flags gives the ParkingE2E-style planner and the paper's ablation sets:
``target_encoding`` fourier / bev, ``predict_heading`` (Traj_ext), ``motion_branch``.

Trajectory branch: an autoregressive transformer decoder over waypoint steps. Step b's input is the sum
of the embeddings of waypoint b's tokens (x, y[, theta]; BOS at step 0) plus a step embedding; it
cross-attends to F_enhanced and its output predicts waypoint b+1's tokens through one head per component
(N_u value bins + BOS / EOS / PAD). Motion branch: Q learnable motion queries cross-attend to the
trajectory branch's Q hidden states (stage 1), then a lighter decoder attends to F_enhanced (stage 2);
a head gives forward / backward logits per waypoint.

Batch keys used (see ``model.data.features`` / ``model.data.dataset``): images, bev_index, target (and ego with
``DataConfig.ego_inputs``); for training also
waypoints (B, Q, 3), valid (B, Q), motion (B, Q).
"""

from __future__ import annotations

import math

import torch
from torch import nn

from model.configs import ExperimentConfig
from model.nets.bev import BEVEncoder, LiftSplat
from model.nets.fusion import EgoEncoding, TargetFusion, TargetHeatmap
from model.nets.layers import Decoder, linear
from model.nets.tokens import bin_values, deserialize_waypoints, ranges, serialize_waypoints


def _frame_parts(frame: torch.Tensor):
    """cos, sin, x, y, theta of ``frame`` (B, 3) or (B, Q, 3), each shaped to broadcast over (B, Q)."""
    f = frame[:, None] if frame.dim() == 2 else frame
    return f[..., 2].cos(), f[..., 2].sin(), f[..., 0], f[..., 1], f[..., 2]


def to_frame(wp: torch.Tensor, frame: torch.Tensor) -> torch.Tensor:
    """Poses ``wp`` (B, Q, 3) (x, y [m], theta [rad]) in ``base_link`` -> in the frame of the pose ``frame``
    given in ``base_link``: one frame per sample (B, 3) or one per waypoint (B, Q, 3); theta wrapped to
    [-pi, pi) (NaN stays NaN)."""
    c, s, fx, fy, fth = _frame_parts(frame)
    dx, dy = wp[..., 0] - fx, wp[..., 1] - fy
    th = torch.remainder(wp[..., 2] - fth + math.pi, 2 * math.pi) - math.pi
    return torch.stack([c * dx + s * dy, -s * dx + c * dy, th], -1)


def from_frame(wp: torch.Tensor, frame: torch.Tensor) -> torch.Tensor:
    """The inverse of :func:`to_frame`: poses in the frame(s) ``frame`` (B, 3) or (B, Q, 3) -> in ``base_link``."""
    c, s, fx, fy, fth = _frame_parts(frame)
    x = fx + c * wp[..., 0] - s * wp[..., 1]
    y = fy + s * wp[..., 0] + c * wp[..., 1]
    th = torch.remainder(wp[..., 2] + fth + math.pi, 2 * math.pi) - math.pi
    return torch.stack([x, y, th], -1)


def token_frames(output_frame: str, target: torch.Tensor, horizon: int) -> torch.Tensor | None:
    """The frame(s) the trajectory tokens are in, given the target (B, 3) in ``base_link``
    (``ModelConfig.output_frame``): None for ``base_link``; the target (B, 3) for ``target``; for ``blend``
    one frame per waypoint (B, Q, 3), waypoint i's the target's pose scaled by (i + 1) / Q -- the first
    waypoint's frame 1/Q of the way from the car to the target, the last one's the target itself."""
    if output_frame == "base_link":
        return None
    if output_frame == "target":
        return target
    w = torch.arange(1, horizon + 1, dtype=target.dtype, device=target.device) / horizon
    return target[:, None, :] * w[None, :, None]


class PerceptionTrunk(nn.Module):
    """images + geometry (+ target heatmap in BEV mode, + ego speed and gear with ``ego_inputs``) -> BEV
    tokens (B, H*W, d) and depth logits."""

    def __init__(self, cfg: ExperimentConfig, target_heatmap: bool):
        super().__init__()
        m, bev = cfg.model, cfg.bev
        self.lift = LiftSplat(cfg.data, bev, m)
        self.heatmap = TargetHeatmap(bev, m.img_channels, m.heatmap_sigma) if target_heatmap else None
        self.bev_encoder = BEVEncoder(m.img_channels, m.bev_channels, bev.down)
        self.to_tokens = nn.Linear(m.bev_channels, m.d_model)
        self.ego = EgoEncoding(m.d_model) if cfg.data.ego_inputs else None

    def forward(self, batch: dict) -> tuple[torch.Tensor, torch.Tensor]:
        bev, depth_logits = self.lift(batch["images"], batch["bev_index"])
        if self.heatmap is not None:
            bev = bev + self.heatmap(batch["target"])
        x = self.bev_encoder(bev)  # (B, C, H, W)
        tokens = self.to_tokens(x.flatten(2).transpose(1, 2))
        if self.ego is not None:
            tokens = tokens + self.ego(batch["ego"].to(tokens.dtype))[:, None]
        return tokens, depth_logits


class YukuiPlanner(nn.Module):
    def __init__(self, cfg: ExperimentConfig):
        super().__init__()
        m, t = cfg.model, cfg.tokens
        self.cfg, self.tok = cfg, t
        self.q = cfg.data.horizon
        self.predicts_heading = m.predict_heading
        self.has_motion = m.motion_branch
        self.k = 3 if m.predict_heading else 2
        self.decode = m.decode
        self.output_frame = m.output_frame
        d = m.d_model
        self.trunk = PerceptionTrunk(cfg, target_heatmap=m.target_encoding == "bev")
        self.fusion = TargetFusion(cfg.bev, m)
        # one table / one linear layer for the K components (component k uses rows / outputs k*V .. k*V+V-1)
        self.embed = nn.Embedding(self.k * t.vocab, d)
        self.step_pos = nn.Parameter(torch.randn(self.q + 1, d) * 0.02)
        self.traj = Decoder(m.traj_layers, d, m.n_heads, m.ff_mult, m.dropout)
        self.heads = nn.Linear(d, self.k * t.vocab)
        self.register_buffer("offsets", torch.arange(self.k) * t.vocab, persistent=False)
        rs = ranges(t, self.predicts_heading)
        self.register_buffer("bins", torch.stack([bin_values(r, t.n_bins) for r in rs]), persistent=False)  # (K, N_u)
        if self.has_motion:
            self.motion_queries = nn.Parameter(torch.randn(self.q, d) * 0.02)
            self.motion_fuse = Decoder(m.motion_fuse_layers, d, m.n_heads, m.ff_mult, m.dropout, self_attn=False)
            self.motion_dec = Decoder(m.motion_layers, d, m.n_heads, m.ff_mult, m.dropout)
            self.motion_head = nn.Linear(d, 2)

    # ---------------------------------------------------------------- shared pieces
    def encode(self, batch: dict) -> tuple[torch.Tensor, torch.Tensor]:
        """F_enhanced (B, H*W, d) and depth logits."""
        tokens, depth_logits = self.trunk(batch)
        return self.fusion(tokens, batch["target"]), depth_logits

    def _embed(self, tok: torch.Tensor, start: int) -> torch.Tensor:
        """tok (B, T, K) -> (B, T, d) with the step embeddings of steps start .. start+T-1."""
        e = self.embed(tok + self.offsets).sum(-2)
        return e + self.step_pos[start:start + tok.shape[1]]

    def _logits(self, hidden: torch.Tensor, rowwise: bool = False) -> torch.Tensor:
        return linear(self.heads, hidden, rowwise).unflatten(-1, (self.k, self.tok.vocab))  # (B, T, K, V)

    def _motion(self, traj_hidden: torch.Tensor, memory: torch.Tensor) -> torch.Tensor:
        q = self.motion_queries[None].expand(traj_hidden.shape[0], -1, -1)
        q = self.motion_fuse(q, traj_hidden)
        return self.motion_head(self.motion_dec(q, memory))  # (B, Q, 2)

    def _greedy(self, logits: torch.Tensor) -> torch.Tensor:
        """Greedy tokens (..., K) from logits (..., K, V). Whether the sequence ends is a yes / no decision of
        the x head: EOS when its probability exceeds that of all value bins together (an argmax over 1200
        bins plus EOS would pick EOS whenever the value mass is spread over more than a few bins); otherwise,
        and for the other heads always, a value bin: the most likely one (``decode="argmax"``) or the one
        nearest to the expected value (``decode="mean"``). BOS and PAD are never predicted."""
        n = self.tok.n_bins
        if self.decode == "mean":
            ev = (logits[..., :n].float().softmax(-1) * self.bins).sum(-1)  # (..., K) expected values
            tok = torch.round((ev - self.bins[:, 0]) / (self.bins[:, -1] - self.bins[:, 0]) * (n - 1)).long()
            tok = tok.clamp(0, n - 1)
        else:
            tok = logits[..., :n].argmax(-1)
        end = logits[..., 0, self.tok.eos] > torch.logsumexp(logits[..., 0, :n], -1)
        first = torch.where(end, self.tok.eos, tok[..., 0])  # no in-place write: an exported graph keeps B free
        return torch.cat([first[..., None], tok[..., 1:]], -1)

    # ---------------------------------------------------------------- training
    def forward(self, batch: dict, p_teacher: float = 1.0, generator: torch.Generator | None = None) -> dict:
        """Teacher-forced pass (scheduled sampling when p_teacher < 1). Returns ``token_logits`` (B, Q+1, K, V),
        ``token_targets`` (B, Q+1, K), ``token_waypoints`` (B, Q, 3) (the labels in the tokens' frame,
        ``ModelConfig.output_frame``), ``depth_logits``, and ``motion_logits`` (B, Q, 2) with the motion branch."""
        memory, depth_logits = self.encode(batch)
        wp = batch["waypoints"]
        frames = token_frames(self.output_frame, batch["target"].float(), self.q)
        if frames is not None:
            wp = to_frame(wp.float(), frames)
        inp, tgt = serialize_waypoints(wp, batch["valid"], self.tok, self.predicts_heading)
        if p_teacher < 1.0:
            with torch.no_grad():
                pred = self._greedy(self._logits(self.traj(self._embed(inp, 0), memory, causal=True)))
            r = torch.rand(inp.shape[:2], generator=generator).to(inp.device)
            use_gt = r < p_teacher
            use_gt[:, 0] = True
            mixed = inp.clone()
            mixed[:, 1:] = torch.where(use_gt[:, 1:, None], inp[:, 1:], pred[:, :-1])
            inp = mixed
        hidden = self.traj(self._embed(inp, 0), memory, causal=True)  # (B, Q+1, d)
        out = {"token_logits": self._logits(hidden), "token_targets": tgt, "depth_logits": depth_logits,
               "token_waypoints": wp}
        if self.has_motion:
            out["motion_logits"] = self._motion(hidden[:, : self.q], memory)
        return out

    # ---------------------------------------------------------------- inference
    @torch.no_grad()
    def predict(self, batch: dict) -> dict:
        """Autoregressive greedy decoding. Returns ``waypoints`` (B, Q, 3) (theta NaN without heading),
        ``valid`` (B, Q) (False from the predicted EOS on), ``motion_prob`` (B, Q, 2) forward / backward
        probabilities (None without the motion branch).

        Each sample's outputs are bitwise those it gets alone (B = 1), whatever stands beside it: the
        perception and the motion branch run sample by sample (a convolution's or a small GEMM's kernel
        depends on the batch size), the decoder's steps, the costly part, batched but row-wise
        (:func:`model.nets.layers.linear`)."""
        b = batch["target"].shape[0]
        one = lambda i: {k: v[i:i + 1] if isinstance(v, torch.Tensor) else v for k, v in batch.items()}  # noqa: E731
        memory = torch.cat([self.encode(one(i))[0] for i in range(b)])
        return self.decode_memory(memory, batch["target"])

    @torch.no_grad()
    def decode_memory(self, memory: torch.Tensor, target: torch.Tensor, rowwise: bool = True) -> dict:
        """:meth:`predict` from F_enhanced ``memory`` (B, H*W, d) and the ``target`` (B, 3) on: the greedy
        decoding and the motion branch. With ``rowwise`` (torch's path) the decoder's linear layers run
        row-wise and the motion branch sample by sample, bitwise independent of B; without, each is one
        product over the batch: the form the ONNX export takes (:mod:`model.onnx_runtime`; a batched
        weight is an Expand there, copied B times per layer and step)."""
        b = memory.shape[0]
        caches = self.traj.start(memory, rowwise=rowwise)
        tok = torch.full_like(memory[:, :1, :self.k], self.tok.bos, dtype=torch.long)  # (B, 1, K), B traced
        hidden, toks = [], []
        for step in range(self.q):
            h = self.traj.step(self._embed(tok, step), caches, rowwise=rowwise)  # (B, 1, d)
            tok = self._greedy(self._logits(h, rowwise=rowwise))
            hidden.append(h)
            toks.append(tok)
        wp, valid = deserialize_waypoints(torch.cat(toks, 1), self.tok, self.predicts_heading)
        frames = token_frames(self.output_frame, target.to(wp.dtype), self.q)
        if frames is not None:
            wp = from_frame(wp, frames)
        prob = None
        if self.has_motion:
            hid = torch.cat(hidden, 1)
            if rowwise:
                prob = torch.cat([self._motion(hid[i:i + 1], memory[i:i + 1]) for i in range(b)]).softmax(-1)
            else:
                prob = self._motion(hid, memory).softmax(-1)
        return {"waypoints": wp, "valid": valid, "motion_prob": prob}
