"""NAVSIM's scenes as its own scripts select them: a ``SceneLoader`` built from NAVSIM's Hydra training config.

``cophy vocab --navsim-split`` reads expert trajectories through it, so a user builds the vocabulary from the logs
before the first ``agent=cophy`` caching (which needs the vocabulary).  Needs NAVSIM installed.
"""

from __future__ import annotations

import inspect
from pathlib import Path
from typing import Iterable, Optional

import numpy as np
from tqdm import tqdm

from cophy_agent import navsim_api as nav
from cophy_agent.config import NAVSIM_CAMERAS, NAVSIM_LOG_SETS


def training_scene_loader(split: str, logs: str = "train", overrides: Iterable[str] = (), cameras: Iterable[str] = ()):
    """NAVSIM's ``SceneLoader`` over ``train_test_split=<split>`` (plus Hydra ``overrides``, e.g. a scene filter
    or ``train_logs=[...]``), composed from NAVSIM's ``default_training`` config as ``run_training.py`` does, its
    log names restricted to the config's ``train_logs`` (``logs="train"``), ``val_logs`` ("val") or not ("all");
    the current frame's ``cameras`` (default none) and no LiDAR.  Reads ``OPENSCENE_DATA_ROOT`` / ``NUPLAN_MAPS_ROOT`` /
    ``NAVSIM_EXP_ROOT`` like NAVSIM."""
    if logs not in NAVSIM_LOG_SETS:
        raise ValueError(f"logs must be one of {NAVSIM_LOG_SETS}, got {logs!r}")
    try:
        import navsim
        from hydra import compose, initialize_config_dir
        from hydra.utils import instantiate
        from navsim.common.dataloader import SceneLoader
    except ImportError as err:
        raise ImportError(
            f"reading NAVSIM logs needs NAVSIM and nuplan-devkit installed ({err}); see docs/navsim.md"
        ) from err
    config_dir = Path(navsim.__file__).resolve().parent / "planning" / "script" / "config" / "training"
    with initialize_config_dir(config_dir=str(config_dir), version_base=None):
        cfg = compose(config_name="default_training", overrides=[f"train_test_split={split}", *overrides])
    scene_filter = instantiate(cfg.train_test_split.scene_filter)
    if logs != "all":
        allowed = list(cfg.train_logs if logs == "train" else cfg.val_logs)
        names = scene_filter.log_names
        scene_filter.log_names = allowed if names is None else [n for n in names if n in allowed]
    kwargs = dict(
        data_path=Path(cfg.navsim_log_path),
        scene_filter=scene_filter,
        sensor_config=current_frame_cameras(cameras, scene_filter.num_history_frames),
    )
    if "original_sensor_path" in inspect.signature(SceneLoader.__init__).parameters:  # NAVSIM main
        kwargs["original_sensor_path"] = Path(cfg.original_sensor_path)
    else:  # v1.1
        kwargs["sensor_blobs_path"] = Path(cfg.sensor_blobs_path)
    return SceneLoader(**kwargs)


def current_frame_cameras(cameras: Iterable[str], num_history_frames: int):
    """A SensorConfig with ``cameras`` at the current frame (index ``num_history_frames - 1``), nothing else."""
    cameras = set(cameras)
    unknown = cameras - set(NAVSIM_CAMERAS)
    if unknown:
        raise ValueError(f"unknown camera(s) {sorted(unknown)}; NAVSIM's cameras are {NAVSIM_CAMERAS}")
    current = [num_history_frames - 1]
    return nav.SensorConfig(**{n: current if n in cameras else False for n in NAVSIM_CAMERAS}, lidar_pc=False)


def expert_trajectories(scene_loader, num_poses: int, progress: bool = True, limit: Optional[int] = None) -> np.ndarray:
    """The logged human's future trajectory (M, num_poses, 3) of every token of ``scene_loader`` (any loader with
    ``tokens`` and ``get_scene_from_token``), in the current ego frame."""
    tokens = list(scene_loader.tokens)[:limit]
    if not tokens:
        raise ValueError("the scene loader has no tokens: check the split, the scene filter and OPENSCENE_DATA_ROOT")
    out = []
    for token in tqdm(tokens, desc="expert trajectories", unit="scene", disable=not progress):
        scene = scene_loader.get_scene_from_token(token)
        out.append(np.asarray(scene.get_future_trajectory(num_trajectory_frames=num_poses).poses, dtype=np.float32))
    return np.stack(out)
