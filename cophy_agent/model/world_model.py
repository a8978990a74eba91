"""WM: the auto-regressive world model (B_k, e_k) = WM(B_{k-1}, e_{k-1}, C), per candidate, batched."""

from __future__ import annotations

from typing import List, Tuple

import torch
from torch import nn

from cophy_agent.config import CoPhyConfig
from cophy_agent.model.encoder import transformer_encoder


class WorldModel(nn.Module):
    """A transformer over [B_{k-1} tokens, e_{k-1}, C] with step embeddings; candidates are folded into the batch."""

    def __init__(self, cfg: CoPhyConfig):
        super().__init__()
        self.cfg = cfg
        d, g = cfg.d_model, cfg.bev_grid
        self.pos = nn.Parameter(torch.randn(1, g * g + 2, d) * 0.02)
        self.step = nn.Parameter(torch.randn(cfg.wm_steps, 1, 1, d) * 0.02)
        self.c_proj = nn.Linear(cfg.cognitive_dim, d)
        self.net = transformer_encoder(cfg, cfg.wm_layers)

    def forward(
        self, bev: torch.Tensor, e0: torch.Tensor, c: torch.Tensor
    ) -> Tuple[List[torch.Tensor], List[torch.Tensor]]:
        """bev (B, T, d) = B0, e0 (B, N, d) = TE(T_hat), c (B, cognitive_dim)
        -> K imagined states (B, N, T, d) and K ego features (B, N, d)."""
        b, n, d = e0.shape
        t = bev.shape[1]
        c_tok = self.c_proj(c)[:, None, None].expand(b, n, 1, d)  # a view
        # [B_0, e_0, C] per candidate, written once into one (B*N, T+2, d) tensor (no separate expanded copies)
        tokens = torch.cat([bev[:, None].expand(b, n, t, d), e0[:, :, None], c_tok], dim=2).reshape(b * n, t + 2, d)
        c_rows = tokens[:, t + 1 :]  # (B*N, 1, d)
        maps, egos = [], []
        for k in range(self.cfg.wm_steps):
            out = self.net(tokens + self.pos + self.step[k])
            state, e = out[:, :t], out[:, t : t + 1]
            maps.append(state.reshape(b, n, t, d))
            egos.append(e.reshape(b, n, d))
            if k + 1 < self.cfg.wm_steps:
                tokens = torch.cat([out[:, : t + 1], c_rows], dim=1)  # [B_k, e_k, C]
        return maps, egos
