"""The decoder skip's motion (``decoder_skip_motion``): each cell's velocity from two LiDAR sweeps, and the splat
that moves the skip by it to each imagined step."""

from __future__ import annotations

from functools import partial

import torch
import torch.nn.functional as F
from torch import nn

from cophy_agent.config import CoPhyConfig
from cophy_agent.data.features import status_velocity

MOTION_SPEED_SCALE = 10.0  # m/s: the head's raw output times this is a velocity correction
CONTEXT_CHANNELS = 4  # SkipMotion.context: x, y, ego vx, vy
MATCH_CHANNELS = 4  # SkipMotion.matched_velocity: vx, vy (over MOTION_SPEED_SCALE), match score, stay score
SEARCH_CELLS = 8  # the match's reach between two sweeps (0.5 s): +-8 cells of 1 m, 16 m/s on each axis
MATCH_PATCH = 5  # cells: a blob is matched by its whole 5 x 5 neighbourhood, not point by point
MOVE_PENALTY = 1e-3  # match score per cell of offset: of two equal matches, the shorter move
# a cell moves only where the older sweep explains under this share of its patch's points in place: static
# structure re-sampled by a moving LiDAR (median 1.0, 10 % under 0.75) stays, moving agents (median 0.25) move
MATCH_STAY_MAX = 0.5


class SkipMotion(nn.Module):
    """Skip features (B, c, R, C), the LiDAR histograms (B, F >= 2, 4R, 4C) and the ego status (B, 8) -> each
    cell's displacement (B, K, 2, R, C) (m, x along rows, y along cols) at t_1 .. t_K, at constant velocity.

    A convolution stack alone learnt nothing in 200 steps (docs/results.md): it must find, for a cell that has
    points now, where the previous sweep had them.  So the velocity starts from that match, found the way
    block-matching optical flow finds it (``matched_velocity``), and a small head (dilated convolutions, a
    receptive field of 31 cells, zero at initialisation) corrects it from the skip features, the match, the
    cell's position and the ego velocity."""

    def __init__(self, cfg: CoPhyConfig):
        super().__init__()
        self.cfg = cfg
        c = cfg.decoder_skip_channels
        layers, ch = [], c + CONTEXT_CHANNELS + MATCH_CHANNELS
        for dilation in (1, 2, 4, 8):
            layers += [nn.Conv2d(ch, c, 3, padding=dilation, dilation=dilation), nn.BatchNorm2d(c), nn.ReLU(True)]
            ch = c
        layers.append(nn.Conv2d(c, 2, 1))
        nn.init.zeros_(layers[-1].weight)  # the match alone until L_motion says otherwise
        nn.init.zeros_(layers[-1].bias)
        self.head = nn.Sequential(*layers)
        self.register_buffer("step_times", torch.tensor(cfg.wm_step_times), persistent=False)
        k = 2 * SEARCH_CELLS + 1
        grid = torch.meshgrid(torch.arange(k) - SEARCH_CELLS, torch.arange(k) - SEARCH_CELLS, indexing="ij")
        self.register_buffer("offsets", torch.stack(grid, -1).reshape(-1, 2).float(), persistent=False)  # (k*k, 2)

    @staticmethod
    def context(status: torch.Tensor, skip: torch.Tensor) -> torch.Tensor:
        """What a convolution cannot see by itself, per cell (B, 4, R, C): the cell's position (x, y over the
        grid's half-size: where a cell is says which lane and which way it drives) and the ego velocity (vx, vy
        over MOTION_SPEED_SCALE, from ``status_feature`` (B, 8): agents ahead drive about as fast as the ego)."""
        b, _, rows, cols = skip.shape
        xs = torch.linspace(-1.0, 1.0, rows, device=skip.device, dtype=skip.dtype)
        ys = torch.linspace(-1.0, 1.0, cols, device=skip.device, dtype=skip.dtype)
        grid = torch.stack(torch.meshgrid(xs, ys, indexing="ij"))[None].expand(b, -1, -1, -1)  # (B, 2, R, C)
        velocity = status_velocity(status).to(skip.dtype) / MOTION_SPEED_SCALE  # (B, 2)
        return torch.cat([grid, velocity[:, :, None, None].expand(-1, -1, rows, cols)], dim=1)

    @torch.no_grad()
    def matched_velocity(self, lidar: torch.Tensor, rows: int, cols: int) -> torch.Tensor:
        """Block matching between the current sweep and the one before it (histograms (B, F >= 2, H, W), the
        older one already in the current ego frame): for each cell with a point now, the offset within
        +-SEARCH_CELLS where the previous sweep's occupancy best overlaps the current one over a
        MATCH_PATCH x MATCH_PATCH neighbourhood (ties to the smallest move), over the sweeps' interval ->
        (B, 4, R, C): vx, vy (m/s; 0 where the cell's patch matches in place, stay >= MATCH_STAY_MAX), the
        match score (the share of the patch's points now that the older sweep has at the offset, 1 a perfect
        match) and the stay score (the same at offset 0); 0 at empty cells."""
        occupancy = (F.adaptive_max_pool2d(lidar[:, :2].float(), (rows, cols)) > 0).float()  # (B, 2, R, C)
        k = 2 * SEARCH_CELLS + 1
        back = F.unfold(occupancy[:, 1:2], k, padding=SEARCH_CELLS).view(-1, k * k, rows, cols)  # (B, k*k, R, C)
        pool = partial(F.avg_pool2d, kernel_size=MATCH_PATCH, stride=1, padding=MATCH_PATCH // 2)
        overlap = pool(occupancy[:, :1] * back) / pool(occupancy[:, :1]).clamp_min(1e-6)  # share of the points now
        ranked = overlap - MOVE_PENALTY * self.offsets.norm(dim=1).view(1, -1, 1, 1)
        score, best = ranked.max(dim=1)  # (B, R, C)
        stay = overlap[:, (k * k) // 2]  # (B, R, C): the overlap at offset 0
        offset = self.offsets[best].permute(0, 3, 1, 2)  # (B, 2, R, C): where the cell was one sweep ago
        moves = occupancy[:, :1] * (stay < MATCH_STAY_MAX)[:, None]  # staying put does not explain it
        velocity = -offset * (self.cfg.motion_cell_size / self.cfg.interval_length) * moves  # (B, 2, R, C) m/s
        now = occupancy[:, :1]
        return torch.cat([velocity, score[:, None].clamp_min(0.0) * now, stay[:, None] * now], dim=1)

    def forward(self, skip: torch.Tensor, lidar: torch.Tensor, status: torch.Tensor) -> torch.Tensor:
        rows, cols = skip.shape[-2:]
        match = self.matched_velocity(lidar, rows, cols).to(skip.dtype)  # (B, 4, R, C)
        scaled = torch.cat([match[:, :2] / MOTION_SPEED_SCALE, match[:, 2:]], dim=1)  # (B, 4, R, C)
        correction = self.head(torch.cat([skip, self.context(status, skip), scaled], dim=1)) * MOTION_SPEED_SCALE
        velocity = match[:, :2] + correction  # (B, 2, R, C) m/s
        return velocity[:, None] * self.step_times.to(velocity.dtype).view(1, -1, 1, 1, 1)  # (B, K, 2, R, C) m


def forward_splat(features: torch.Tensor, displacement: torch.Tensor, cell_size: float) -> torch.Tensor:
    """Move every cell of ``features`` (B, c, R, C) by ``displacement`` (B, K, 2, R, C) (x along rows, y along
    cols, metres) to its nearest cell, summing where cells meet and dropping those that leave the grid ->
    (B, K, c, R, C).  The features carry the gradient; the displacement (trained by L_motion) does not."""
    b, c, rows, cols = features.shape
    k = displacement.shape[1]
    r = torch.arange(rows, device=features.device).view(1, 1, rows, 1)
    q = torch.arange(cols, device=features.device).view(1, 1, 1, cols)
    shift = torch.round(displacement.detach().float() / cell_size).long()  # (B, K, 2, R, C) in cells
    tr, tq = r + shift[:, :, 0], q + shift[:, :, 1]  # (B, K, R, C)
    inside = (tr >= 0) & (tr < rows) & (tq >= 0) & (tq < cols)
    index = (tr.clamp(0, rows - 1) * cols + tq.clamp(0, cols - 1)).flatten(2)  # (B, K, R*C)
    source = features.flatten(2)[:, None] * inside.flatten(2)[:, :, None].to(features.dtype)  # (B, K, c, R*C)
    out = torch.zeros_like(source).scatter_add_(3, index[:, :, None].expand(-1, -1, c, -1), source)
    return out.view(b, k, c, rows, cols)
