"""``CoPhyTargetBuilder``: expert trajectory, agent boxes, current and future BEV semantic maps."""

from __future__ import annotations

from typing import Dict, Tuple

import numpy as np
import torch

from cophy_agent import navsim_api as nav
from cophy_agent.config import CoPhyConfig
from cophy_agent.data.bev import BEVRasterizer
from cophy_agent.data.hazard import hazard_maps
from cophy_agent.geometry import boxes_to_frame

# the builder's names in a cache: without and with the hazard maps (phy_hazard_weight > 0)
COPHY_TARGET_NAMES = ("cophy_target", "cophy_target_H")


class CoPhyTargetBuilder(nav.AbstractTargetBuilder):
    """Builds the training targets from a NAVSIM ``Scene`` (or the stand-in).

    Keys (shapes for the default config, A = ``max_agents``, K = ``wm_steps``):
      ``trajectory`` (8, 3) float32: expert poses in the current ego frame;
      ``agent_states`` (A, 5) float32 x, y, heading, length, width; ``agent_labels`` (A,) bool;
      ``agent_classes`` (A,) int64 BEV class id (static object, vehicle, pedestrian);
      ``bev_semantic_map`` (128, 256) uint8: current map, 8 classes incl. the ego box;
      ``future_bev_semantic_maps`` (K, 128, 256) uint8: static map of now + agents at the K
      world-model times moved into the current ego frame, no ego box (drawn per candidate);
      ``future_agent_states`` (K, A, 5), ``future_agent_labels`` (K, A), ``future_agent_classes`` (K, A);
      ``ego_speed`` () float32; ``token`` str (the current frame token);
      with ``phy_hazard_weight`` > 0 also ``hazard_road`` (Hh, Wh) and ``hazard_agents`` (T, Hh, Wh) uint8
      (``data.hazard``).
    The BEV map is queried once per scene (the hazard maps query their larger grid once more).
    """

    def __init__(self, config: CoPhyConfig):
        self._config = config
        self._raster = BEVRasterizer(config)

    def get_unique_name(self) -> str:
        """``cophy_target``, ``cophy_target_H`` with the hazard maps: a NAVSIM cache without them is not read as
        one with them (NAVSIM keys its target cache by this name alone)."""
        return COPHY_TARGET_NAMES[1] if self._config.phy_hazard_weight > 0 else COPHY_TARGET_NAMES[0]

    def compute_targets(self, scene) -> Dict[str, torch.Tensor]:
        cfg = self._config
        meta = scene.scene_metadata
        current = meta.num_history_frames - 1
        offsets = cfg.future_frame_offsets()
        needed = current + max(max(offsets), cfg.num_poses)
        if len(scene.frames) <= needed:
            raise ValueError(
                f"scene {meta.initial_token} has {len(scene.frames)} frames; the targets need "
                f"{needed + 1} (history {meta.num_history_frames} + {needed - current} future frames)"
            )
        trajectory = np.asarray(scene.get_future_trajectory(num_trajectory_frames=cfg.num_poses).poses)
        if trajectory.shape != (cfg.num_poses, 3) or not np.all(np.isfinite(trajectory)):
            raise ValueError(
                f"future trajectory must be finite with shape ({cfg.num_poses}, 3), got {trajectory.shape}"
            )
        frame_now = scene.frames[current]
        ego_now = np.asarray(frame_now.ego_status.ego_pose, dtype=np.float64)

        static = self._raster.static_layers(scene.map_api, ego_now)
        boxes_now, names_now = self._boxes(frame_now.annotations)
        bev_now = self._raster.draw_agents(static.copy(), boxes_now, names_now)
        self._raster.draw_ego(bev_now, np.zeros(3))
        states, labels, classes = self._agent_states(boxes_now, names_now)

        future_maps, future_states, future_labels, future_classes = [], [], [], []
        for offset in offsets:
            frame = scene.frames[current + offset]
            boxes, names = self._boxes(frame.annotations)
            boxes = boxes_to_frame(boxes, np.asarray(frame.ego_status.ego_pose, dtype=np.float64), ego_now)
            future_maps.append(self._raster.draw_agents(static.copy(), boxes, names))
            s, lab, cls = self._agent_states(boxes, names)
            future_states.append(s)
            future_labels.append(lab)
            future_classes.append(cls)

        speed = float(np.hypot(*np.asarray(frame_now.ego_status.ego_velocity, dtype=np.float64)[:2]))
        hazards = hazard_maps(scene, cfg) if cfg.phy_hazard_weight > 0 else {}
        return {
            **hazards,
            "trajectory": torch.from_numpy(trajectory.astype(np.float32)),
            "agent_states": torch.from_numpy(states),
            "agent_labels": torch.from_numpy(labels),
            "agent_classes": torch.from_numpy(classes),
            "bev_semantic_map": torch.from_numpy(bev_now),
            "future_bev_semantic_maps": torch.from_numpy(np.stack(future_maps)),
            "future_agent_states": torch.from_numpy(np.stack(future_states)),
            "future_agent_labels": torch.from_numpy(np.stack(future_labels)),
            "future_agent_classes": torch.from_numpy(np.stack(future_classes)),
            "ego_speed": torch.tensor(speed, dtype=torch.float32),
            "token": meta.initial_token,
        }

    # ------------------------------------------------------------------ helpers
    @staticmethod
    def _boxes(annotations) -> Tuple[np.ndarray, list]:
        boxes = np.asarray(annotations.boxes, dtype=np.float64).reshape(-1, 7)
        names = list(annotations.names)
        if len(names) != len(boxes):
            raise ValueError(f"annotations have {len(boxes)} boxes but {len(names)} names")
        if not np.all(np.isfinite(boxes)):
            raise ValueError("annotation boxes contain NaN or inf")
        return boxes, names

    def _agent_states(self, boxes: np.ndarray, names: list) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Nearest ``max_agents`` boxes inside the LiDAR range as (A, 5), labels (A,), classes (A,)."""
        cfg = self._config
        ids = cfg.bev_class_ids
        kind_of = {n: ids[label] for label, kinds in cfg.agent_class_names.items() for n in kinds}
        states = np.zeros((cfg.max_agents, 5), dtype=np.float32)
        labels = np.zeros(cfg.max_agents, dtype=bool)
        classes = np.zeros(cfg.max_agents, dtype=np.int64)
        keep = [
            i
            for i, n in enumerate(names)
            if n in kind_of
            and cfg.lidar_min_x <= boxes[i, 0] <= cfg.lidar_max_x
            and cfg.lidar_min_y <= boxes[i, 1] <= cfg.lidar_max_y
        ]
        keep.sort(key=lambda i: float(np.hypot(boxes[i, 0], boxes[i, 1])))
        for slot, i in enumerate(keep[: cfg.max_agents]):
            states[slot] = boxes[i, [0, 1, 6, 3, 4]]
            labels[slot] = True
            classes[slot] = kind_of[names[i]]
        return states, labels, classes
