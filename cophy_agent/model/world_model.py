"""WM: the auto-regressive world model (B_k, e_k) = WM(B_{k-1}, e_{k-1}, C), per candidate, batched."""

from __future__ import annotations

from typing import Tuple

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

    def forward(self, bev: torch.Tensor, e0: torch.Tensor, c: torch.Tensor) -> Tuple[torch.Tensor, torch.Tensor]:
        """bev (B, L, d) = B0, e0 (B, N, d) = TE(T_hat), c (B, cognitive_dim) -> the rollout: imagined states
        B_1..B_K (B, N, K, L, d) and ego features e_1..e_K (B, N, K, d)."""
        b, n, d = e0.shape
        tokens_per_state = bev.shape[1]  # L
        steps = self.cfg.wm_steps
        c_tok = self.c_proj(c)[:, None, None].expand(b, n, 1, d)  # a view
        # [B_0, e_0, C] per candidate, written once into one (B*N, L+2, d) tensor (no separate expanded copies)
        tokens = torch.cat([bev[:, None].expand(b, n, tokens_per_state, d), e0[:, :, None], c_tok], dim=2)
        tokens = tokens.reshape(b * n, tokens_per_state + 2, d)
        c_rows = tokens[:, tokens_per_state + 1 :]  # (B*N, 1, d)
        outs = []
        for k in range(steps):
            out = self.net(tokens + self.pos + self.step[k])  # (B*N, L+2, d): [B_k, e_k, C']
            outs.append(out[:, : tokens_per_state + 1])
            if k + 1 < steps:
                tokens = torch.cat([outs[-1], c_rows], dim=1)  # [B_k, e_k, C]
        rollout = torch.stack(outs, dim=1).reshape(b, n, steps, tokens_per_state + 1, d)  # (B, N, K, L+1, d)
        return rollout[:, :, :, :tokens_per_state], rollout[:, :, :, tokens_per_state]
