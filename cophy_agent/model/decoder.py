"""The spatial decoder: BEV tokens -> BEV semantic logits (classes, 128, 256), shared by B0 and every B_k."""

from __future__ import annotations

import torch
from torch import nn

from cophy_agent.config import CoPhyConfig


class SpatialDecoder(nn.Module):
    """Takes the forward half of the token grid (rows of x >= 0) and upsamples it x2 per stage to the BEV map."""

    def __init__(self, cfg: CoPhyConfig):
        super().__init__()
        self.cfg = cfg
        layers, ch = [], cfg.d_model
        for out_ch in cfg.decoder_channels:
            layers += [
                nn.Upsample(scale_factor=2, mode="bilinear", align_corners=False),
                nn.Conv2d(ch, out_ch, 3, padding=1),
                nn.BatchNorm2d(out_ch),
                nn.ReLU(inplace=True),
            ]
            ch = out_ch
        layers.append(nn.Conv2d(ch, cfg.num_bev_classes, 1))
        self.net = nn.Sequential(*layers)

    def forward(self, tokens: torch.Tensor) -> torch.Tensor:
        """tokens (B', G*G, d) -> logits (B', classes, 128, 256)."""
        g = self.cfg.bev_grid
        grid = tokens.transpose(1, 2).reshape(tokens.shape[0], -1, g, g)  # (B', d, G rows = x, G cols = y)
        return self.net(grid[:, :, g // 2 :])  # forward half: x in [0, 32) m
