"""Baselines in the same code and data path (the factory is :func:`model.nets.build_model`).

* ParkingE2E-style — :class:`model.nets.yukui.YukuiPlanner` with ``target_encoding="bev"`` (the target as a
  Gaussian BEV heatmap added to the lifted BEV features), one trajectory branch, x / y tokens, no motion
  branch (config variant ``parking_e2e`` = ablation ``set1``).
* TransFuser-style — :class:`TransFuserPlanner`: the same perception trunk (vision-only, the four cameras,
  as the paper's modified TransFuser), global-average-pooled BEV tokens -> the GRU's initial hidden state
  (TransFuser: hidden 64); at each of the Q steps the GRU is fed the current waypoint and the target's 2D
  coordinates and predicts a position increment. Trained with L1 on the waypoints; no heading, no motion.
"""

from __future__ import annotations

import torch
from torch import nn

from model.configs import ExperimentConfig
from model.nets.yukui import PerceptionTrunk

COORD_SCALE = 10.0  # metres per unit of the GRU's inputs and outputs


class TransFuserPlanner(nn.Module):
    def __init__(self, cfg: ExperimentConfig):
        super().__init__()
        m = cfg.model
        self.cfg, self.q = cfg, cfg.data.horizon
        self.predicts_heading, self.has_motion = False, False
        self.trunk = PerceptionTrunk(cfg, target_heatmap=False)
        self.init_h = nn.Sequential(nn.Linear(m.d_model, m.d_model), nn.ReLU(inplace=True),
                                    nn.Linear(m.d_model, m.gru_hidden))
        self.gru = nn.GRUCell(4, m.gru_hidden)
        self.delta = nn.Linear(m.gru_hidden, 2)

    def _decode(self, batch: dict) -> tuple[torch.Tensor, torch.Tensor]:
        tokens, depth_logits = self.trunk(batch)
        h = self.init_h(tokens.mean(1))
        goal = batch["target"][:, :2] / COORD_SCALE
        x = goal.new_zeros(goal.shape)
        out = []
        for _ in range(self.q):
            h = self.gru(torch.cat([x, goal], 1), h)
            x = x + self.delta(h)
            out.append(x)
        return torch.stack(out, 1) * COORD_SCALE, depth_logits  # (B, Q, 2) metres

    def forward(self, batch: dict, p_teacher: float = 1.0, generator: torch.Generator | None = None) -> dict:
        """Returns ``xy`` (B, Q, 2) metres and ``depth_logits``. (No teacher forcing: p_teacher is unused.)"""
        xy, depth_logits = self._decode(batch)
        return {"xy": xy, "depth_logits": depth_logits}

    @torch.no_grad()
    def predict(self, batch: dict) -> dict:
        xy, _ = self._decode(batch)
        yaw = torch.full(xy.shape[:2], float("nan"), device=xy.device)
        valid = torch.ones(xy.shape[:2], dtype=torch.bool, device=xy.device)
        return {"waypoints": torch.cat([xy, yaw[..., None]], -1), "valid": valid, "motion_prob": None}

