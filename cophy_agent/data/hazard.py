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

``rl.rewards.candidate_hazards`` reads them under each candidate's ego box (torch, batched, at the grid's
pixel): a collision when a point of the box lies on an agent at its pose's time, off the road when a point of
the box shrunk by ``DRIVABLE_TOLERANCE`` lies off the drivable area (the metrics' rule: the box may stick out
0.3 m).  Points outside the grid are not judged.
"""

from __future__ import annotations

import math
from typing import Dict, List

import numpy as np
import torch

from cophy_agent import navsim_api as nav
from cophy_agent.config import CoPhyConfig
from cophy_agent.data.bev import BEVRasterizer
from cophy_agent.geometry import boxes_to_frame, points_global_to_local

DRIVABLE_LAYERS = ("LANE", "LANE_CONNECTOR", "INTERSECTION")
DRIVABLE_TOLERANCE = 0.3  # m a footprint may stick out of the drivable area (here and in eval.metrics)


def drivable_polygons(map_api, ego_pose: np.ndarray, radius: float) -> List[np.ndarray]:
    """Exterior rings (each (P, 2), ego frame of ``ego_pose`` (3,) global) of the lanes, lane connectors and
    intersections within ``radius`` m: the drivable area of the demo's metrics and of the hazard maps."""
    L = nav.SemanticMapLayer
    objects = map_api.get_proximal_map_objects(
        nav.Point2D(float(ego_pose[0]), float(ego_pose[1])), radius, [getattr(L, n) for n in DRIVABLE_LAYERS]
    )
    return [
        points_global_to_local(np.asarray(o.polygon.exterior.coords), ego_pose)
        for objs in objects.values()
        for o in objs
        if not o.polygon.is_empty
    ]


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
    reach = math.hypot(max(abs(cfg.hazard_min_x), abs(cfg.hazard_max_x)), cfg.hazard_half_width)
    road = raster.polygons_mask(drivable_polygons(scene.map_api, ego_now, reach)).astype(np.uint8)
    agents = np.zeros((cfg.num_poses, *raster.shape), dtype=np.uint8)
    for i in range(cfg.num_poses):
        frame = scene.frames[current + 1 + i]
        boxes = np.asarray(frame.annotations.boxes, dtype=np.float64).reshape(-1, 7)
        moved = boxes_to_frame(boxes, np.asarray(frame.ego_status.ego_pose, dtype=np.float64), ego_now)
        agents[i] = raster.boxes_mask(moved[:, [0, 1, 6, 3, 4]])
    return {"hazard_road": torch.from_numpy(road), "hazard_agents": torch.from_numpy(agents)}
