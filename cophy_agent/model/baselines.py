"""Baselines on the same data: constant velocity, an ego-status MLP, a TransFuser-style regression planner."""

from __future__ import annotations

from typing import Dict

import torch
from torch import nn

from cophy_agent.config import CoPhyConfig
from cophy_agent.data.features import status_velocity
from cophy_agent.model.cognition import mlp
from cophy_agent.model.decoder import SpatialDecoder
from cophy_agent.model.encoder import BEVEncoder


def constant_velocity(status: torch.Tensor, cfg: CoPhyConfig) -> torch.Tensor:
    """Poses (B, T, 3) from the current velocity (status_feature[:, 4:6]), heading kept."""
    t = torch.arange(1, cfg.num_poses + 1, device=status.device, dtype=status.dtype) * cfg.interval_length
    v = status_velocity(status)  # (B, 2)
    xy = v[:, None, :] * t[None, :, None]
    return torch.cat([xy, torch.zeros_like(xy[..., :1])], dim=-1)


class EgoStatusMLP(nn.Module):
    """status (B, 8) -> poses (B, T, 3)."""

    def __init__(self, cfg: CoPhyConfig, hidden: int = 256):
        super().__init__()
        self.cfg = cfg
        self.net = mlp([cfg.status_dim, hidden, hidden, 3 * cfg.num_poses])

    def forward(self, features: Dict[str, torch.Tensor]) -> Dict[str, torch.Tensor]:
        scale = features["status_feature"].new_tensor(self.cfg.trajectory_norm)
        traj = self.net(features["status_feature"]).unflatten(-1, (self.cfg.num_poses, 3)) * scale
        return {"trajectory": traj}


class TransFuserStyle(nn.Module):
    """The CoPhy encoder E_theta with a direct regression head and the current-map head; no world model or scores."""

    def __init__(self, cfg: CoPhyConfig):
        super().__init__()
        self.cfg = cfg
        self.encoder = BEVEncoder(cfg)
        self.decoder = SpatialDecoder(cfg)
        self.query = nn.Parameter(torch.randn(1, 1, cfg.d_model) * 0.02)
        self.attn = nn.MultiheadAttention(cfg.d_model, cfg.num_heads, batch_first=True)
        self.head = mlp([2 * cfg.d_model, cfg.d_model, 3 * cfg.num_poses])

    def forward(self, features: Dict[str, torch.Tensor]) -> Dict[str, torch.Tensor]:
        bev, status = self.encoder(features)
        pooled, _ = self.attn(self.query.expand(bev.shape[0], -1, -1), bev, bev)
        scale = bev.new_tensor(self.cfg.trajectory_norm)
        traj = self.head(torch.cat([pooled[:, 0], status], dim=-1)).unflatten(-1, (self.cfg.num_poses, 3)) * scale
        skip = self.decoder.skip_features(features)  # None without decoder_lidar_skip
        return {"trajectory": traj, "bev_semantic_map": self.decoder(bev, skip)}
