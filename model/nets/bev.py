"""LSS-style lift of the surround images to a BEV grid, and the BEV encoder.

Lift (Philion & Fidler, "Lift, Splat, Shoot"; E2E Parking's depth bins 0.5-12.5 m by 0.25 m): for every
feature pixel the depth net gives a distribution over D depth bins (supervised by the rendered depth,
see ``model.training.losses``) and C context features; their outer product is placed at the frustum points, whose
BEV cells come from the calibration (``model.data.features.bev_index``), and summed per cell (splat).

Shapes: images (B, Ncam, 3, H, W) uint8; bev_index (B, Ncam, D, h, w) int (-1 = outside);
lifted BEV (B, C, S, S), rows from +x (front) to -x, columns from +y (left) to -y;
depth logits (B, Ncam, D, h, w).
"""

from __future__ import annotations

import torch
from torch import nn

from model.configs import BEVConfig, DataConfig, ModelConfig
from model.nets.encoders import BasicBlock, ResNetEncoder, conv_bn


class LiftSplat(nn.Module):
    def __init__(self, data: DataConfig, bev: BEVConfig, m: ModelConfig):
        super().__init__()
        self.D, self.C, self.S = data.n_depth_bins, m.img_channels, bev.size
        width = max(m.enc_channels[-1], m.img_channels)
        self.encoder = ResNetEncoder(m.enc_channels, m.enc_blocks, data.feature_stride, width, m.stem_channels)
        self.depthnet = nn.Sequential(conv_bn(width, width, 1), nn.Conv2d(width, self.D + self.C, 1))

    def forward(self, images: torch.Tensor, bev_index: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        b, n = images.shape[:2]
        x = self.encoder(self.encoder.normalize(images.flatten(0, 1)))
        x = self.depthnet(x)  # (B*N, D+C, h, w)
        h, w = x.shape[-2:]
        depth_logits = x[:, : self.D].reshape(b, n, self.D, h, w)
        feat = x[:, self.D:].reshape(b, n, self.C, h, w)
        if bev_index.shape != (b, n, self.D, h, w):
            raise ValueError(f"bev_index {tuple(bev_index.shape)} does not match the frustum {(b, n, self.D, h, w)}")
        return self.splat(depth_logits.softmax(2), feat, bev_index), depth_logits

    def splat(self, prob: torch.Tensor, feat: torch.Tensor, bev_index: torch.Tensor) -> torch.Tensor:
        """Sum-pool prob (B, N, D, h, w) x feat (B, N, C, h, w) into (B, C, S, S) at bev_index.

        Exact and cheaper than materializing the (B, N, D, h, w, C) frustum: per geometry a plan lists the
        distinct (feature pixel, BEV cell) pairs the valid frustum points form; the depth probabilities of a
        pixel's bins that share a cell are summed first, then each pair adds weight x feature to its cell.
        Samples are grouped by geometry (normally the whole batch shares one). The sums are ``scatter_add``s
        (index order, as ``index_add`` sums, the same bits), which ONNX export keeps as summing scatters."""
        b, n, d, h, w = prob.shape
        pf = prob.reshape(b, n * d * h * w)
        ff = feat.permute(0, 1, 3, 4, 2).reshape(b, n * h * w, self.C).to(pf.dtype)  # one dtype under autocast
        idx = bev_index.reshape(b, -1)
        if b == 1 or torch.equal(idx, idx[:1].expand_as(idx)):
            groups = [(slice(None), idx[0])]
        else:
            uniq, inv = torch.unique(idx, dim=0, return_inverse=True)
            groups = [(torch.nonzero(inv == g)[:, 0], uniq[g]) for g in range(len(uniq))]
        out = pf.new_zeros(b, self.S * self.S, self.C)
        for rows, geo in groups:
            valid, inv_u, u_pix, u_cell = self._plan(geo, (n, d, h, w))
            src = pf[rows][:, valid]
            wts = pf.new_zeros(src.shape[0], u_pix.numel()).scatter_add(1, inv_u.expand_as(src), src)
            contrib = wts.unsqueeze(-1) * ff[rows][:, u_pix]  # (Bg, U, C)
            out[rows] = out[rows].scatter_add(1, u_cell[None, :, None].expand_as(contrib), contrib)
        return out.view(b, self.S, self.S, self.C).permute(0, 3, 1, 2)

    def _plan(self, geo: torch.Tensor, shape: tuple) -> tuple:
        key = (geo.device, shape, hash(geo.cpu().numpy().tobytes()))
        plans = self.__dict__.setdefault("_plans", {})
        if key not in plans:
            n, d, h, w = shape
            g = geo.long()
            valid = torch.nonzero(g >= 0)[:, 0]
            pos = valid
            nn_ = pos // (d * h * w)
            pix = nn_ * (h * w) + pos % (h * w)  # feature pixel (camera, r, c) of each valid point
            pair = g[valid] * (n * h * w) + pix
            u, inv_u = torch.unique(pair, return_inverse=True)
            if len(plans) > 8:
                plans.clear()
            plans[key] = (valid, inv_u, u % (n * h * w), u // (n * h * w))
        return plans[key]


class BEVEncoder(nn.Module):
    """(B, Cin, S, S) -> (B, Cout, S/down, S/down): a 3x3 stem (stride 2 when down > 1), strided residual
    blocks for the rest of the downsampling, and one residual block at the output resolution."""

    def __init__(self, cin: int, cout: int, down: int):
        super().__init__()
        layers = [conv_bn(cin, cout, 3, 2 if down > 1 else 1)]
        down //= 2
        while down > 1:
            layers.append(BasicBlock(cout, cout, 2))
            down //= 2
        layers.append(BasicBlock(cout, cout))
        self.net = nn.Sequential(*layers)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.net(x)
