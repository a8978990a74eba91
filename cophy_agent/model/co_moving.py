"""The co-moving check of a command (``command_co_moving``): traffic beside the ego that keeps pace with it.

A command moves the plan away from the choice the planner makes without it (the reference).  Traffic that drives
beside the ego at its speed (a truck one lane over) stays where it is relative to that reference plan, so the pose
difference between the command's candidate and the reference, at each pose, is where the command would put the
ego against it.  That traffic is what the detector misses most often (long vehicles seen from beside,
docs/results.md), but the LiDAR sees it now: its returns are in the current sweep and, because it moved, not at
the same place in the previous sweep (which the features already hold in the current ego frame).  Static
structure is in both sweeps and is left to the imagined maps' collision check.

Grids: the LiDAR histogram (``lidar_feature``: the current sweep first, then the earlier ones) has rows along x
from ``lidar_min_x`` and columns along y from ``lidar_min_y`` at ``lidar_pixels_per_meter``.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

from cophy_agent.config import CoPhyConfig
from cophy_agent.rl.rewards import sample_at_poses


def moving_returns(lidar: torch.Tensor, cfg: CoPhyConfig) -> torch.Tensor:
    """LiDAR histograms (B, F >= 2, H, W) -> the current sweep's (B, H, W) where the previous sweep has no return
    within ``command_co_moving_tolerance`` (m) but has one behind, up to ``agent_match_reach`` (m) further back
    along x and within the tolerance across: what moved forward between the two (traffic going the ego's way; an
    oncoming vehicle's previous returns lie ahead of it)."""
    if lidar.shape[1] < 2:
        raise ValueError(
            f"the co-moving check needs the previous LiDAR sweep: lidar_feature has {lidar.shape[1]} channel(s); set "
            "lidar_history_frames >= 2 or command_co_moving=False"
        )
    now, before = lidar[:, 0].float(), (lidar[:, 1:2] > 0).float()  # (B, H, W), (B, 1, H, W)
    r = int(round(cfg.command_co_moving_tolerance * cfg.lidar_pixels_per_meter))
    reach = max(int(round(cfg.agent_match_reach * cfg.lidar_pixels_per_meter)), r + 1)
    seen = F.max_pool2d(before, 2 * r + 1, stride=1, padding=r)[:, 0]  # (B, H, W): a return within r now
    # behind[i] = max of the previous sweep's rows i - reach .. i - r - 1 (rows run along x): pad reach rows in front
    padded = F.pad(before, (r, r, reach, 0))  # (B, 1, H + reach, W + 2r)
    behind = F.max_pool2d(padded, (reach - r, 2 * r + 1), stride=1)[:, 0, : now.shape[1]]  # (B, H, W)
    return now * (1.0 - seen) * behind


def relative_poses(candidates: torch.Tensor, reference: torch.Tensor) -> torch.Tensor:
    """candidates (B, k, T, 3) and the reference plan (B, 1, T, 3) -> each candidate's pose minus the reference's
    pose of the same time (B, k, T, 3): where the candidate puts the ego relative to traffic that keeps pace with the
    reference (its rotation between the poses is ignored: the offsets are metres, the headings differ little)."""
    return candidates - reference


def co_moving_cover(candidates: torch.Tensor, reference: torch.Tensor, lidar: torch.Tensor, cfg: CoPhyConfig):
    """candidates (B, k, T, 3), the reference plan (B, 1, T, 3) and the LiDAR histograms (B, F, H, W) -> (B, k, T')
    the moving returns (``moving_returns``, histogram units: 1 = ``lidar_hist_max_per_pixel`` returns) under the ego
    footprint at each candidate pose relative to the reference (``relative_poses``), for the T' poses up to
    ``command_co_moving_horizon`` s."""
    poses = int(round(cfg.command_co_moving_horizon / cfg.interval_length))
    rel = relative_poses(candidates.float(), reference.float())[:, :, :poses]  # (B, k, T', 3)
    moving = moving_returns(lidar, cfg)[:, None, None]  # (B, 1, 1, H, W)
    rows, cols = cfg.lidar_hw
    grid = (rows, cols, 1.0 / cfg.lidar_pixels_per_meter, cfg.lidar_min_x, cfg.lidar_min_y)
    zeros = torch.zeros(rel.shape[2], dtype=torch.long, device=rel.device)
    values, valid = sample_at_poses(moving, zeros, rel, cfg, grid=grid)  # (B, k, T', P)
    return torch.where(valid, values, torch.zeros_like(values)).sum(-1)  # (B, k, T')


def co_moving_clear(candidates: torch.Tensor, reference: torch.Tensor, lidar: torch.Tensor, cfg: CoPhyConfig):
    """candidates (B, k, T, 3), the reference plan (B, 1, T, 3) and the LiDAR histograms (B, F, H, W) -> (B, k)
    bool: whether no pose up to ``command_co_moving_horizon`` s covers moving returns summing to
    ``command_co_moving_min_value`` or more (``co_moving_cover``)."""
    return ~(co_moving_cover(candidates, reference, lidar, cfg) >= cfg.command_co_moving_min_value).any(-1)
