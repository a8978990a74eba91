"""``CoPhyFeatureBuilder``: camera, LiDAR and ego-status features in TransFuser's conventions."""

from __future__ import annotations

from typing import Dict

import cv2
import numpy as np
import torch

from cophy_agent import navsim_api as nav
from cophy_agent.config import NAVSIM_CAMERAS, CoPhyConfig
from cophy_agent.geometry import global_to_local, points_local_to_global

# layout of ``status_feature`` (8,): driving command one-hot, velocity (vx, vy), acceleration (ax, ay)
STATUS_COMMAND = slice(0, 4)
STATUS_VELOCITY = slice(4, 6)
STATUS_ACCELERATION = slice(6, 8)


def status_velocity(status: torch.Tensor) -> torch.Tensor:
    """Ego velocity (..., 2) in the current ego frame from ``status_feature`` (..., 8)."""
    return status[..., STATUS_VELOCITY]


class CoPhyFeatureBuilder(nav.AbstractFeatureBuilder):
    """Builds ``camera_feature`` (3, 256, 1024), ``lidar_feature`` (F, 256, 256) (F = ``lidar_history_frames``,
    channel 0 the current sweep) and ``status_feature`` (8,).

    Works on NAVSIM's ``AgentInput`` and on the stand-in (duck-typed: it reads
    ``ego_statuses``, ``cameras`` and ``lidars``: the last history frame, and the
    ``lidar_history_frames - 1`` frames before it for LiDAR).
    A modality switched off in the config (``use_camera`` / ``use_lidar``) is
    not built; a switched-on modality with missing data raises ``ValueError``.
    """

    def __init__(self, config: CoPhyConfig):
        self._config = config

    def get_unique_name(self) -> str:
        """``cophy_feature``, with ``_L<F>`` for F > 1 LiDAR sweeps: a NAVSIM cache of one-sweep features is not
        read as the F-sweep ones (NAVSIM keys its feature cache by this name alone)."""
        sweeps = self._config.lidar_history_frames
        return "cophy_feature" if sweeps == 1 else f"cophy_feature_L{sweeps}"

    def sensor_config(self):
        """The sensors these features read: the stitched cameras (current frame) and/or LiDAR (the last
        ``lidar_history_frames`` frames)."""
        cfg = self._config
        current = [cfg.num_history_frames - 1]
        sweeps = list(range(cfg.num_history_frames - cfg.lidar_history_frames, cfg.num_history_frames))
        flags = {name: False for name in NAVSIM_CAMERAS}
        if cfg.use_camera:
            for name in cfg.stitched_cameras:
                flags[name] = current
        return nav.SensorConfig(**flags, lidar_pc=sweeps if cfg.use_lidar else False)

    def compute_features(self, agent_input) -> Dict[str, torch.Tensor]:
        if not agent_input.ego_statuses:
            raise ValueError("agent_input.ego_statuses is empty: the AgentInput needs at least the current frame")
        features = {"status_feature": self.status_feature(agent_input.ego_statuses[-1])}
        if self._config.use_camera:
            features["camera_feature"] = self.camera_feature(agent_input.cameras[-1])
        if self._config.use_lidar:
            features["lidar_feature"] = self.lidar_sweeps(agent_input)
        return features

    # ------------------------------------------------------------------ status
    def status_feature(self, status) -> torch.Tensor:
        """Driving command (4) + velocity (2) + acceleration (2) -> (8,) float32."""
        parts = []
        for name, size in (("driving_command", 4), ("ego_velocity", 2), ("ego_acceleration", 2)):
            value = np.asarray(getattr(status, name), dtype=np.float32).reshape(-1)
            if value.shape != (size,):
                raise ValueError(f"ego status field {name} must have {size} values, got shape {value.shape}")
            if not np.all(np.isfinite(value)):
                raise ValueError(f"ego status field {name} contains NaN or inf: {value}")
            parts.append(value)
        return torch.from_numpy(np.concatenate(parts))

    # ------------------------------------------------------------------ camera
    def _image(self, cameras, name: str) -> np.ndarray:
        camera = getattr(cameras, name, None)
        image = None if camera is None else camera.image
        if image is None:
            raise ValueError(
                f"camera {name} of the current frame has no image: load it in the SensorConfig "
                "(CoPhyAgent.get_sensor_config does) or set use_camera=False to run without cameras"
            )
        image = np.asarray(image)
        if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
            raise ValueError(f"camera {name} image must be (H, W, 3) uint8, got {image.shape} {image.dtype}")
        return image

    def camera_feature(self, cameras) -> torch.Tensor:
        """Crop l0 / f0 / r0 as TransFuser does, stitch left-front-right, resize -> (3, 256, 1024) in [0, 1]."""
        cfg = self._config
        crops = []
        for name in cfg.stitched_cameras:
            image = self._image(cameras, name)
            h, w = image.shape[:2]
            r = int(round(h * cfg.camera_crop_rows))
            c = 0 if name == "cam_f0" else int(round(w * cfg.camera_crop_cols_side))
            crops.append(image[r : h - r, c : w - c])
        heights = {crop.shape[0] for crop in crops}
        if len(heights) != 1:
            raise ValueError(f"cameras {cfg.stitched_cameras} have different heights after cropping: {sorted(heights)}")
        stitched = np.concatenate(crops, axis=1)
        if stitched.shape[:2] != (cfg.camera_height, cfg.camera_width):
            stitched = cv2.resize(stitched, (cfg.camera_width, cfg.camera_height), interpolation=cv2.INTER_LINEAR)
        return torch.from_numpy(np.ascontiguousarray(stitched.transpose(2, 0, 1))).float().div_(255.0)

    # ------------------------------------------------------------------ lidar
    def lidar_sweeps(self, agent_input) -> torch.Tensor:
        """The last ``lidar_history_frames`` sweeps as histograms in the current ego frame -> (F, 256, 256),
        channel 0 the current sweep.  An older sweep is moved by its frame's ego pose relative to the current one
        (NAVSIM's AgentInput poses are already local; the relative pose is taken either way)."""
        frames = self._config.lidar_history_frames
        if len(agent_input.lidars) < frames or len(agent_input.ego_statuses) < frames:
            raise ValueError(
                f"lidar_history_frames={frames} needs {frames} history frames of lidars and ego_statuses, the "
                f"AgentInput has {len(agent_input.lidars)} and {len(agent_input.ego_statuses)}"
            )
        current = np.asarray(agent_input.ego_statuses[-1].ego_pose, dtype=np.float64)
        channels = [self.lidar_feature(agent_input.lidars[-1])]
        for back in range(1, frames):
            pose = np.asarray(agent_input.ego_statuses[-1 - back].ego_pose, dtype=np.float64)
            channels.append(self.lidar_feature(agent_input.lidars[-1 - back], global_to_local(pose, current), back))
        return torch.cat(channels, dim=0)

    def lidar_feature(self, lidar, pose=None, back: int = 0) -> torch.Tensor:
        """Histogram of points above the split height over x, y in +-32 m -> (1, 256, 256), rows = x, cols = y.
        ``pose`` (x, y, heading): the sweep's ego frame in the current one (None: it is the current sweep)."""
        cfg = self._config
        pc = None if lidar is None else lidar.lidar_pc
        frame = "the current frame" if back == 0 else f"the frame {back} back (lidar_history_frames)"
        if pc is None:
            raise ValueError(
                f"lidar_pc of {frame} is not loaded: load it in the SensorConfig "
                "or set use_lidar=False to run without LiDAR"
            )
        pc = np.asarray(pc)
        if pc.ndim != 2 or pc.shape[0] != 6:
            raise ValueError(f"lidar_pc must have shape (6, n) (x, y, z, intensity, ring, id), got {pc.shape}")
        if pc.shape[1] == 0:
            raise ValueError(f"lidar_pc of {frame} is empty (0 points)")
        xyz = pc[:3].T.astype(np.float64)
        if not np.all(np.isfinite(xyz)):
            raise ValueError(f"lidar_pc contains {int(np.sum(~np.isfinite(xyz)))} NaN or inf coordinates")
        if pose is not None:
            xyz = np.concatenate([points_local_to_global(xyz[:, :2], pose), xyz[:, 2:]], axis=1)
        xyz = xyz[xyz[:, 2] < cfg.lidar_max_height]
        above = xyz[xyz[:, 2] > cfg.lidar_split_height]
        rows, cols = cfg.lidar_hw
        xbins = np.linspace(cfg.lidar_min_x, cfg.lidar_max_x, rows + 1)
        ybins = np.linspace(cfg.lidar_min_y, cfg.lidar_max_y, cols + 1)
        hist = np.histogram2d(above[:, 0], above[:, 1], bins=(xbins, ybins))[0]
        hist = np.minimum(hist, cfg.lidar_hist_max_per_pixel) / cfg.lidar_hist_max_per_pixel
        return torch.from_numpy(hist[None].astype(np.float32))
