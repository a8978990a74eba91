"""E_theta: camera + LiDAR fusion into the BEV state B0 (a token grid over the LiDAR range)."""

from __future__ import annotations

from typing import Dict, Tuple

import torch
import torch.nn.functional as F
from torch import nn

from cophy_agent.config import CoPhyConfig
from cophy_agent.model.backbones import feature_channels, make_backbone
from cophy_agent.model.cognition import mlp


def cpu_autocast_enabled() -> bool:
    """Whether CPU autocast is on (``torch.is_autocast_enabled("cpu")`` from torch 2.4, the older call before)."""
    try:
        return torch.is_autocast_enabled("cpu")
    except TypeError:  # torch < 2.4: no device argument
        return torch.is_autocast_cpu_enabled()


class TransformerEncoder(nn.TransformerEncoder):
    """``nn.TransformerEncoder`` that runs in fp32 in eval mode under CPU autocast: torch 2.0 (NAVSIM's pin) takes
    its fused inference path there without checking CPU autocast and fails on bf16 inputs against fp32 weights
    ("expected scalar type BFloat16 but found Float"); newer torch skips that path under autocast itself."""

    def forward(self, src: torch.Tensor, *args, **kwargs) -> torch.Tensor:
        if not self.training and src.device.type == "cpu" and cpu_autocast_enabled():
            with torch.autocast("cpu", enabled=False):
                return super().forward(src.float(), *args, **kwargs)
        return super().forward(src, *args, **kwargs)


def transformer_encoder(cfg: CoPhyConfig, layers: int) -> nn.TransformerEncoder:
    layer = nn.TransformerEncoderLayer(
        cfg.d_model, cfg.num_heads, cfg.ffn_dim, cfg.dropout, batch_first=True, norm_first=True
    )
    return TransformerEncoder(layer, layers, enable_nested_tensor=False)


class BEVEncoder(nn.Module):
    """TransFuser-style fusion: both backbones' stride-32 maps become tokens; a transformer mixes them with a
    status token.  Output: B0 (B, G*G, d) over the LiDAR grid (row = x from ``lidar_min_x``, col = y from
    ``lidar_min_y``) and the status token (B, d).  Without LiDAR, G*G learned BEV queries take the LiDAR tokens'
    place."""

    def __init__(self, cfg: CoPhyConfig):
        super().__init__()
        self.cfg = cfg
        d = cfg.d_model
        g = cfg.bev_grid
        if cfg.use_camera:
            self.image_backbone = make_backbone(
                cfg.image_backbone, 3, cfg.backbone_pretrained, cfg.backbone_weights_dir
            )
            self.image_proj = nn.Conv2d(feature_channels(self.image_backbone), d, 1)
            n_img = cfg.image_token_grid[0] * cfg.image_token_grid[1]
            self.image_pos = nn.Parameter(torch.randn(1, n_img, d) * 0.02)
        if cfg.use_lidar:
            self.lidar_backbone = make_backbone(
                cfg.lidar_backbone, cfg.lidar_history_frames, cfg.backbone_pretrained, cfg.backbone_weights_dir
            )
            self.lidar_proj = nn.Conv2d(feature_channels(self.lidar_backbone), d, 1)
        else:
            self.bev_queries = nn.Parameter(torch.randn(1, g * g, d) * 0.02)
        self.bev_pos = nn.Parameter(torch.randn(1, g * g, d) * 0.02)
        self.status_proj = mlp([cfg.status_dim, d, d])
        self.fusion = transformer_encoder(cfg, cfg.fusion_layers)
        self.norm = nn.LayerNorm(d)

    def forward(self, features: Dict[str, torch.Tensor]) -> Tuple[torch.Tensor, torch.Tensor]:
        cfg = self.cfg
        status = features["status_feature"]  # (B, 8)
        b = status.shape[0]
        g = cfg.bev_grid
        tokens = []
        if cfg.use_lidar:
            lidar = self.lidar_backbone.forward_features(features["lidar_feature"])  # (B, C, 8, 8)
            lidar = F.adaptive_avg_pool2d(self.lidar_proj(lidar), (g, g))
            bev = lidar.flatten(2).transpose(1, 2)  # (B, G*G, d)
        else:
            bev = self.bev_queries.expand(b, -1, -1)
        tokens.append(bev + self.bev_pos)
        if cfg.use_camera:
            image = features["camera_feature"]  # (B, 3, 256, 1024)
            if cfg.image_downsample > 1:
                image = F.avg_pool2d(image, cfg.image_downsample)
            img = self.image_proj(self.image_backbone.forward_features(image))
            img = F.adaptive_avg_pool2d(img, cfg.image_token_grid).flatten(2).transpose(1, 2)  # (B, Ti, d)
            tokens.append(img + self.image_pos)
        tokens.append(self.status_proj(status)[:, None])  # (B, 1, d)
        out = self.norm(self.fusion(torch.cat(tokens, dim=1)))
        return out[:, : g * g], out[:, -1]  # B0 (B, G*G, d), status token (B, d)
