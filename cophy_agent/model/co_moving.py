"""The co-moving check of a command (``command_co_moving``): traffic beside the ego that keeps pace with it.

A command moves the plan away from the choice the planner makes without it (the reference).  Traffic that drives
beside the ego at its speed (a truck one lane over) stays where it is relative to that reference plan, so the pose
difference between the command's candidate and the reference, at each pose, is where the command would put the
ego against it.  That traffic is what the detector misses most often (long vehicles seen from beside,
docs/results.md), but the LiDAR sees it now: its returns are in the current sweep and, because it moved, not at
the same place in the previous sweep (which the features already hold in the current ego frame).  Static
structure is in both sweeps and is left to the imagined maps' collision check.

Traffic that does not keep the reference's pace (a slower truck that the commanded plan falls back onto) is where
it is relative to that plan only at first: with ``command_co_moving_pace`` "measured" each cluster of moving returns
keeps its own speed instead, the distance its front moved between the two sweeps, and its body (the returns behind
the front, which the previous sweep's front hides from the moving test) moves with it; the candidate's own poses are
then checked against them moved ahead to each pose's time.

Grids: the LiDAR histogram (``lidar_feature``: the current sweep first, then the earlier ones) has rows along x
from ``lidar_min_x`` and columns along y from ``lidar_min_y`` at ``lidar_pixels_per_meter``.
"""

from __future__ import annotations

from typing import Optional

import numpy as np
import torch
import torch.nn.functional as F

from cophy_agent.config import CoPhyConfig
from cophy_agent.rl.rewards import sample_at_poses


def forward_gaps(lidar: torch.Tensor, cfg: CoPhyConfig) -> torch.Tensor:
    """LiDAR histograms (B, F >= 2, H, W) -> (B, H, W) for each current-sweep return that moved forward, how far (m)
    back along x the nearest previous-sweep return lies (within ``command_co_moving_tolerance`` across, more than it
    and up to ``agent_match_reach`` along); 0 elsewhere: no current return, a previous one within the tolerance (it
    did not move), or none behind (traffic going the ego's way has its previous returns behind, an oncoming
    vehicle ahead)."""
    if lidar.shape[1] < 2:
        raise ValueError(
            f"the co-moving check needs the previous LiDAR sweep: lidar_feature has {lidar.shape[1]} channel(s); set "
            "lidar_history_frames >= 2 or command_co_moving=False"
        )
    now, before = lidar[:, 0].float(), (lidar[:, 1:2] > 0).float()  # (B, H, W), (B, 1, H, W)
    r = int(round(cfg.command_co_moving_tolerance * cfg.lidar_pixels_per_meter))
    reach = max(int(round(cfg.agent_match_reach * cfg.lidar_pixels_per_meter)), r + 1)
    seen = F.max_pool2d(before, 2 * r + 1, stride=1, padding=r)[:, 0]  # (B, H, W): a return within r now
    across = F.max_pool2d(before, (1, 2 * r + 1), stride=1, padding=(0, r))[:, 0]  # (B, H, W): within r across
    padded = F.pad(across, (0, 0, reach, 0))  # (B, H + reach, W): reach rows in front of row 0 (rows run along x)
    rows = now.shape[1]
    nearest = torch.zeros_like(now)  # (B, H, W): rows back to the first previous return, 0 while none is found
    for d in range(r + 1, reach + 1):  # the previous sweep d rows back
        hit = (padded[:, reach - d : reach - d + rows] > 0) & (nearest == 0)
        nearest = torch.where(hit, torch.full_like(now, float(d)), nearest)
    moved = (now > 0) & (seen == 0)
    return torch.where(moved, nearest / cfg.lidar_pixels_per_meter, torch.zeros_like(now))


def moving_returns(lidar: torch.Tensor, cfg: CoPhyConfig, gaps: Optional[torch.Tensor] = None) -> torch.Tensor:
    """LiDAR histograms (B, F >= 2, H, W) -> the current sweep's (B, H, W) where the previous sweep has no return
    within ``command_co_moving_tolerance`` (m) but has one behind, up to ``agent_match_reach`` (m) further back
    along x and within the tolerance across (``forward_gaps``, computed unless given): what moved forward between
    the two."""
    gaps = forward_gaps(lidar, cfg) if gaps is None else gaps
    return lidar[:, 0].float() * (gaps > 0)


def cluster_speeds(gaps: torch.Tensor, cfg: CoPhyConfig) -> torch.Tensor:
    """``forward_gaps`` (B, H, W) -> (B, H, W) m/s: each moving return's cluster (its 8-connected moving returns)
    moves at the cluster's largest gap per ``interval_length``.  The largest is the front's: a vehicle's returns
    behind its front find the previous sweep's front nearer than the distance it drove (0 where nothing moved)."""
    from scipy import ndimage

    out = torch.zeros_like(gaps)
    for i, gap in enumerate(gaps.detach().cpu().numpy()):
        labels, count = ndimage.label(gap > 0, structure=np.ones((3, 3)))
        if count:
            largest = np.asarray(ndimage.maximum(gap, labels, index=np.arange(1, count + 1)))  # (count,) m
            speed = np.concatenate([[0.0], largest / cfg.interval_length])[labels]  # (H, W)
            out[i] = torch.from_numpy(speed).to(gaps)
    return out


def with_bodies(moving: torch.Tensor, speed: torch.Tensor, now: torch.Tensor, cfg: CoPhyConfig):
    """Moving returns (B, H, W), their speeds (B, H, W) and the current sweep (B, H, W) -> the same two with each
    moving return's body behind it: the current returns that run back from it along x (its column; gaps of one cell
    bridged) up to ``command_co_moving_length`` m, at its speed.  Only a vehicle's front shows as moved (its returns
    further back have the previous sweep's front within the tolerance); the rest of a truck's side follows it."""
    steps = int(round(cfg.command_co_moving_length * cfg.lidar_pixels_per_meter))
    occupied = now > 0
    passable = occupied.clone()
    passable[:, 1:] |= occupied[:, :-1]  # a cell whose row behind has a return: a one-cell gap
    body, speed = moving > 0, speed.clone()
    frontier = body.clone()
    for _ in range(steps):
        ahead = torch.zeros_like(frontier)  # (B, H, W): the cell one row behind a frontier cell
        ahead[:, :-1] = frontier[:, 1:]
        new = ahead & passable & ~body
        if not new.any():
            break
        carried = torch.zeros_like(speed)
        carried[:, :-1] = speed[:, 1:]
        speed = torch.where(new, carried, speed)
        body, frontier = body | new, new
    return now.float() * body, torch.where(body, speed, torch.zeros_like(speed))


def moved_ahead(moving: torch.Tensor, speed: torch.Tensor, times: torch.Tensor, cfg: CoPhyConfig) -> torch.Tensor:
    """Moving returns (B, H, W) and their speeds (B, H, W, m/s) -> (B, T', H, W): the returns at each of the times
    (T',) s, each moved forward along x (the rows) by its speed x the time; what leaves the grid is dropped."""
    b, h, w = moving.shape
    out = torch.zeros(b, times.numel(), h, w, dtype=moving.dtype, device=moving.device)
    bi, ri, ci = torch.nonzero(moving > 0, as_tuple=True)  # (n,) each
    value, v = moving[bi, ri, ci], speed[bi, ri, ci]  # (n,)
    for k, t in enumerate(times.tolist()):
        rows = ri + torch.round(v * t * cfg.lidar_pixels_per_meter).long()
        inside = rows < h
        out[:, k].index_put_((bi[inside], rows[inside], ci[inside]), value[inside], accumulate=True)
    return out


def check_poses(cfg: CoPhyConfig) -> int:
    """The number T' of poses the check reads: those up to ``command_co_moving_horizon`` s."""
    return int(round(cfg.command_co_moving_horizon / cfg.interval_length))


def traffic_ahead(lidar: torch.Tensor, gaps: torch.Tensor, cfg: CoPhyConfig) -> torch.Tensor:
    """LiDAR histograms (B, F, H, W) and their ``forward_gaps`` (B, H, W) -> (B, T', H, W): the moving returns with
    their bodies (``with_bodies``) at their clusters' speeds (``cluster_speeds``), moved ahead (``moved_ahead``) to
    the time of each of the ``check_poses`` poses (the measured pace)."""
    poses = check_poses(cfg)
    times = torch.arange(1, poses + 1, device=lidar.device, dtype=torch.float32) * cfg.interval_length
    bodies, speed = with_bodies(moving_returns(lidar, cfg, gaps), cluster_speeds(gaps, cfg), lidar[:, 0], cfg)
    return moved_ahead(bodies, speed, times, cfg)


def relative_poses(candidates: torch.Tensor, reference: torch.Tensor) -> torch.Tensor:
    """candidates (B, k, T, 3) and the reference plan (B, 1, T, 3) -> each candidate's pose minus the reference's
    pose of the same time (B, k, T, 3): where the candidate puts the ego relative to traffic that keeps pace with the
    reference (its rotation between the poses is ignored: the offsets are metres, the headings differ little)."""
    return candidates - reference


def co_moving_cover(candidates: torch.Tensor, reference: torch.Tensor, lidar: torch.Tensor, cfg: CoPhyConfig):
    """candidates (B, k, T, 3), the reference plan (B, 1, T, 3) and the LiDAR histograms (B, F, H, W) -> (B, k, T')
    the moving returns (``moving_returns``, histogram units: 1 = ``lidar_hist_max_per_pixel`` returns) under the ego
    footprint at each candidate pose, for the T' poses up to ``command_co_moving_horizon`` s, by
    ``command_co_moving_pace``: "reference", the traffic keeps the reference's pace (the candidate's pose relative to
    the reference's, ``relative_poses``, on the returns now); "measured", each moving cluster keeps its own
    (``cluster_speeds``: the candidate's own pose on the returns moved ahead to its time, ``moved_ahead``); "both",
    the larger of the two."""
    poses = check_poses(cfg)
    candidates = candidates.float()[:, :, :poses]  # (B, k, T', 3)
    gaps = forward_gaps(lidar, cfg)  # (B, H, W)
    rows, cols = cfg.lidar_hw
    grid = (rows, cols, 1.0 / cfg.lidar_pixels_per_meter, cfg.lidar_min_x, cfg.lidar_min_y)

    def cover(maps, index, at):  # maps (B, 1, M, H, W), index (T',), poses (B, k, T', 3) -> (B, k, T')
        values, valid = sample_at_poses(maps, index, at, cfg, grid=grid)  # (B, k, T', P)
        return torch.where(valid, values, torch.zeros_like(values)).sum(-1)

    covers = []
    if cfg.command_co_moving_pace in ("reference", "both"):
        zeros = torch.zeros(poses, dtype=torch.long, device=candidates.device)
        rel = relative_poses(candidates, reference.float()[:, :, :poses])
        covers.append(cover(moving_returns(lidar, cfg, gaps)[:, None, None], zeros, rel))
    if cfg.command_co_moving_pace in ("measured", "both"):
        ahead = traffic_ahead(lidar, gaps, cfg)  # (B, T', H, W)
        covers.append(cover(ahead[:, None], torch.arange(poses, device=candidates.device), candidates))
    return torch.stack(covers).amax(dim=0)


def co_moving_clear(candidates: torch.Tensor, reference: torch.Tensor, lidar: torch.Tensor, cfg: CoPhyConfig):
    """candidates (B, k, T, 3), the reference plan (B, 1, T, 3) and the LiDAR histograms (B, F, H, W) -> (B, k)
    bool: whether no pose up to ``command_co_moving_horizon`` s covers moving returns summing to
    ``command_co_moving_min_value`` or more (``co_moving_cover``)."""
    return ~(co_moving_cover(candidates, reference, lidar, cfg) >= cfg.command_co_moving_min_value).any(-1)
