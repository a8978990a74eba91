"""Open-loop planning metrics against ground-truth geometry: L2 at 1/2/3 s, collision and off-road rates.

Collisions: the ego footprint at each planned pose against every annotated agent box of the frame at that
time (moved into the current ego frame).  Off-road: a footprint that is not inside the drivable area
(lane, lane-connector and intersection polygons from the map, 0.3 m tolerance).  Both are per trajectory
(any pose).  These are the nuScenes-style open-loop metrics, not NAVSIM's PDM score.
"""

from __future__ import annotations

from collections import defaultdict
from typing import Dict, Iterable, List, Mapping, Optional

import numpy as np
import torch
from shapely.geometry import Polygon
from shapely.ops import unary_union
from torch.utils.data import DataLoader
from tqdm import tqdm

from cophy_agent.config import CoPhyConfig
from cophy_agent.data.bev import ego_boxes
from cophy_agent.data.hazard import DRIVABLE_TOLERANCE, drivable_polygons
from cophy_agent.geometry import box_corners, global_to_local, local_to_global

L2_TIMES = (1.0, 2.0, 3.0)


def footprints(poses: np.ndarray, cfg: CoPhyConfig) -> List[Polygon]:
    """Ego footprints for rear-axle poses (T, 3)."""
    boxes = ego_boxes(np.asarray(poses, dtype=np.float64), cfg)  # (T, 5)
    corners = box_corners(boxes[:, 0], boxes[:, 1], boxes[:, 2], boxes[:, 3], boxes[:, 4])
    return [Polygon(c4) for c4 in corners]


class SceneGeometry:
    """What the metrics need from a scene, in the current ego frame: agent boxes per future pose, drivable area."""

    def __init__(self, scene, cfg: CoPhyConfig):
        meta = scene.scene_metadata
        cur = meta.num_history_frames - 1
        ego_now = np.asarray(scene.frames[cur].ego_status.ego_pose, dtype=np.float64)
        self.expert = np.asarray(scene.get_future_trajectory(cfg.num_poses).poses, dtype=np.float64)
        self.boxes: List[List[Polygon]] = []
        for i in range(cfg.num_poses):
            frame = scene.frames[cur + 1 + i]
            ann = frame.annotations
            boxes = np.asarray(ann.boxes, dtype=np.float64).reshape(-1, 7)
            polys = []
            if len(boxes):
                ego_then = np.asarray(frame.ego_status.ego_pose, dtype=np.float64)
                poses = global_to_local(local_to_global(boxes[:, [0, 1, 6]], ego_then), ego_now)
                corners = box_corners(poses[:, 0], poses[:, 1], poses[:, 2], boxes[:, 3], boxes[:, 4])
                polys = [Polygon(c4) for c4 in corners]
            self.boxes.append(polys)
        polys = [Polygon(p) for p in drivable_polygons(scene.map_api, ego_now, 80.0)]
        self.drivable = unary_union(polys).buffer(DRIVABLE_TOLERANCE) if polys else Polygon()

    def collides(self, traj: np.ndarray, cfg: CoPhyConfig) -> bool:
        return any(fp.intersects(b) for fp, boxes in zip(footprints(traj, cfg), self.boxes) for b in boxes)

    def off_road(self, traj: np.ndarray, cfg: CoPhyConfig) -> bool:
        return any(not self.drivable.contains(fp) for fp in footprints(traj, cfg))


def trajectory_metrics(traj: np.ndarray, geo: SceneGeometry, cfg: CoPhyConfig) -> Dict[str, float]:
    err = np.linalg.norm(traj[:, :2] - geo.expert[:, :2], axis=-1)
    out = {f"l2_{t:g}s": float(err[int(round(t / cfg.interval_length)) - 1]) for t in L2_TIMES}
    out["l2_avg"] = float(np.mean([out[f"l2_{t:g}s"] for t in L2_TIMES]))
    out["collision"] = float(geo.collides(traj, cfg))
    out["off_road"] = float(geo.off_road(traj, cfg))
    return out


def aggregate(rows: Iterable[Dict[str, float]]) -> Dict[str, float]:
    rows = list(rows)
    if not rows:
        return {}
    out = {k: float(np.mean([r[k] for r in rows])) for k in rows[0]}
    out["scenes"] = len(rows)
    return out


def evaluate(
    predictions: Mapping[str, np.ndarray],
    scene_loader,
    cfg: CoPhyConfig,
    families: Optional[Mapping[str, str]] = None,
    progress: bool = False,
) -> Dict:
    """Metrics of trajectories (token -> (8, 3)) over the scenes of ``scene_loader``; per family when given."""
    rows, by_family = [], defaultdict(list)
    for token in tqdm(list(predictions), desc="evaluating", unit="scene", disable=not progress):
        geo = SceneGeometry(scene_loader.get_scene_from_token(token), cfg)
        row = trajectory_metrics(np.asarray(predictions[token], dtype=np.float64), geo, cfg)
        rows.append(row)
        if families is not None:
            by_family[families[token]].append(row)
    result = aggregate(rows)
    if families is not None:
        result["per_family"] = {f: aggregate(r) for f, r in sorted(by_family.items())}
    return result


@torch.no_grad()
def predict(agent, dataset, batch_size: int = 8, progress: bool = False) -> Dict[str, np.ndarray]:
    """token -> planned trajectory (8, 3) for every sample of a (features, targets) dataset."""
    agent.eval()
    device = next(iter(agent.parameters()), torch.zeros(0)).device
    out: Dict[str, np.ndarray] = {}
    loader = DataLoader(dataset, batch_size=batch_size, shuffle=False)
    for features, targets in tqdm(loader, desc=f"planning ({agent.name()})", unit="batch", disable=not progress):
        features = {k: v.to(device) for k, v in features.items()}
        traj = agent.forward(features)["trajectory"].cpu().numpy()
        for token, t in zip(targets["token"], traj):
            out[token] = t
    return out
