"""Agent foresight: other agents detected as boxes on the LiDAR, moved by their measured motion to each t_k.

NAVSIM's other agents are replayed from the log: their future does not depend on the ego candidate.  What the
world model's imagined maps lack is where each agent will be (docs/results.md, "The world model's foresight,
measured": with the agents' current boxes and constant velocities the collision AUROC over candidates is 0.98;
frozen where they are now, 0.83).  This module gives that per scene, once for all N candidates:

1. ``AgentDetector``: a CenterNet-style head on the LiDAR histogram (every sweep of ``lidar_feature``):
   per 1 m cell a centre heat map per obstacle class and the box (sub-cell offset, log length / width, the
   box axis as sin 2 theta / cos 2 theta, since a box's front and back look alike);
2. ``match_velocity``: each detected box's motion over the last ``interval_length`` from the previous sweep
   (already moved into the current ego frame): the shift of the box's current points that the previous sweep
   explains best, searched along the box axis (and a little across it; both ways for small boxes); no learnt
   parameter, no motion unless a shift explains clearly more than none does;
3. ``forecast_occupancy``: the boxes moved by velocity x t_k, drawn as soft occupancy (detection confidence)
   per obstacle class on the BEV map's grid, (B, K, C_obs, H, W).

Grids: the LiDAR histogram has rows along x from ``lidar_min_x`` and columns along y from ``lidar_min_y``
(``lidar_pixels_per_meter``); the detector's cells are ``agent_detector_stride`` pixels of it.
"""

from __future__ import annotations

import math
from typing import Dict, Optional

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from cophy_agent.config import CoPhyConfig
from cophy_agent.data.bev import BEVRasterizer

REG_CHANNELS = 6  # offset row / col (cells), log length, log width, sin 2 theta, cos 2 theta
MATCH_WINDOW_HALF = (3.5, 1.75)  # m: match_velocity's least window (a car's, 7 x 3.5 m), half along / across


def _conv(c_in: int, c_out: int, stride: int = 1, dilation: int = 1) -> nn.Sequential:
    return nn.Sequential(
        nn.Conv2d(c_in, c_out, 3, stride=stride, padding=dilation, dilation=dilation, bias=False),
        nn.BatchNorm2d(c_out),
        nn.ReLU(inplace=True),
    )


class AgentDetector(nn.Module):
    """LiDAR histogram (B, F, Hl, Wl) -> centre logits (B, C_obs, h, w) and box regression (B, 6, h, w), with
    h, w = Hl / stride, Wl / stride (``agent_detector_stride``, 4: 1 m cells on the default 0.25 m grid)."""

    def __init__(self, cfg: CoPhyConfig):
        super().__init__()
        self.cfg = cfg
        c = cfg.agent_detector_channels
        stages = int(round(math.log2(cfg.agent_detector_stride)))
        layers, ch = [], cfg.lidar_history_frames
        for i in range(stages):
            layers.append(_conv(ch, c if i == stages - 1 else c // 2, stride=2))
            ch = c if i == stages - 1 else c // 2
        layers += [_conv(c, c, dilation=d) for d in (1, 2, 4, 1)]  # about 15 cells (15 m) of context
        self.body = nn.Sequential(*layers)
        self.heat = nn.Conv2d(c, len(cfg.reward_obstacle_classes), 1)
        self.reg = nn.Conv2d(c, REG_CHANNELS, 1)
        nn.init.constant_(self.heat.bias, -4.0)  # CenterNet's prior: almost every cell is empty

    def forward(self, lidar: torch.Tensor) -> Dict[str, torch.Tensor]:
        x = self.body(lidar)
        return {"agent_heat": self.heat(x), "agent_reg": self.reg(x)}


# ----------------------------------------------------------------------------- targets and loss
def cell_size(cfg: CoPhyConfig) -> float:
    """The detector's cell in metres."""
    return cfg.agent_detector_stride / cfg.lidar_pixels_per_meter


def detector_targets(targets: Dict[str, torch.Tensor], cfg: CoPhyConfig, shape) -> Dict[str, torch.Tensor]:
    """CenterNet targets from ``agent_states`` (B, A, 5) x, y, heading, length, width, ``agent_labels`` (B, A)
    and ``agent_classes`` (B, A) (BEV class ids): ``heat`` (B, C_obs, h, w) Gaussian peaks (1 at each centre
    cell), ``reg`` (B, A, 6), ``cell`` (B, A) flat centre-cell index and ``mask`` (B, A) (a real agent inside the
    grid whose class is an obstacle class)."""
    states, labels, classes = targets["agent_states"], targets["agent_labels"], targets["agent_classes"]
    h, w = shape
    size = cell_size(cfg)
    device = states.device
    row = (states[..., 0] - cfg.lidar_min_x) / size  # (B, A) in cells
    col = (states[..., 1] - cfg.lidar_min_y) / size
    r0, c0 = row.floor(), col.floor()
    ids = torch.tensor([cfg.bev_class_ids[n] for n in cfg.reward_obstacle_classes], device=device)
    match = classes[..., None] == ids  # (B, A, C_obs)
    channel, known = match.float().argmax(-1), match.any(-1)  # (B, A) each
    mask = labels.bool() & known & (r0 >= 0) & (r0 < h) & (c0 >= 0) & (c0 < w)
    # Gaussian peaks: sigma from the box width in cells (a pedestrian ~0.6 cells, a car ~0.7)
    sigma = (0.35 * states[..., 4] / size).clamp(min=0.6)  # (B, A)
    rr = torch.arange(h, device=device, dtype=states.dtype)[:, None]
    cc = torch.arange(w, device=device, dtype=states.dtype)[None]
    d2 = (rr - r0[..., None, None]) ** 2 + (cc - c0[..., None, None]) ** 2  # (B, A, h, w)
    peaks = torch.exp(-d2 / (2 * sigma[..., None, None] ** 2)) * mask[..., None, None]
    one_hot = F.one_hot(channel, len(ids)).to(states.dtype) * mask[..., None]  # (B, A, C_obs)
    heat = torch.einsum("bac,bahw->bachw", one_hot, peaks).amax(dim=1)  # (B, C_obs, h, w)
    theta = states[..., 2]
    reg = torch.stack(
        [
            row - r0,
            col - c0,
            states[..., 3].clamp(min=0.1).log(),
            states[..., 4].clamp(min=0.1).log(),
            torch.sin(2 * theta),
            torch.cos(2 * theta),
        ],
        dim=-1,
    )  # (B, A, 6)
    cell = (r0.clamp(0, h - 1) * w + c0.clamp(0, w - 1)).long()
    return {"heat": heat, "reg": reg, "cell": cell, "mask": mask}


def detector_loss(out: Dict[str, torch.Tensor], targets: Dict[str, torch.Tensor], cfg: CoPhyConfig) -> torch.Tensor:
    """CenterNet's penalty-reduced focal loss on the centre heat map plus L1 on the box at the centre cells,
    each normalised by the number of agents."""
    logits, reg = out["agent_heat"].float(), out["agent_reg"].float()
    t = detector_targets(targets, cfg, logits.shape[-2:])
    heat = t["heat"]
    p = torch.sigmoid(logits).clamp(1e-4, 1 - 1e-4)
    pos = heat >= 1.0 - 1e-6
    pos_loss = -((1 - p) ** 2 * torch.log(p))[pos].sum()
    neg_loss = -((1 - heat) ** 4 * p**2 * torch.log(1 - p))[~pos].sum()
    count = t["mask"].sum().clamp(min=1).float()
    b = reg.shape[0]
    picked = reg.flatten(2).gather(2, t["cell"][:, None].expand(b, REG_CHANNELS, -1)).transpose(1, 2)  # (B, A, 6)
    box = (F.l1_loss(picked, t["reg"], reduction="none").sum(-1) * t["mask"]).sum()
    return (pos_loss + neg_loss + box) / count


# ----------------------------------------------------------------------------- decoding
def decode_boxes(out: Dict[str, torch.Tensor], cfg: CoPhyConfig) -> Dict[str, torch.Tensor]:
    """The ``max_agents`` strongest local peaks of the heat maps as ``agent_boxes`` (B, M, 5) x, y, theta, length,
    width (metres, ego frame), ``agent_scores`` (B, M) in [0, 1] and ``agent_class_index`` (B, M) into
    ``reward_obstacle_classes``."""
    heat = torch.sigmoid(out["agent_heat"].float())  # (B, C_obs, h, w)
    b, c, h, w = heat.shape
    peaks = heat * (F.max_pool2d(heat, 3, 1, 1) == heat)  # non-maximum suppression over 3 x 3 cells
    scores, flat = peaks.flatten(1).topk(min(cfg.max_agents, c * h * w), dim=1)  # (B, M)
    class_index, cell = flat // (h * w), flat % (h * w)
    reg = out["agent_reg"].float().flatten(2).gather(2, cell[:, None].expand(b, REG_CHANNELS, -1))  # (B, 6, M)
    size = cell_size(cfg)
    x = cfg.lidar_min_x + ((cell // w).float() + reg[:, 0]) * size
    y = cfg.lidar_min_y + ((cell % w).float() + reg[:, 1]) * size
    theta = 0.5 * torch.atan2(reg[:, 4], reg[:, 5])
    boxes = torch.stack([x, y, theta, reg[:, 2].clamp(max=3.0).exp(), reg[:, 3].clamp(max=2.0).exp()], dim=-1)
    return {"agent_boxes": boxes, "agent_scores": scores, "agent_class_index": class_index}


# ----------------------------------------------------------------------------- motion
def box_frame_points(boxes: torch.Tensor, along: torch.Tensor, across: torch.Tensor) -> torch.Tensor:
    """Ego-frame points of a grid in each box's own frame: boxes (B, M, 5), offsets along (U,) and across (V,)
    the box axis from its centre (metres) -> (B, M, U, V, 2)."""
    c, s = torch.cos(boxes[..., 2])[..., None, None], torch.sin(boxes[..., 2])[..., None, None]  # (B, M, 1, 1)
    u, v = along[:, None], across[None]  # (U, 1), (1, V)
    x = boxes[..., 0, None, None] + c * u - s * v
    y = boxes[..., 1, None, None] + s * u + c * v
    return torch.stack([x, y], dim=-1)


def sample_lidar(grid: torch.Tensor, points: torch.Tensor, cfg: CoPhyConfig) -> torch.Tensor:
    """Bilinear values of a LiDAR-grid map (B, Hl, Wl) at ego-frame points (B, ..., 2) -> (B, ...); 0 outside."""
    b, lead = grid.shape[0], points.shape[1:-1]
    gx = (points[..., 1] - cfg.lidar_min_y) / (cfg.lidar_max_y - cfg.lidar_min_y) * 2 - 1  # columns
    gy = (points[..., 0] - cfg.lidar_min_x) / (cfg.lidar_max_x - cfg.lidar_min_x) * 2 - 1  # rows
    sampled = F.grid_sample(grid[:, None], torch.stack([gx, gy], -1).reshape(b, 1, -1, 2), align_corners=False)
    return sampled.reshape(b, *lead)


def match_velocity(
    current: torch.Tensor,
    previous: torch.Tensor,
    boxes: torch.Tensor,
    cfg: CoPhyConfig,
    keep: Optional[torch.Tensor] = None,
):
    """Each box's velocity (B, M, 2) (m/s, current ego frame) from the current and previous LiDAR histograms
    (B, Hl, Wl), the previous one already in the current ego frame, ``interval_length`` apart.  With ``keep``
    (B, M) bool only those boxes are matched (the rest get 0: the forecast draws none of them), each with its
    scene's sweeps, the boxes longer than 6 m in a batch of their own (the window is sized by the largest box).

    In each box's frame, on a grid of ``agent_match_step``: the box's current points (the box grown by
    ``agent_match_margin``; a window as large as the batch's largest grown box, masked to each box) and the
    previous sweep (dilated by a pixel) around it.  Their cross-correlation (one grouped convolution) gives, for
    every shift d up to ``agent_match_reach`` along the axis and ``agent_match_lateral`` across it (boxes under
    2 m long: ``agent_match_small`` both ways), the share of the current points that the previous sweep has at
    p - d.  The best shift wins if its share beats no shift's by ``agent_match_gain`` and the box has
    ``agent_match_min_points`` of points, else the box stands still."""
    if keep is not None:  # the kept boxes, those longer than a car's window apart (the window costs its area)
        out = torch.zeros(*boxes.shape[:2], 2, dtype=boxes.dtype, device=boxes.device)
        long = boxes[..., 3] / 2 + cfg.agent_match_margin > MATCH_WINDOW_HALF[0]
        for group in (keep & ~long, keep & long):
            count = int(group.sum(1).max()) if group.numel() else 0
            if count == 0:
                continue
            # each scene's boxes of the group first (B, m'), the scenes with fewer padded by a 10 cm box
            order = torch.sort(group.to(torch.int8), dim=1, descending=True, stable=True).indices[:, :count]
            real = group.gather(1, order)[..., None]  # (B, m', 1)
            picked = boxes.gather(1, order[..., None].expand(-1, -1, boxes.shape[-1]))  # (B, m', 5)
            picked = torch.where(real, picked, picked.new_tensor([0.0, 0.0, 0.0, 0.1, 0.1]))
            velocity = match_velocity(current, previous, picked, cfg)  # (B, m', 2)
            out[group] = velocity[real[..., 0]]  # both in scene-then-slot order (the sort is stable)
        return out
    b, m = boxes.shape[:2]
    step = cfg.agent_match_step
    ra = int(round(cfg.agent_match_reach / step))  # shifts along: -ra .. ra steps
    rl = int(round(max(cfg.agent_match_lateral, cfg.agent_match_small) / step))  # across: -rl .. rl
    # the window: the batch's largest box grown by the margin (at least 7 x 3.5 m, at most 20 x 5 m), so that a
    # truck's faces 4-5 m from its centre are in it
    least_u, least_v = MATCH_WINDOW_HALF
    half_u = float((boxes[..., 3].amax() / 2 + cfg.agent_match_margin).clamp(least_u, 10.0)) if m else least_u
    half_v = float((boxes[..., 4].amax() / 2 + cfg.agent_match_margin).clamp(least_v, 2.5)) if m else least_v
    hu, hv = int(math.ceil(half_u / step - 1e-6)), int(math.ceil(half_v / step - 1e-6))
    cells = lambda n: torch.arange(-n, n + 1, device=boxes.device, dtype=boxes.dtype) * step  # noqa: E731
    u, v = cells(hu), cells(hv)  # (U,), (V,)
    now = sample_lidar(current, box_frame_points(boxes, u, v), cfg)  # (B, M, U, V)
    inside = (u[:, None].abs() <= boxes[..., 3, None, None] / 2 + cfg.agent_match_margin) & (
        v[None].abs() <= boxes[..., 4, None, None] / 2 + cfg.agent_match_margin
    )
    now = now * inside
    dilated = F.max_pool2d(previous[:, None], 3, 1, 1)[:, 0].clamp(max=1.0)
    before = sample_lidar(dilated, box_frame_points(boxes, cells(hu + ra), cells(hv + rl)), cfg)  # (B, M, U', V')
    # correlation[a, c] = sum_ij now[i, j] before[i + a, j + c]: the previous sweep at p + (a - ra, c - rl) steps
    corr = F.conv2d(before.reshape(1, b * m, *before.shape[2:]), now.reshape(b * m, 1, *now.shape[2:]), groups=b * m)
    mass = now.sum((-1, -2))  # (B, M)
    share = corr.reshape(b, m, 2 * ra + 1, 2 * rl + 1) / mass.clamp(min=1e-6)[..., None, None]
    d_along = -cells(ra)[:, None].expand(-1, 2 * rl + 1)  # (A, C): the box moved by -(offset) since then
    d_across = -cells(rl)[None].expand(2 * ra + 1, -1)
    small = (boxes[..., 3] < 2.0)[..., None, None]  # (B, M, 1, 1)
    reach = torch.where(small, boxes.new_tensor(cfg.agent_match_small), boxes.new_tensor(cfg.agent_match_reach))
    lateral = torch.where(small, boxes.new_tensor(cfg.agent_match_small), boxes.new_tensor(cfg.agent_match_lateral))
    allowed = (d_along.abs() <= reach + 1e-6) & (d_across.abs() <= lateral + 1e-6)  # (B, M, A, C)
    share = share - 1e-3 * torch.hypot(d_along, d_across)  # ties go to the smaller shift
    share = share.masked_fill(~allowed, -1.0).flatten(2)  # (B, M, A * C)
    stay = share[..., ra * (2 * rl + 1) + rl]
    best = share.argmax(-1)  # (B, M)
    moved = (share.amax(-1) > stay + cfg.agent_match_gain) & (mass >= cfg.agent_match_min_points)
    along, across = d_along.flatten()[best], d_across.flatten()[best]  # (B, M) metres in the box frame
    c, s = torch.cos(boxes[..., 2]), torch.sin(boxes[..., 2])
    d = torch.stack([c * along - s * across, s * along + c * across], dim=-1)  # (B, M, 2)
    return torch.where(moved[..., None], d / cfg.interval_length, torch.zeros_like(d))


# ----------------------------------------------------------------------------- the forecast map
def forecast_occupancy(
    boxes: torch.Tensor, scores: torch.Tensor, class_index: torch.Tensor, velocity: torch.Tensor, cfg: CoPhyConfig
) -> torch.Tensor:
    """Boxes (B, M, 5), scores (B, M), class_index (B, M), velocity (B, M, 2) -> soft occupancy
    (B, K, C_obs, H, W) at the world model's times t_1..t_K: per obstacle class, the highest score of a box
    (moved by velocity x t_k, heading kept) over each BEV pixel; scores under ``agent_score_threshold`` draw
    nothing.  Drawn by ``BEVRasterizer.boxes_mask``, as the ground-truth maps are, so that a forecast box and the
    logged box at the same pose cover the same pixels."""
    raster = BEVRasterizer(cfg)
    b, k, c = boxes.shape[0], cfg.wm_steps, len(cfg.reward_obstacle_classes)
    out = np.zeros((b, k, c, cfg.bev_pixel_height, cfg.bev_pixel_width), dtype=np.float32)
    box, score = boxes.detach().float().cpu().numpy(), scores.detach().float().cpu().numpy()
    cls, vel = class_index.cpu().numpy(), velocity.detach().float().cpu().numpy()
    for i in range(b):
        order = [j for j in np.argsort(score[i]) if score[i, j] >= cfg.agent_score_threshold]  # the strongest last
        for step, t in enumerate(cfg.wm_step_times):
            for j in order:
                moved = box[i, j].copy()  # (5,) x, y, heading, length, width
                moved[:2] += vel[i, j] * t
                out[i, step, cls[i, j]][raster.boxes_mask(moved[None])] = score[i, j]
    return torch.from_numpy(out).to(boxes.device)


def with_occupancy(probs: torch.Tensor, occupancy: torch.Tensor, cfg: CoPhyConfig) -> torch.Tensor:
    """Imagined probabilities (B, S, K, C, H, W) whose obstacle classes also hold ``occupancy`` (B, K, C_obs, H, W):
    per class the larger of the two."""
    ids = [cfg.bev_class_ids[name] for name in cfg.reward_obstacle_classes]
    out = probs.clone()
    out[:, :, :, ids] = torch.maximum(out[:, :, :, ids], occupancy[:, None].to(out.dtype))
    return out


def agent_forecast(out: Dict[str, torch.Tensor], lidar: torch.Tensor, cfg: CoPhyConfig) -> Dict[str, torch.Tensor]:
    """Detector outputs and ``lidar_feature`` (B, F >= 2, Hl, Wl) -> the decoded boxes, their velocities (B, M, 2;
    matched for the boxes of score >= ``agent_score_threshold``, which the forecast draws, 0 for the rest) and
    ``agent_forecast`` (B, K, C_obs, H, W)."""
    boxes = decode_boxes(out, cfg)
    keep = boxes["agent_scores"] >= cfg.agent_score_threshold  # (B, M): the boxes the forecast draws
    velocity = match_velocity(lidar[:, 0], lidar[:, 1], boxes["agent_boxes"], cfg, keep)
    occupancy = forecast_occupancy(
        boxes["agent_boxes"], boxes["agent_scores"], boxes["agent_class_index"], velocity, cfg
    )
    return {**boxes, "agent_velocity": velocity, "agent_forecast": occupancy}
