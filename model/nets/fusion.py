"""Target encodings and the cross-domain target fusion.

* :func:`fourier_encode` — the paper's Fourier mapping: p' = pi / C_max * (x, y),
  gamma(v) = [sin(2^0 v), cos(2^0 v), ..., sin(2^(L-1) v), cos(2^(L-1) v)],
  t_enc = [x', y', gamma(x'), gamma(y'), sin(theta), cos(theta)]  (2 + 4L + 2 values; 52 for L = 12).
* :class:`TargetHeatmap` — the BEV pseudo-image alternative (ParkingE2E-style, ablation sets 1-4): a Gaussian
  at the target position on the lifted BEV grid, with channels [g, g sin(theta), g cos(theta)], projected by a
  convolution and *added* to the BEV features.
* :class:`TargetFusion` — learnable H x W spatial queries s_j plus the projected target t_global
  (q_j = s_j + t_global; Fourier mode only), a transformer decoder over the flattened BEV features with a
  learnable positional embedding as key / value; output F_enhanced (B, H*W, d).
* :class:`EgoEncoding` — the closed-loop option ``DataConfig.ego_inputs``: the ego speed and gear
  (``model.data.features.ego_features``, (B, 3)) through a small MLP to (B, d), added to every BEV token
  before the target fusion (so every planner kind sees it the same way).
"""

from __future__ import annotations

import math

import torch
from torch import nn

from model.configs import BEVConfig, ModelConfig
from model.data.features import bev_cell_centres
from model.nets.layers import Decoder, sincos_2d


def fourier_dim(L: int) -> int:
    return 2 + 4 * L + 2


def fourier_encode(target: torch.Tensor, L: int, c_max: float) -> torch.Tensor:
    """target (B, 3) x, y [m], theta [rad] -> (B, 2 + 4L + 2)."""
    p = target[:, :2] * (math.pi / c_max)  # (B, 2)
    freq = 2.0 ** torch.arange(L, device=target.device, dtype=target.dtype)  # (L,)
    a = p[:, :, None] * freq  # (B, 2, L)
    gamma = torch.stack([a.sin(), a.cos()], -1).flatten(2)  # (B, 2, 2L): sin, cos interleaved per frequency
    th = target[:, 2:3]
    return torch.cat([p, gamma[:, 0], gamma[:, 1], th.sin(), th.cos()], 1)


class TargetHeatmap(nn.Module):
    """Target pose (B, 3) -> (B, C, S, S) features to add to the lifted BEV."""

    def __init__(self, bev: BEVConfig, channels: int, sigma: float):
        super().__init__()
        self.sigma = sigma
        self.register_buffer("centres", torch.from_numpy(bev_cell_centres(bev)).float(), persistent=False)
        self.proj = nn.Sequential(nn.Conv2d(3, channels, 3, padding=1), nn.ReLU(inplace=True),
                                  nn.Conv2d(channels, channels, 3, padding=1))

    def render(self, target: torch.Tensor) -> torch.Tensor:
        d2 = ((self.centres[None] - target[:, None, None, :2]) ** 2).sum(-1)  # (B, S, S)
        g = torch.exp(-0.5 * d2 / self.sigma ** 2)
        th = target[:, 2, None, None]
        return torch.stack([g, g * th.sin(), g * th.cos()], 1)

    def forward(self, target: torch.Tensor) -> torch.Tensor:
        return self.proj(self.render(target))


class EgoEncoding(nn.Module):
    """ego (B, 3) [speed m/s, D, R] -> (B, d)."""

    def __init__(self, d: int):
        super().__init__()
        from model.data.features import EGO_DIM

        self.mlp = nn.Sequential(nn.Linear(EGO_DIM, d), nn.GELU(), nn.Linear(d, d))

    def forward(self, ego: torch.Tensor) -> torch.Tensor:
        return self.mlp(ego)


class TargetFusion(nn.Module):
    def __init__(self, bev: BEVConfig, m: ModelConfig):
        super().__init__()
        h, w = bev.tokens_hw
        d = m.d_model
        self.fourier = m.target_encoding == "fourier"
        self.L, self.c_max = m.fourier_L, max(bev.x_range, bev.y_range)
        self.queries = nn.Parameter(torch.randn(h * w, d) * 0.02)
        self.pos = nn.Parameter(sincos_2d(h, w, d) * 0.1)
        if self.fourier:
            self.project = nn.Sequential(nn.Linear(fourier_dim(m.fourier_L), d), nn.GELU(), nn.Linear(d, d))
        self.decoder = Decoder(m.fusion_layers, d, m.n_heads, m.ff_mult, m.dropout)

    def forward(self, bev_tokens: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
        """bev_tokens (B, H*W, d), target (B, 3) -> F_enhanced (B, H*W, d)."""
        q = self.queries[None].expand(bev_tokens.shape[0], -1, -1)
        if self.fourier:
            q = q + self.project(fourier_encode(target, self.L, self.c_max))[:, None]
        return self.decoder(q, bev_tokens + self.pos[None])
