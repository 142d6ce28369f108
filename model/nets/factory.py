"""The model factory: a configuration -> its planner network."""

from __future__ import annotations

from torch import nn

from model.configs import ExperimentConfig
from model.nets.baselines import TransFuserPlanner
from model.nets.yukui import YukuiPlanner


def build_model(cfg: ExperimentConfig) -> nn.Module:
    """The planner network of a configuration (``model.kind``): SunnyParking / ParkingE2E-style
    (:class:`~model.nets.yukui.YukuiPlanner`) or TransFuser-style
    (:class:`~model.nets.baselines.TransFuserPlanner`)."""
    if cfg.model.kind == "transfuser":
        return TransFuserPlanner(cfg)
    return YukuiPlanner(cfg)
