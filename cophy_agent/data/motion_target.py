"""``AgentMotionTargetBuilder``: where each cell of the LiDAR grid moves by the world model's K times.

The target of the decoder skip's motion head (``decoder_skip_motion``): on the whole LiDAR grid at stride 4
(``CoPhyConfig.motion_grid_hw``, 1 m cells, rows x from ``lidar_min_x``, cols y from ``lidar_min_y``), a cell
under an agent's current box moves rigidly with that agent (matched by NAVSIM's ``track_tokens``) to its pose
at t_k, moved into the current ego frame; every other cell stays (displacement 0: the static world does not
move in the current ego frame).
"""

from __future__ import annotations

from typing import Dict

import cv2
import numpy as np
import torch

from cophy_agent import navsim_api as nav
from cophy_agent.config import CoPhyConfig
from cophy_agent.geometry import box_corners, global_to_local, local_to_global

BACKGROUND, TRACKED, UNTRACKED = 0, 1, 2  # agent_motion_cells values


class AgentMotionTargetBuilder(nav.AbstractTargetBuilder):
    """Keys (R, C = ``motion_grid_hw``, K = ``wm_steps``):
    ``agent_displacement`` (K, 2, R, C) float32: x, y displacement (m, current ego frame) of each cell by t_k;
    ``agent_motion_cells`` (K, R, C) uint8: 0 background (displacement 0), 1 a cell of an agent seen at t_k,
    2 a cell of an agent not seen at t_k (its displacement unknown: L_motion skips it)."""

    def __init__(self, config: CoPhyConfig):
        self._config = config

    def get_unique_name(self) -> str:
        return "cophy_motion_target"

    def compute_targets(self, scene) -> Dict[str, torch.Tensor]:
        cfg = self._config
        current = scene.scene_metadata.num_history_frames - 1
        frame_now = scene.frames[current]
        ego_now = np.asarray(frame_now.ego_status.ego_pose, dtype=np.float64)
        rows, cols = cfg.motion_grid_hw
        size = cfg.motion_cell_size
        # cell centres in the current ego frame
        xs = cfg.lidar_min_x + (np.arange(rows) + 0.5) * size
        ys = cfg.lidar_min_y + (np.arange(cols) + 0.5) * size
        centres = np.stack(np.meshgrid(xs, ys, indexing="ij"), axis=-1)  # (R, C, 2)

        ann = frame_now.annotations
        boxes = np.asarray(ann.boxes, dtype=np.float64).reshape(-1, 7)
        kinds = set(cfg.static_object_names) | set(cfg.vehicle_names) | set(cfg.pedestrian_names)
        keep = [i for i, n in enumerate(ann.names) if n in kinds]
        owner = self._owner_map(boxes[keep], rows, cols)  # (R, C) int: index into keep, -1 background
        tracks_now = [ann.track_tokens[i] for i in keep]

        offsets = cfg.future_frame_offsets()
        displacement = np.zeros((len(offsets), 2, rows, cols), dtype=np.float32)
        cells = np.zeros((len(offsets), rows, cols), dtype=np.uint8)
        agent_cells = owner >= 0
        for k, offset in enumerate(offsets):
            frame = scene.frames[current + offset]
            future = frame.annotations
            index_of = {t: i for i, t in enumerate(future.track_tokens)}
            fboxes = np.asarray(future.boxes, dtype=np.float64).reshape(-1, 7)
            ego_then = np.asarray(frame.ego_status.ego_pose, dtype=np.float64)
            cells[k][agent_cells] = UNTRACKED
            for a, i in enumerate(keep):
                j = index_of.get(tracks_now[a])
                if j is None:
                    continue
                now = boxes[i, [0, 1, 6]]
                then = global_to_local(local_to_global(fboxes[j, [0, 1, 6]][None], ego_then), ego_now)[0]
                mask = owner == a
                rel = centres[mask] - now[:2]  # (M, 2) cell offsets from the agent's centre now
                turn = then[2] - now[2]
                c, s = np.cos(turn), np.sin(turn)
                moved = then[:2] + np.stack([c * rel[:, 0] - s * rel[:, 1], s * rel[:, 0] + c * rel[:, 1]], -1)
                delta = moved - centres[mask]  # (M, 2)
                displacement[k, 0][mask] = delta[:, 0]
                displacement[k, 1][mask] = delta[:, 1]
                cells[k][mask] = TRACKED
        return {
            "agent_displacement": torch.from_numpy(displacement),
            "agent_motion_cells": torch.from_numpy(cells),
        }

    def _owner_map(self, boxes: np.ndarray, rows: int, cols: int) -> np.ndarray:
        """(R, C) int32: the index of the box (N, 7) covering each cell (smaller boxes drawn last, on top; a
        box smaller than a cell still owns the cell of its centre), -1 where none."""
        cfg = self._config
        size = cfg.motion_cell_size
        owner = np.full((rows, cols), -1, dtype=np.int32)
        if len(boxes) == 0:
            return owner
        corners = box_corners(boxes[:, 0], boxes[:, 1], boxes[:, 6], boxes[:, 3], boxes[:, 4])  # (N, 4, 2)
        order = np.argsort(-(boxes[:, 3] * boxes[:, 4]), kind="stable")
        for i in order:
            # opencv points are (col, row) in cells
            pts = np.stack(
                [(corners[i, :, 1] - cfg.lidar_min_y) / size, (corners[i, :, 0] - cfg.lidar_min_x) / size], axis=-1
            )
            cv2.fillPoly(owner, [np.round(pts - 0.5).astype(np.int32).reshape(-1, 1, 2)], color=int(i))
            r = int(np.floor((boxes[i, 0] - cfg.lidar_min_x) / size))
            c = int(np.floor((boxes[i, 1] - cfg.lidar_min_y) / size))
            if 0 <= r < rows and 0 <= c < cols:
                owner[r, c] = i
        return owner
