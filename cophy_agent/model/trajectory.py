"""TE (trajectory encoder) and the refiner pi_theta: T_hat = T_p + pi_theta(TE(T_p), B0, C)."""

from __future__ import annotations

import torch
from torch import nn

from cophy_agent.config import CoPhyConfig
from cophy_agent.model.cognition import flatten_trajectory, mlp


class TrajectoryEncoder(nn.Module):
    """TE: trajectories (..., T, 3) -> embeddings (..., d)."""

    def __init__(self, cfg: CoPhyConfig):
        super().__init__()
        self.cfg = cfg
        self.net = mlp([3 * cfg.num_poses, cfg.d_model, cfg.d_model])

    def forward(self, traj: torch.Tensor) -> torch.Tensor:
        return self.net(flatten_trajectory(traj, self.cfg))


class Refiner(nn.Module):
    """pi_theta: candidate queries TE(T_p) + C attend to each other and to [B0, status]; an MLP predicts
    offsets (N, T, 3) that are added to the prototypes.  The last layer starts at zero (T_hat = T_p)."""

    def __init__(self, cfg: CoPhyConfig):
        super().__init__()
        self.cfg = cfg
        d = cfg.d_model
        self.c_proj = nn.Linear(cfg.cognitive_dim, d)
        layer = nn.TransformerDecoderLayer(
            d, cfg.num_heads, cfg.ffn_dim, cfg.dropout, batch_first=True, norm_first=True
        )
        self.decoder = nn.TransformerDecoder(layer, cfg.refiner_layers)
        self.head = mlp([d, d, 3 * cfg.num_poses])
        nn.init.zeros_(self.head[-1].weight)
        nn.init.zeros_(self.head[-1].bias)

    def offsets(self, proto_emb: torch.Tensor, memory: torch.Tensor, c: torch.Tensor) -> torch.Tensor:
        """proto_emb (B, N, d), memory (B, M, d), c (B, cognitive_dim) -> offsets (B, N, T, 3) in metres / rad."""
        queries = proto_emb + self.c_proj(c)[:, None]
        out = self.decoder(queries, memory)
        scale = out.new_tensor(self.cfg.trajectory_norm)
        return self.head(out).unflatten(-1, (self.cfg.num_poses, 3)) * scale

    def forward(
        self, prototypes: torch.Tensor, proto_emb: torch.Tensor, memory: torch.Tensor, c: torch.Tensor
    ) -> torch.Tensor:
        return prototypes + self.offsets(proto_emb, memory, c)  # (B, N, T, 3)
