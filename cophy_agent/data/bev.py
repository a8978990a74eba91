"""BEV semantic rasterisation (opencv on shapely geometry), TransFuser's pixel convention.

The BEV map has ``bev_pixel_height`` rows and ``bev_pixel_width`` columns
(128 x 256 at 0.25 m by default): row = x / size (x forward from the rear axle, 0..32 m: up to the LiDAR
window's ``lidar_max_x``), col = y / size + width / 2 (y to the left, -32..32 m).  This is the array
layout of NAVSIM's TransFuser target, so maps and checkpoints transfer.
Displayed with forward up and left on the left, use :func:`bev_to_display`.
"""

from __future__ import annotations

from typing import Dict, Optional, Sequence, Tuple

import cv2
import numpy as np

from cophy_agent import navsim_api as nav
from cophy_agent.config import CoPhyConfig
from cophy_agent.geometry import box_corners, points_global_to_local

ROAD_LAYERS = ("LANE", "INTERSECTION")
WALKWAY_LAYERS = ("WALKWAYS",)
CENTERLINE_LAYERS = ("LANE", "LANE_CONNECTOR")


class BEVRasterizer:
    """Rasterises map objects and boxes into the agent's BEV grid."""

    def __init__(self, config: CoPhyConfig, grid: Optional[Tuple[int, int, float, float, float]] = None):
        """``grid`` (rows, cols, metres per pixel, x of row 0's edge, y of column 0's edge) replaces the BEV
        map's grid (``bev_pixel_height`` x ``bev_pixel_width`` at ``bev_pixel_size`` from x = 0, y = -width / 2)."""
        self.config = config
        if grid is None:
            size = config.bev_pixel_size
            grid = (config.bev_pixel_height, config.bev_pixel_width, size, 0.0, -config.bev_pixel_width * size / 2.0)
        rows, cols, self.size, self.min_x, self.min_y = grid
        self.shape = (int(rows), int(cols))
        self.ids = config.bev_class_ids

    # ------------------------------------------------------------------ geometry -> pixels
    def to_pixels(self, xy: np.ndarray) -> np.ndarray:
        """Ego-frame points (..., 2) to opencv points (..., 2) = (col, row), int32."""
        col = xy[..., 1] / self.size - self.min_y / self.size
        row = xy[..., 0] / self.size - self.min_x / self.size
        return np.stack([col, row], axis=-1).astype(np.int32)

    def polygons_mask(self, polygons: Sequence[np.ndarray]) -> np.ndarray:
        """Filled polygons (each (P, 2) ego frame) as a bool mask (H, W): their union.  Each is filled on its own,
        as NAVSIM's TransFuser target does: one ``cv2.fillPoly`` call over several polygons fills by the even-odd
        rule, which leaves where two overlap empty."""
        mask = np.zeros(self.shape, dtype=np.uint8)
        for p in polygons:
            if len(p) >= 3:
                cv2.fillPoly(mask, [self.to_pixels(p).reshape(-1, 1, 2)], color=255)
        return mask > 0

    def lines_mask(self, lines: Sequence[np.ndarray]) -> np.ndarray:
        """Polylines (each (P, 2) ego frame) as a bool mask (H, W)."""
        mask = np.zeros(self.shape, dtype=np.uint8)
        pts = [self.to_pixels(p).reshape(-1, 1, 2) for p in lines if len(p) >= 2]
        if pts:
            cv2.polylines(mask, pts, isClosed=False, color=255, thickness=self.config.bev_centerline_thickness)
        return mask > 0

    def boxes_mask(self, boxes: np.ndarray) -> np.ndarray:
        """Oriented boxes (N, 5) x, y, heading, length, width as a bool mask (H, W)."""
        if len(boxes) == 0:
            return np.zeros(self.shape, dtype=bool)
        corners = box_corners(boxes[:, 0], boxes[:, 1], boxes[:, 2], boxes[:, 3], boxes[:, 4])  # (N, 4, 2)
        return self.polygons_mask(list(corners))

    # ------------------------------------------------------------------ scene layers
    def static_layers(self, map_api, ego_pose: np.ndarray) -> np.ndarray:
        """Road, walkway and centreline classes (H, W) uint8 from ONE map query around ``ego_pose`` (3,) global."""
        L = nav.SemanticMapLayer
        layers = sorted({getattr(L, n) for n in ROAD_LAYERS + WALKWAY_LAYERS + CENTERLINE_LAYERS}, key=int)
        objects = map_api.get_proximal_map_objects(
            nav.Point2D(float(ego_pose[0]), float(ego_pose[1])), self.config.bev_map_query_radius, layers
        )

        def polygons(names):
            out = []
            for n in names:
                for obj in objects.get(getattr(L, n), []):
                    if not obj.polygon.is_empty:
                        out.append(points_global_to_local(np.asarray(obj.polygon.exterior.coords), ego_pose))
            return out

        def centerlines(names):
            out = []
            for n in names:
                for obj in objects.get(getattr(L, n), []):
                    out.append(points_global_to_local(np.asarray(obj.baseline_path.linestring.coords), ego_pose))
            return out

        sem = np.zeros(self.shape, dtype=np.uint8)
        sem[self.polygons_mask(polygons(ROAD_LAYERS))] = self.ids["road"]
        sem[self.polygons_mask(polygons(WALKWAY_LAYERS))] = self.ids["walkway"]
        sem[self.lines_mask(centerlines(CENTERLINE_LAYERS))] = self.ids["centerline"]
        return sem

    def draw_agents(self, sem: np.ndarray, boxes: np.ndarray, names: Sequence[str]) -> np.ndarray:
        """Draw agent boxes (N, 7) NAVSIM layout (ego frame) into ``sem`` in place, by class; returns ``sem``."""
        cfg = self.config
        names = np.asarray(list(names))
        for label, kinds in cfg.agent_class_names.items():
            keep = np.isin(names, kinds) if len(names) else np.zeros(0, bool)
            if np.any(keep):
                sel = boxes[keep]
                sem[self.boxes_mask(sel[:, [0, 1, 6, 3, 4]])] = self.ids[label]
        return sem

    def ego_box(self, pose: np.ndarray) -> np.ndarray:
        """The ego footprint (5,) x, y, heading, length, width for a rear-axle pose (3,)."""
        return ego_boxes(np.asarray(pose, dtype=np.float64)[None], self.config)[0]

    def draw_ego(self, sem: np.ndarray, pose: np.ndarray) -> np.ndarray:
        """Draw the ego box at rear-axle pose (3,) (current ego frame) into ``sem`` in place."""
        sem[self.boxes_mask(self.ego_box(pose)[None])] = self.ids["ego"]
        return sem


def ego_boxes(poses: np.ndarray, config: CoPhyConfig) -> np.ndarray:
    """Ego footprints (T, 5) x, y, heading, length, width for rear-axle poses (T, 3): the box centre sits
    ``ego_rear_axle_to_center`` ahead of the rear axle."""
    d = config.ego_rear_axle_to_center
    out = np.empty((len(poses), 5), dtype=np.float64)
    out[:, 0] = poses[:, 0] + np.cos(poses[:, 2]) * d
    out[:, 1] = poses[:, 1] + np.sin(poses[:, 2]) * d
    out[:, 2] = poses[:, 2]
    out[:, 3] = config.ego_length
    out[:, 4] = config.ego_width
    return out


def bev_to_display(sem: np.ndarray) -> np.ndarray:
    """Flip a BEV array (H, W, ...) so that forward is up and left is left."""
    return sem[::-1, ::-1]


BEV_PALETTE: Dict[str, tuple] = {
    "background": (245, 245, 245),
    "road": (170, 170, 170),
    "walkway": (214, 200, 160),
    "centerline": (255, 255, 255),
    "static_object": (255, 140, 0),
    "vehicle": (40, 90, 220),
    "pedestrian": (220, 40, 40),
    "ego": (30, 170, 60),
}


def colorize(sem: np.ndarray, class_names: Sequence[str]) -> np.ndarray:
    """Class ids (H, W) to RGB (H, W, 3) uint8 with :data:`BEV_PALETTE`."""
    lut = np.array([BEV_PALETTE.get(n, (0, 0, 0)) for n in class_names], dtype=np.uint8)
    return lut[np.clip(sem.astype(np.int64), 0, len(lut) - 1)]
