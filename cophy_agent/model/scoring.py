"""The physical score head: conv-compressed {B_k} + {e_k} -> MLP -> one logit per candidate."""

from __future__ import annotations

from typing import Optional

import torch
from torch import nn

from cophy_agent.config import CoPhyConfig
from cophy_agent.model.cognition import mlp


class PhysicalScoreHead(nn.Module):
    """Maps the imagined states B_1..B_K (B, N, K, L, d), the ego features e_0 = TE(T_hat) (B, N, d) and
    e_1..e_K (B, N, K, d) and the
    ego-status token (B, d) to logits (B, N) (softmax over N).  e_0 and the status token let the score check
    a candidate's own kinematics against the current speed and command; with ``score_kinematic_offset`` it
    also reads an embedding of the candidate's offset from the kinematic prior, T_hat - T_kin (B, N, T, 3)."""

    def __init__(self, cfg: CoPhyConfig):
        super().__init__()
        self.cfg = cfg
        c = cfg.score_channels
        self.compress = nn.Sequential(
            nn.Conv2d(cfg.wm_steps * cfg.d_model, c, 1),
            nn.ReLU(inplace=True),
            nn.Conv2d(c, c, 3, stride=2, padding=1),
            nn.ReLU(inplace=True),
            nn.Conv2d(c, c, 3, stride=2, padding=1),
            nn.ReLU(inplace=True),
            nn.AdaptiveAvgPool2d(1),
        )
        self.offset_proj = mlp([3 * cfg.num_poses, cfg.d_model, cfg.d_model]) if cfg.score_kinematic_offset else None
        extra = cfg.d_model if cfg.score_kinematic_offset else 0
        self.head = mlp([c + (cfg.wm_steps + 2) * cfg.d_model + extra, cfg.d_model, 1])

    def forward(
        self,
        maps: torch.Tensor,
        egos: torch.Tensor,
        status: torch.Tensor,
        e0: torch.Tensor,
        kinematic_offset: Optional[torch.Tensor] = None,
    ) -> torch.Tensor:
        b, n, k, tokens, d = maps.shape
        g = self.cfg.bev_grid
        stacked = maps.transpose(2, 3).reshape(b * n, tokens, k * d)  # (B*N, L, K*d): temporal concatenation
        grid = stacked.transpose(1, 2).reshape(b * n, k * d, g, g)
        vec = self.compress(grid).flatten(1)  # (B*N, c)
        ego = torch.cat([e0, egos.flatten(2)], dim=-1).reshape(b * n, -1)  # (B*N, (K+1)*d)
        state = status[:, None].expand(b, n, -1).reshape(b * n, -1)  # (B*N, d)
        parts = [vec, ego, state]
        if self.offset_proj is not None:
            if kinematic_offset is None:
                raise ValueError("score_kinematic_offset is on: pass kinematic_offset = T_hat - T_kin (B, N, T, 3)")
            scale = kinematic_offset.new_tensor(self.cfg.refiner_offset_norm)
            parts.append(self.offset_proj((kinematic_offset / scale).flatten(-2)).reshape(b * n, -1))  # (B*N, d)
        return self.head(torch.cat(parts, dim=-1)).reshape(b, n)


class PreScoreHead(nn.Module):
    """The light pre-score of ``wm_candidates``: each candidate's e_0 = TE(T_hat) (B, N, d), with the ego-status
    token (B, d), attends once to B0's tokens (B, L, d) (a learned position per token), and an MLP of e_0, what it
    found there and (with ``score_kinematic_offset``) its offset from T_kin (B, N, T, 3) gives logits (B, N),
    trained by L_pre to the physical score's target.  It reads no rollout: one attention over L tokens per
    candidate, where the world model runs K steps of a transformer over L + 2 tokens."""

    def __init__(self, cfg: CoPhyConfig):
        super().__init__()
        self.cfg = cfg
        d = cfg.d_model
        self.pos = nn.Parameter(torch.randn(1, cfg.bev_grid**2, d) * 0.02)
        self.norm = nn.LayerNorm(d)
        self.attend = nn.MultiheadAttention(d, cfg.num_heads, batch_first=True)
        extra = 3 * cfg.num_poses if cfg.score_kinematic_offset else 0
        self.head = mlp([2 * d + extra, d, 1])

    def forward(
        self, e0: torch.Tensor, status: torch.Tensor, bev: torch.Tensor, kinematic_offset: Optional[torch.Tensor] = None
    ) -> torch.Tensor:
        query = self.norm(e0 + status[:, None])  # (B, N, d)
        keys = bev + self.pos  # (B, L, d)
        seen, _ = self.attend(query, keys, keys, need_weights=False)  # (B, N, d)
        parts = [e0, seen]
        if kinematic_offset is not None:
            scale = kinematic_offset.new_tensor(self.cfg.refiner_offset_norm)
            parts.append((kinematic_offset / scale).flatten(-2))  # (B, N, 3T)
        return self.head(torch.cat(parts, dim=-1)).squeeze(-1)  # (B, N)
