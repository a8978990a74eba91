"""Hazard maps for the physical score's target: where in the logged future a candidate would collide or leave the road.

The paper's s_phy target is exp(-d), d a candidate's distance to the expert: it says nothing of a candidate near
the expert that cuts a curve or clips a car.  With ``phy_hazard_weight`` > 0 the target also counts the hazards a
candidate meets in the log (``losses.il_losses``).  They are judged on two rasters of a coarse grid
(``BEVFields.hazard_grid``: by default x -8..88 m, y -40..40 m at 0.5 m) that reaches past the 32 m BEV window,
where a plan at speed spends its last seconds:

* ``hazard_road`` (Hh, Wh) uint8: 1 on lanes, lane connectors and intersections (the drivable area of the
  demo's metrics and of the proxy score);
* ``hazard_agents`` (T, Hh, Wh) uint8: 1 under every annotated box (vehicles, pedestrians, static objects) at
  each of the T = ``num_poses`` plan times, moved into the current ego frame.

``candidate_hazards`` reads them under each candidate's ego box (torch, batched): a collision when a point of
the box lies on an agent at its pose's time, off the road when a point of the box shrunk by
``DRIVABLE_TOLERANCE`` lies off the drivable area (the metrics' rule: the box may stick out 0.3 m).
Points outside the grid are not judged.
"""

from __future__ import annotations

import math
from typing import Dict

import numpy as np
import torch

from cophy_agent import navsim_api as nav
from cophy_agent.config import CoPhyConfig
from cophy_agent.data.bev import BEVRasterizer
from cophy_agent.geometry import box_corners, global_to_local, local_to_global, points_global_to_local

DRIVABLE_LAYERS = ("LANE", "LANE_CONNECTOR", "INTERSECTION")
DRIVABLE_TOLERANCE = 0.3  # m a footprint may stick out of the drivable area (here and in eval.metrics)
FOOTPRINT_STEP = 0.5  # m between the sampled points of the ego box (the grid's pixel at the default)


def hazard_maps(scene, cfg: CoPhyConfig) -> Dict[str, torch.Tensor]:
    """``hazard_road`` (Hh, Wh) and ``hazard_agents`` (T, Hh, Wh), uint8, of a NAVSIM ``Scene`` (or the stand-in)
    in its current ego frame, from one map query that reaches the grid's far corners."""
    raster = BEVRasterizer(cfg, grid=cfg.hazard_grid)
    meta = scene.scene_metadata
    current = meta.num_history_frames - 1
    if len(scene.frames) <= current + cfg.num_poses:
        raise ValueError(
            f"scene {meta.initial_token} has {len(scene.frames)} frames; the hazard maps need "
            f"{current + cfg.num_poses + 1} (history {meta.num_history_frames} + {cfg.num_poses} future frames)"
        )
    ego_now = np.asarray(scene.frames[current].ego_status.ego_pose, dtype=np.float64)
    L = nav.SemanticMapLayer
    reach = math.hypot(max(abs(cfg.hazard_min_x), abs(cfg.hazard_max_x)), cfg.hazard_half_width)
    objects = scene.map_api.get_proximal_map_objects(
        nav.Point2D(float(ego_now[0]), float(ego_now[1])), reach, [getattr(L, n) for n in DRIVABLE_LAYERS]
    )
    polygons = [
        points_global_to_local(np.asarray(o.polygon.exterior.coords), ego_now)
        for objs in objects.values()
        for o in objs
        if not o.polygon.is_empty
    ]
    road = raster.polygons_mask(polygons).astype(np.uint8)
    agents = np.zeros((cfg.num_poses, *raster.shape), dtype=np.uint8)
    for i in range(cfg.num_poses):
        frame = scene.frames[current + 1 + i]
        boxes = np.asarray(frame.annotations.boxes, dtype=np.float64).reshape(-1, 7)
        if len(boxes) == 0:
            continue
        ego_then = np.asarray(frame.ego_status.ego_pose, dtype=np.float64)
        poses = global_to_local(local_to_global(boxes[:, [0, 1, 6]], ego_then), ego_now)
        corners = box_corners(poses[:, 0], poses[:, 1], poses[:, 2], boxes[:, 3], boxes[:, 4])  # (A, 4, 2)
        agents[i] = raster.polygons_mask(list(corners))
    return {"hazard_road": torch.from_numpy(road), "hazard_agents": torch.from_numpy(agents)}


def _box_points(length: float, width: float, shrink: float) -> torch.Tensor:
    """Points (P, 2) on a grid of about ``FOOTPRINT_STEP`` over a box centred at 0, shrunk by ``shrink`` each side."""
    half_u, half_v = length / 2 - shrink, width / 2 - shrink
    nu, nv = max(2, math.ceil(2 * half_u / FOOTPRINT_STEP) + 1), max(2, math.ceil(2 * half_v / FOOTPRINT_STEP) + 1)
    u, v = torch.linspace(-half_u, half_u, nu), torch.linspace(-half_v, half_v, nv)
    return torch.stack(torch.meshgrid(u, v, indexing="ij"), dim=-1).reshape(-1, 2)


def _lookup(grid: torch.Tensor, points: torch.Tensor, cfg: CoPhyConfig) -> torch.Tensor:
    """Values of rasters ``grid`` (B, [T,] Hh, Wh) at ego-frame points (B, N, T, P, 2) -> (B, N, T, P) bool:
    the pixel under each point is set, False outside the grid; and ``inside`` (B, N, T, P)."""
    rows, cols, size, min_x, min_y = cfg.hazard_grid
    r = torch.floor((points[..., 0] - min_x) / size).long()
    c = torch.floor((points[..., 1] - min_y) / size).long()
    inside = (r >= 0) & (r < rows) & (c >= 0) & (c < cols)
    r, c = r.clamp(0, rows - 1), c.clamp(0, cols - 1)
    b, n, t, p = r.shape
    flat = grid.reshape(b, -1, rows * cols).bool()  # (B, 1 or T, Hh * Wh)
    index = (r * cols + c).permute(0, 2, 1, 3).reshape(b, t, n * p)  # (B, T, N * P)
    index = index.reshape(b, flat.shape[1], -1)  # one raster for every time: (B, 1, T * N * P)
    hit = flat.gather(2, index).reshape(b, t, n, p)
    return hit.permute(0, 2, 1, 3) & inside, inside


def candidate_hazards(candidates: torch.Tensor, road: torch.Tensor, agents: torch.Tensor, cfg: CoPhyConfig):
    """Candidates (B, N, T, 3) rear-axle poses in the current ego frame, ``hazard_road`` (B, Hh, Wh) and
    ``hazard_agents`` (B, T, Hh, Wh) -> ``collision`` and ``off_road`` (B, N) float, 1 where it happens at some
    pose."""
    poses = candidates.float()
    heading = poses[..., 2]
    cos, sin = torch.cos(heading)[..., None], torch.sin(heading)[..., None]  # (B, N, T, 1)
    cx = poses[..., 0, None] + cos * cfg.ego_rear_axle_to_center  # the box centre
    cy = poses[..., 1, None] + sin * cfg.ego_rear_axle_to_center

    def place(local: torch.Tensor) -> torch.Tensor:  # (P, 2) box frame -> (B, N, T, P, 2) ego frame
        u, v = local[:, 0].to(poses), local[:, 1].to(poses)
        return torch.stack([cx + cos * u - sin * v, cy + sin * u + cos * v], dim=-1)

    body = place(_box_points(cfg.ego_length, cfg.ego_width, 0.0))
    core = place(_box_points(cfg.ego_length, cfg.ego_width, DRIVABLE_TOLERANCE))
    hit, _ = _lookup(agents.to(poses.device), body, cfg)
    on_road, inside = _lookup(road.to(poses.device)[:, None], core, cfg)
    collision = hit.flatten(2).any(-1)
    off_road = (inside & ~on_road).flatten(2).any(-1)
    return collision.float(), off_road.float()
