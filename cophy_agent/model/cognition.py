"""Cognition: BE (BEV tokenizer to the cognitive vector) and the cognitive scorer (two MLPs, cosine)."""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from cophy_agent.config import CoPhyConfig


def mlp(dims, act=nn.GELU) -> nn.Sequential:
    """Linear layers with ``act`` between them.  GELU, not ReLU: with the tiny preset's learning rate ReLU
    hidden layers died (the refiner's offset head had no active unit after 3 epochs, so T_hat = T_p)."""
    layers = []
    for i in range(len(dims) - 1):
        layers.append(nn.Linear(dims[i], dims[i + 1]))
        if i < len(dims) - 2:
            layers.append(act())
    return nn.Sequential(*layers)


class BEVTokenizer(nn.Module):
    """BE: attention-pools B0 (B, L, d) with a learned query into c_hat (B, cognitive_dim)."""

    def __init__(self, cfg: CoPhyConfig):
        super().__init__()
        self.query = nn.Parameter(torch.randn(1, 1, cfg.d_model) * 0.02)
        self.attn = nn.MultiheadAttention(cfg.d_model, cfg.num_heads, batch_first=True)
        self.head = mlp([cfg.d_model, cfg.d_model, cfg.cognitive_dim])

    def forward(self, bev: torch.Tensor) -> torch.Tensor:
        pooled, _ = self.attn(self.query.expand(bev.shape[0], -1, -1), bev, bev)
        return self.head(pooled[:, 0])  # (B, cognitive_dim)


def flatten_trajectory(traj: torch.Tensor, cfg: CoPhyConfig) -> torch.Tensor:
    """(..., T, 3) -> (..., 3T), each of x, y, heading divided by ``trajectory_norm``."""
    scale = traj.new_tensor(cfg.trajectory_norm)
    return (traj / scale).flatten(-2)


class CognitiveScorer(nn.Module):
    """s_co = cos(MLP_t(T), MLP_c(C)) for trajectories (B, N, T, 3) and C (B, cognitive_dim) -> (B, N).

    The embeddings are normalised in fp32 whatever autocast gave the MLPs: s_co is compared with the
    selection threshold psi, is the cognitive reward R_co and, over the temperature, the logits of L_co."""

    def __init__(self, cfg: CoPhyConfig):
        super().__init__()
        self.cfg = cfg
        self.mlp_t = mlp([3 * cfg.num_poses, cfg.d_model, cfg.cognitive_proj_dim])
        self.mlp_c = mlp([cfg.cognitive_dim, cfg.d_model, cfg.cognitive_proj_dim])

    def embed_trajectories(self, traj: torch.Tensor) -> torch.Tensor:
        return F.normalize(self.mlp_t(flatten_trajectory(traj, self.cfg)).float(), dim=-1)  # (B, N, P)

    def embed_cognition(self, c: torch.Tensor) -> torch.Tensor:
        return F.normalize(self.mlp_c(c).float(), dim=-1)  # (B, P)

    def forward(self, traj: torch.Tensor, c: torch.Tensor) -> torch.Tensor:
        return (self.embed_trajectories(traj) * self.embed_cognition(c)[:, None]).sum(-1)  # (B, N)
