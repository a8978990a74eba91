"""Physical and cognitive rewards of trajectories on BEV semantic probability maps (imagined or ground truth).

Everything is torch, batched over scenes x samples: trajectories ``traj`` (B, S, T, 3) in the current ego
frame, maps in the agent's BEV grid (rows: x forward from 0 m, cols: y lateral, ``bev_pixel_size`` per pixel).

Choices the paper leaves open (all in ``CoPhyConfig``, documented in docs/rl.md):

* channels: NC reads ``reward_obstacle_classes`` (static objects, vehicles, pedestrians), TTC reads
  ``reward_agent_classes`` (vehicles, pedestrians), DAC reads ``reward_drivable_classes`` (road, centerline
  and the ego box, since the ego stands on the road now); a pixel counts when its summed probability is
  >= ``reward_prob_threshold``;
* maps vs poses: DAC uses the current map (the static layout does not move in the current ego frame and the
  imagined maps draw the ego box over whatever is under it); NC and TTC use, for each pose, the map nearest
  in time among (now, t_1 .. t_K), ties going to the later map (``pose_map_index``);
* footprint: the ego box at each rear-axle pose, sampled on a grid of points at pixel spacing; points outside
  the BEV window are not judged; DAC shrinks the box by ``reward_dac_margin``;
* d_min: the distance from the ego box to the centres of agent cells (``reward_ttc_cell`` pixels max-pooled),
  the least over poses; no agent in view gives d_min = inf and R_TTC = 1.
"""

from __future__ import annotations

import math
from typing import Dict, Optional, Sequence, Tuple

import torch
import torch.nn.functional as F

from cophy_agent.config import CoPhyConfig
from cophy_agent.data.hazard import DRIVABLE_TOLERANCE

COMPONENTS = ("nc", "dac", "ep", "ttc", "comf")


# ----------------------------------------------------------------------------- maps
def class_probability(probs: torch.Tensor, classes: Sequence[str], cfg: CoPhyConfig) -> torch.Tensor:
    """Summed probability of ``classes``: probs (..., C, H, W) -> (..., H, W)."""
    ids = [cfg.bev_class_ids[c] for c in classes]
    out = probs[..., ids[0], :, :]
    for i in ids[1:]:  # channel by channel: no gathered (..., len(ids), H, W) copy; the same sum order
        out = out + probs[..., i, :, :]
    return out


def one_hot_maps(sem: torch.Tensor, cfg: CoPhyConfig) -> torch.Tensor:
    """Ground-truth class-id maps (..., H, W) -> probabilities (..., C, H, W) (one-hot, float).

    Compared against the class ids directly: no int64 one-hot and no channel move (the same values)."""
    ids = torch.arange(cfg.num_bev_classes, device=sem.device)[:, None, None]  # (C, 1, 1)
    return (sem.long()[..., None, :, :] == ids).float()


def pose_map_index(cfg: CoPhyConfig, device=None) -> torch.Tensor:
    """For each pose (T,), the index into the map times (0, t_1 .. t_K) nearest in time (ties: the later)."""
    times = torch.tensor((0.0,) + cfg.wm_step_times, device=device)  # (K + 1,)
    pose_t = torch.arange(1, cfg.num_poses + 1, device=device, dtype=torch.float32) * cfg.interval_length
    gap = (pose_t[:, None] - times[None]).abs()  # (T, K + 1)
    # ties to the later map: subtract a tiny amount proportional to the map index before argmin
    return (gap - 1e-6 * torch.arange(len(times), device=device)[None]).argmin(dim=1)


# ----------------------------------------------------------------------------- footprint
def footprint_points(poses: torch.Tensor, cfg: CoPhyConfig, margin: float = 0.0, step: Optional[float] = None):
    """Points covering the ego box (shrunk by ``margin``) at rear-axle poses (..., 3) -> (..., P, 2), ``step`` apart
    (default: the BEV pixel)."""
    step = cfg.bev_pixel_size if step is None else step
    half_l = max(cfg.ego_length / 2 - margin, step / 2)
    half_w = max(cfg.ego_width / 2 - margin, step / 2)
    n_l = int(math.ceil(2 * half_l / step)) + 1
    n_w = int(math.ceil(2 * half_w / step)) + 1
    along = torch.linspace(-half_l, half_l, n_l, device=poses.device, dtype=poses.dtype)
    across = torch.linspace(-half_w, half_w, n_w, device=poses.device, dtype=poses.dtype)
    ga, gc = torch.meshgrid(along, across, indexing="ij")
    local = torch.stack([ga.flatten() + cfg.ego_rear_axle_to_center, gc.flatten()], dim=-1)  # (P, 2)
    c, s = torch.cos(poses[..., 2:3]), torch.sin(poses[..., 2:3])  # (..., 1)
    x = poses[..., 0:1] + c * local[:, 0] - s * local[:, 1]
    y = poses[..., 1:2] + s * local[:, 0] + c * local[:, 1]
    return torch.stack([x, y], dim=-1)  # (..., P, 2)


def bev_pixel_index(
    points: torch.Tensor, cfg: CoPhyConfig, grid: Optional[Tuple[int, int, float, float, float]] = None
):
    """Ego-frame points (..., 2) -> flat pixel index (...) and a validity mask (inside the BEV window, or inside
    ``grid``: rows, cols, pixel size, x of row 0, y of column 0, as ``BEVFields.hazard_grid``)."""
    if grid is None:
        h, w, size = cfg.bev_pixel_height, cfg.bev_pixel_width, cfg.bev_pixel_size
        row = torch.floor(points[..., 0] / size).long()
        col = torch.floor(points[..., 1] / size + w / 2).long()
    else:
        h, w, size, min_x, min_y = grid
        row = torch.floor(points[..., 0] / size - min_x / size).long()
        col = torch.floor(points[..., 1] / size - min_y / size).long()
    valid = (row >= 0) & (row < h) & (col >= 0) & (col < w)
    flat = row.clamp(0, h - 1) * w + col.clamp(0, w - 1)
    return flat, valid


def sample_at_poses(
    maps: torch.Tensor,
    map_index: torch.Tensor,
    poses: torch.Tensor,
    cfg: CoPhyConfig,
    margin: float = 0.0,
    grid: Optional[Tuple[int, int, float, float, float]] = None,
):
    """Map values under the footprint of each pose.

    maps (B, S, M, H, W), map_index (T,) the map each pose reads, poses (B, S, T, 3)
    -> values (B, S, T, P) and valid (B, S, T, P) (footprint point inside the BEV window).  With ``grid`` (see
    ``bev_pixel_index``) the maps are on that grid and the footprint is sampled at its pixel size.
    """
    points = footprint_points(poses, cfg, margin, step=None if grid is None else grid[2])
    flat, valid = bev_pixel_index(points, cfg, grid)  # (B, S, T, P)
    hw = maps.shape[-1] * maps.shape[-2]
    flat = flat + (map_index * hw)[:, None]  # offset into the matched map
    return _gather(maps.flatten(-3), flat), valid


def _gather(maps: torch.Tensor, flat: torch.Tensor) -> torch.Tensor:
    """Values of flattened maps (B, S or 1, X) at flat indices (B, S, T, P) -> (B, S, T, P).

    Maps shared by all samples (S = 1 in ``maps``) are read without expanding (copying) them S times."""
    b, s = flat.shape[:2]
    if maps.shape[1] == 1 and s > 1:
        return maps.gather(-1, flat.reshape(b, 1, -1)).view(flat.shape)
    return maps.expand(b, s, -1).gather(-1, flat.flatten(2)).view(flat.shape)


def sample_now_and_later(
    now: torch.Tensor, later: torch.Tensor, map_index: torch.Tensor, poses: torch.Tensor, cfg: CoPhyConfig
) -> torch.Tensor:
    """``sample_at_poses`` on the maps [now, later_1 .. later_K] without concatenating them.

    now (B, 1, H, W), later (B, S or 1, K, H, W), map_index (T,) into (now, t_1 .. t_K), poses (B, S, T, 3)
    -> values (B, S, T, P) and valid (B, S, T, P)."""
    flat, valid = bev_pixel_index(footprint_points(poses, cfg), cfg)  # (B, S, T, P)
    hw = now.shape[-1] * now.shape[-2]
    from_now = _gather(now.flatten(-2), flat)
    from_later = _gather(later.flatten(-3), flat + ((map_index - 1).clamp(min=0) * hw)[:, None])
    return torch.where((map_index == 0)[:, None], from_now, from_later), valid


def box_to_points_distance(poses: torch.Tensor, points: torch.Tensor, cfg: CoPhyConfig) -> torch.Tensor:
    """Distance from the ego box at rear-axle poses (..., 3) to points (..., Q, 2) -> (..., Q); 0 inside."""
    c, s = torch.cos(poses[..., 2:3]), torch.sin(poses[..., 2:3])
    cx = poses[..., 0:1] + c * cfg.ego_rear_axle_to_center
    cy = poses[..., 1:2] + s * cfg.ego_rear_axle_to_center
    dx, dy = points[..., 0] - cx, points[..., 1] - cy
    along = (c * dx + s * dy).abs() - cfg.ego_length / 2
    across = (-s * dx + c * dy).abs() - cfg.ego_width / 2
    return torch.hypot(along.clamp(min=0), across.clamp(min=0))


def _cell_centres(cfg: CoPhyConfig, device, dtype) -> torch.Tensor:
    """Centres (h' * w', 2) of the max-pooled agent cells in the ego frame."""
    cell = cfg.reward_ttc_cell
    h, w = cfg.bev_pixel_height // cell, cfg.bev_pixel_width // cell
    size = cfg.bev_pixel_size * cell
    xs = (torch.arange(h, device=device, dtype=dtype) + 0.5) * size
    ys = (torch.arange(w, device=device, dtype=dtype) + 0.5) * size - cfg.bev_pixel_width * cfg.bev_pixel_size / 2
    gx, gy = torch.meshgrid(xs, ys, indexing="ij")
    return torch.stack([gx.flatten(), gy.flatten()], dim=-1)


def agent_cells(agent_probs: torch.Tensor, cfg: CoPhyConfig):
    """Boundary cells of the agents in maps (..., H, W): centres (..., Q, 2) and presence (..., Q).

    Pixels with probability >= threshold are max-pooled into ``reward_ttc_cell`` cells; interior cells
    (all 4 neighbours occupied) cannot be nearest to an outside point and are dropped; at most
    ``reward_ttc_max_cells`` cells per map are kept, nearest to the ego first.
    """
    lead = agent_probs.shape[:-2]
    occupied = F.max_pool2d(agent_probs.reshape(-1, 1, *agent_probs.shape[-2:]), cfg.reward_ttc_cell)
    occupied = occupied >= cfg.reward_prob_threshold  # (M, 1, h, w)
    interior = -F.max_pool2d(-occupied.float(), 3, stride=1, padding=1) > 0.5  # 3x3 all occupied
    boundary = (occupied & ~interior).flatten(1)  # (M, Q_all)
    centres = _cell_centres(cfg, agent_probs.device, agent_probs.dtype)  # (Q_all, 2)
    q = min(cfg.reward_ttc_max_cells, centres.shape[0])
    rank = torch.where(
        boundary, centres.norm(dim=-1)[None], torch.full_like(boundary, float("inf"), dtype=centres.dtype)
    )
    order = rank.topk(q, dim=-1, largest=False)
    picked = centres[order.indices]  # (M, q, 2)
    present = torch.isfinite(order.values)
    return picked.view(*lead, q, 2), present.view(*lead, q)


# ----------------------------------------------------------------------------- soft hazards
def collision_scores(traj: torch.Tensor, current_probs: torch.Tensor, future_probs: torch.Tensor, cfg: CoPhyConfig):
    """Soft collision score: the highest obstacle probability under the ego footprint over all poses, each pose
    reading the map nearest in time (as R_NC does).  traj (B, S, T, 3), current_probs (B, C, H, W), future_probs
    (B, S, K, C, H, W) -> (B, S) in [0, 1]; footprint points outside the BEV window count as 0."""
    index = pose_map_index(cfg, traj.device)
    now = class_probability(current_probs, cfg.reward_obstacle_classes, cfg)[:, None]  # (B, 1, H, W)
    later = class_probability(future_probs, cfg.reward_obstacle_classes, cfg)  # (B, S, K, H, W)
    values, valid = sample_now_and_later(now, later, index, traj, cfg)  # (B, S, T, P)
    return torch.where(valid, values, torch.zeros_like(values)).flatten(2).amax(-1)


def offroad_scores(traj: torch.Tensor, current_probs: torch.Tensor, cfg: CoPhyConfig) -> torch.Tensor:
    """Soft off-road score: 1 - the lowest drivable probability under the shrunk footprint on the current map.
    traj (B, S, T, 3), current_probs (B, C, H, W) -> (B, S)."""
    drivable = class_probability(current_probs, cfg.reward_drivable_classes, cfg)[:, None, None]  # (B, 1, 1, H, W)
    zeros = torch.zeros(traj.shape[2], dtype=torch.long, device=traj.device)
    values, valid = sample_at_poses(drivable, zeros, traj, cfg, cfg.reward_dac_margin)
    return 1.0 - torch.where(valid, values, torch.ones_like(values)).flatten(2).amin(-1)


def candidate_hazards(candidates: torch.Tensor, road: torch.Tensor, agents: torch.Tensor, cfg: CoPhyConfig):
    """The logged hazards of candidates (B, N, T, 3) (rear-axle poses, current ego frame) on the target builder's
    hazard maps (``data.hazard``: ``hazard_road`` (B, Hh, Wh), ``hazard_agents`` (B, T, Hh, Wh)) -> ``collision`` and
    ``off_road`` (B, N) float, 1 where it happens at some pose: a point of the ego box on an agent at its pose's time,
    a point of the box shrunk by ``DRIVABLE_TOLERANCE`` off the drivable area.  Points off the grid are not judged."""
    poses, grid = candidates.float(), cfg.hazard_grid
    times = torch.arange(poses.shape[2], device=poses.device)
    agents = agents.to(poses.device, torch.bool)[:, None]  # (B, 1, T, Hh, Wh): pose t reads map t
    road = road.to(poses.device, torch.bool)[:, None, None]  # (B, 1, 1, Hh, Wh): every pose reads it
    hit, inside = sample_at_poses(agents, times, poses, cfg, grid=grid)  # (B, N, T, P)
    on_road, inside_core = sample_at_poses(road, torch.zeros_like(times), poses, cfg, DRIVABLE_TOLERANCE, grid)
    collision = (hit & inside).flatten(2).any(-1)
    off_road = (inside_core & ~on_road).flatten(2).any(-1)
    return collision.float(), off_road.float()


def beyond_view(traj: torch.Tensor, cfg: CoPhyConfig) -> torch.Tensor:
    """How far (m) the ego footprint along trajectories (..., T, 3) leaves the BEV window at its farthest (ahead of
    its forward edge or beside its lateral edges): (...), 0 inside.  The maps say nothing there."""
    points = footprint_points(traj, cfg)  # (..., T, P, 2)
    ahead = points[..., 0] - cfg.bev_pixel_height * cfg.bev_pixel_size
    aside = points[..., 1].abs() - cfg.bev_pixel_width * cfg.bev_pixel_size / 2
    return torch.maximum(ahead, aside).clamp(min=0).flatten(-2).amax(-1)


# ----------------------------------------------------------------------------- rewards
def progress_reward(traj: torch.Tensor, speed: torch.Tensor, cfg: CoPhyConfig) -> torch.Tensor:
    """R_EP = sigmoid((x_K - mu_v) / sigma_v), mu_v = v * ep_horizon, sigma_v = max(frac mu_v, min).

    traj (B, S, T, 3), speed (B,) -> (B, S)."""
    mu = speed[:, None] * cfg.ep_horizon
    sigma = torch.clamp(cfg.ep_sigma_frac * mu, min=cfg.ep_sigma_min)
    return torch.sigmoid((traj[..., -1, 0] - mu) / sigma)


def comfort_reward(traj: torch.Tensor, velocity: torch.Tensor, cfg: CoPhyConfig) -> torch.Tensor:
    """R_comf = exp(-a_mean / a0) * exp(-j_mean / j0) from finite differences at ``interval_length``.

    The current velocity (B, 2) anchors the first difference, the current position is the origin.
    traj (B, S, T, 3) -> (B, S)."""
    dt = cfg.interval_length
    xy = F.pad(traj[..., :2], (0, 0, 1, 0))  # (B, S, T + 1, 2), origin first
    vel = torch.cat([velocity[:, None, None, :].expand(-1, xy.shape[1], 1, 2), xy.diff(dim=-2) / dt], dim=-2)
    acc = vel.diff(dim=-2) / dt  # (B, S, T, 2)
    jerk = acc.diff(dim=-2) / dt  # (B, S, T - 1, 2)
    a_mean = acc.norm(dim=-1).mean(-1)
    j_mean = jerk.norm(dim=-1).mean(-1)
    return torch.exp(-a_mean / cfg.comf_acc_scale) * torch.exp(-j_mean / cfg.comf_jerk_scale)


def physical_rewards(
    traj: torch.Tensor,
    current_probs: torch.Tensor,
    future_probs: torch.Tensor,
    velocity: torch.Tensor,
    cfg: CoPhyConfig,
) -> Dict[str, torch.Tensor]:
    """R_NC, R_DAC, R_EP, R_TTC, R_comf, d_min and their weighted sum R_phy, each (B, S).

    traj (B, S, T, 3); current_probs (B, C, H, W) (the map now); future_probs (B, S, K, C, H, W) per sample
    (imagined) or (B, K, C, H, W) shared by all samples (ground truth); velocity (B, 2) ego velocity now.
    """
    b, s, t = traj.shape[:3]
    shared = future_probs.dim() == 5  # ground truth: one set of future maps for all samples
    k = future_probs.shape[1 if shared else 2]
    if k != cfg.wm_steps:
        raise ValueError(f"future maps have {k} steps but config.wm_steps is {cfg.wm_steps}")
    tau = cfg.reward_prob_threshold
    index = pose_map_index(cfg, traj.device)  # (T,)

    def now_and_later(classes):
        """Class probability now (B, 1, 1, H, W) and at t_1 .. t_K (B, S or 1, K, H, W) (S = 1 when shared).

        The current map is kept once per scene (not repeated per sample); nothing is concatenated."""
        now = class_probability(current_probs, classes, cfg)[:, None, None]
        later = class_probability(future_probs, classes, cfg)
        return now, (later[:, None] if shared else later)

    # NC: any footprint pixel on an obstacle at the matched map
    now, later = now_and_later(cfg.reward_obstacle_classes)
    values, valid = sample_now_and_later(now[:, 0], later, index, traj, cfg)
    nc = 1.0 - ((values >= tau) & valid).flatten(2).any(-1).float()

    # DAC: every (shrunk) footprint pixel drivable on the current map
    drivable = class_probability(current_probs, cfg.reward_drivable_classes, cfg)[:, None, None]  # (B, 1, 1, H, W)
    zeros = torch.zeros(t, dtype=torch.long, device=traj.device)
    values, valid = sample_at_poses(drivable, zeros, traj, cfg, cfg.reward_dac_margin)  # read once per scene
    dac = 1.0 - ((values < tau) & valid).flatten(2).any(-1).float()

    # TTC: least distance from the ego box to the boundary cells of agents at the matched map
    now, later = now_and_later(cfg.reward_agent_classes)
    c_now, p_now = agent_cells(now, cfg)  # (B, 1, 1, Q, 2), (B, 1, 1, Q): once per scene
    c_later, p_later = agent_cells(later, cfg)  # (B, S|1, K, Q, 2), (B, S|1, K, Q)
    m = c_later.shape[1]
    centres = torch.cat([c_now.expand(-1, m, -1, -1, -1), c_later], dim=2)  # (B, S|1, K + 1, Q, 2)
    present = torch.cat([p_now.expand(-1, m, -1, -1), p_later], dim=2)  # (B, S|1, K + 1, Q)
    dist = box_to_points_distance(traj, centres[:, :, index], cfg)  # (B, S, T, Q), S|1 broadcast
    dist = torch.where(present[:, :, index], dist, torch.full_like(dist, float("inf")))
    d_min = dist.flatten(2).amin(-1)
    ttc = torch.sigmoid((d_min - cfg.ttc_d0) / cfg.ttc_scale)

    speed = velocity.norm(dim=-1)
    ep = progress_reward(traj, speed, cfg)
    comf = comfort_reward(traj, velocity, cfg)
    phy = cfg.r_w_nc * nc + cfg.r_w_dac * dac + cfg.r_w_ep * ep + cfg.r_w_ttc * ttc + cfg.r_w_comf * comf
    return {"nc": nc, "dac": dac, "ep": ep, "ttc": ttc, "comf": comf, "d_min": d_min, "phy": phy}


def cognitive_reward(scorer, traj: torch.Tensor, c: torch.Tensor) -> torch.Tensor:
    """R_co = cos(MLP_t(T), MLP_c(C)) with the frozen IL projectors: traj (B, S, T, 3), c (B, D) -> (B, S)."""
    return scorer(traj, c)


def total_reward(components: Dict[str, torch.Tensor], r_co: torch.Tensor, cfg: CoPhyConfig) -> torch.Tensor:
    """R = R_phy + r_w_co * R_co."""
    return components["phy"] + cfg.r_w_co * r_co


def raster_pdms(components: Dict[str, torch.Tensor]) -> torch.Tensor:
    """A PDMS-shaped aggregate of the raster components: NC * DAC * (5 EP + 5 TTC + 2 C) / 12."""
    c = components
    return c["nc"] * c["dac"] * (5 * c["ep"] + 5 * c["ttc"] + 2 * c["comf"]) / 12.0


def ground_truth_rewards(traj: torch.Tensor, targets: Dict, velocity: torch.Tensor, cfg: CoPhyConfig):
    """The same rewards on the ground-truth maps of ``targets`` (current and K future maps): the raster
    driving score of trajectories (B, S, T, 3); adds ``pdms`` (see ``raster_pdms``)."""
    device = traj.device
    current = one_hot_maps(targets["bev_semantic_map"].to(device), cfg)
    future = one_hot_maps(targets["future_bev_semantic_maps"].to(device), cfg)
    out = physical_rewards(traj, current, future, velocity.to(device), cfg)
    out["pdms"] = raster_pdms(out)
    return out


def ground_truth_collisions(traj: torch.Tensor, targets: Dict, cfg: CoPhyConfig) -> torch.Tensor:
    """Whether trajectories (B, S, T, 3) collide on the ground-truth maps of ``targets`` (R_NC = 0 of
    ``ground_truth_rewards``, the collision label of ``eval.imagination``; the collision probe's target) -> (B, S)
    float, 1 for a collision."""
    device = traj.device
    current = one_hot_maps(targets["bev_semantic_map"].to(device), cfg)  # (B, C, H, W)
    future = one_hot_maps(targets["future_bev_semantic_maps"].to(device), cfg)  # (B, K, C, H, W)
    future = future[:, None]  # (B, 1, K, C, H, W): shared by the S trajectories, read without copying
    return (collision_scores(traj, current, future, cfg) >= cfg.reward_prob_threshold).float()
