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
        self.head = mlp([self.feature_dim, cfg.d_model, 1])

    def features(
        self,
        maps: torch.Tensor,
        egos: torch.Tensor,
        status: torch.Tensor,
        e0: torch.Tensor,
        kinematic_offset: Optional[torch.Tensor] = None,
    ) -> torch.Tensor:
        """What the score's MLP reads, per candidate: (B, N, F), F = ``feature_dim``."""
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
        return torch.cat(parts, dim=-1).reshape(b, n, -1)

    @property
    def feature_dim(self) -> int:
        """F, the width of ``features``."""
        extra = self.cfg.d_model if self.cfg.score_kinematic_offset else 0
        return self.cfg.score_channels + (self.cfg.wm_steps + 2) * self.cfg.d_model + extra

    def score(self, features: torch.Tensor) -> torch.Tensor:
        """Features (B, N, F) -> logits (B, N)."""
        return self.head(features).squeeze(-1)

    def forward(self, *inputs, **named) -> torch.Tensor:
        """Logits (B, N) of ``features(maps, egos, status, e0, kinematic_offset=None)``."""
        return self.score(self.features(*inputs, **named))


class CollisionProbe(nn.Module):
    """``collision_probe`` (not in the paper): a measurement of what the imagined states know.  The physical
    score's features of each rolled-out candidate (B, R, F), which read its imagined states B_1..B_K and e_0..e_K,
    detached, -> the logit (B, R) that its footprint meets an obstacle on the ground-truth maps (R_NC = 0),
    trained by L_coll (binary cross-entropy).  No gradient reaches the planner and selection does not read it:
    ``eval.imagination`` reports its AUROC beside the decoded maps' collision score (docs/results.md)."""

    def __init__(self, cfg: CoPhyConfig, feature_dim: int):
        super().__init__()
        self.head = mlp([feature_dim, cfg.d_model, 1])
        self.generator = torch.Generator().manual_seed(0)  # L_coll's candidates; not the global RNG

    def forward(self, features: torch.Tensor) -> torch.Tensor:
        return self.head(features).squeeze(-1)  # (B, R)

    def draw(self, shape: torch.Size, k: int) -> torch.Tensor:
        """``k`` distinct places (B, k) in a rollout of ``shape`` (B, R), uniform, from the probe's own generator."""
        b, r = shape
        return torch.rand(b, r, generator=self.generator).argsort(dim=1)[:, : min(k, r)]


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
