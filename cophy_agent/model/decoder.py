"""The spatial decoder: BEV tokens -> BEV semantic logits (classes, H, W) (128 x 256 for TransFuser's window), shared
by B0 and every B_k."""

from __future__ import annotations

from typing import Dict, Optional

import torch
from torch import nn

from cophy_agent.config import CoPhyConfig


class SpatialDecoder(nn.Module):
    """Takes the token grid's rows ahead of the ego (x >= 0: half of them for TransFuser's window,
    ``cfg.bev_forward_token_rows``) and upsamples them x2 per stage to the BEV map.

    With ``decoder_lidar_skip`` the scene's LiDAR histogram ahead of the ego (the BEV map's own 0.25 m grid) also
    enters, through a small stride-4 conv stem added after the stage of that resolution: an 8 m token cannot place a
    4.5 x 2 m vehicle under a footprint, the histogram can.  The skip is per scene (the same for B0 and for every
    candidate's B_k); the world model's tokens still say what moves where and where the ego box goes."""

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
        self.skip_stage: Optional[int] = None
        if cfg.decoder_lidar_skip:
            c = cfg.decoder_skip_channels
            self.skip_stem = nn.Sequential(
                nn.Conv2d(cfg.lidar_history_frames, c, 3, stride=2, padding=1),
                nn.BatchNorm2d(c),
                nn.ReLU(inplace=True),
                nn.Conv2d(c, c, 3, stride=2, padding=1),
                nn.BatchNorm2d(c),
                nn.ReLU(inplace=True),
            )
            self.skip_stage = cfg.decoder_stage_rows.index(cfg.bev_pixel_height // 4)  # the config checks it exists
            self.skip_proj = nn.Conv2d(c, cfg.decoder_channels[self.skip_stage], 1)

    def skip_features(self, features: Dict[str, torch.Tensor]) -> Optional[torch.Tensor]:
        """The per-scene skip (B, c, H/4, W/4) from ``features["lidar_feature"]`` (B, F, 256, 256) (its last H rows,
        x >= 0, are the BEV map's grid), or None without ``decoder_lidar_skip``."""
        if self.skip_stage is None:
            return None
        lidar = features["lidar_feature"]
        ahead = self.cfg.bev_pixel_height  # the config checks these rows are x in [0, lidar_max_x)
        return self.skip_stem(lidar[:, :, -ahead:])  # x >= 0: (B, F, H, W) -> (B, c, H/4, W/4)

    def forward(self, tokens: torch.Tensor, skip: Optional[torch.Tensor] = None) -> torch.Tensor:
        """tokens (B', G*G, d) [, skip (B', c, H/4, W/4) with ``decoder_lidar_skip``] -> logits (B', classes, H, W)."""
        g, ahead = self.cfg.bev_grid, self.cfg.bev_forward_token_rows
        x = tokens.transpose(1, 2).reshape(tokens.shape[0], -1, g, g)[:, :, g - ahead :]  # (B', d, ahead, G): x >= 0
        if self.skip_stage is None:
            return self.net(x)
        if skip is None:
            raise ValueError("decoder_lidar_skip is on: pass skip = SpatialDecoder.skip_features(features)")
        for i in range(len(self.cfg.decoder_channels)):
            x = self.net[4 * i : 4 * i + 4](x)
            if i == self.skip_stage:
                x = x + self.skip_proj(skip)
        return self.net[-1](x)
