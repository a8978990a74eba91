"""Shared inputs of the benchmark scripts: random features, targets and a random trajectory vocabulary.

Not a benchmark itself; ``bench_training.py`` and ``bench_profile.py`` import it (run them from the repository
root or with ``scripts/`` on ``sys.path``).
"""

from __future__ import annotations

import os
import subprocess
import tempfile
import time
from typing import Callable, Dict

import torch

from cophy_agent.config import CoPhyConfig


def load_line() -> str:
    """The machine's load averages (``uptime``), printed beside timings on a shared machine."""
    try:
        return subprocess.run(["uptime"], capture_output=True, text=True, check=False).stdout.strip()
    except OSError:
        return "uptime unavailable"


def timed(fn: Callable, repeats: int, *args) -> float:
    """Median seconds of ``fn(*args)`` over ``repeats`` runs after one warm-up."""
    fn(*args)
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn(*args)
        times.append(time.perf_counter() - t0)
    return sorted(times)[len(times) // 2]


def random_features(cfg: CoPhyConfig, b: int, seed: int = 0) -> Dict[str, torch.Tensor]:
    """Camera (B, 3, H, W), LiDAR (B, 1, h, w) and status (B, 8) features of the config's sizes."""
    g = torch.Generator().manual_seed(seed)
    return {
        "camera_feature": torch.rand(b, 3, cfg.camera_height, cfg.camera_width, generator=g),
        "lidar_feature": torch.rand(b, cfg.lidar_history_frames, *cfg.lidar_hw, generator=g),
        "status_feature": torch.rand(b, cfg.status_dim, generator=g),
    }


def random_semantic_maps(cfg: CoPhyConfig, shape, seed: int = 0) -> torch.Tensor:
    """Class-id maps (*shape, H, W): a road band with random 4 x 2 m vehicles and static objects on walkway.

    Enough structure for the rewards to find obstacles, drivable area and agent boundaries (timing only)."""
    g = torch.Generator().manual_seed(seed)
    h, w, size = cfg.bev_pixel_height, cfg.bev_pixel_width, cfg.bev_pixel_size
    ids = cfg.bev_class_ids
    y = (torch.arange(w) + 0.5 - w / 2) * size  # (W,)
    x = (torch.arange(h) + 0.5) * size  # (H,)
    n = int(torch.tensor(shape).prod()) if len(shape) else 1
    sem = torch.full((n, h, w), ids["walkway"], dtype=torch.uint8)
    sem[:, :, y.abs() < 6.0] = ids["road"]
    for i in range(n):
        for _ in range(6):
            x0 = float(torch.rand(1, generator=g)) * 28.0
            y0 = float(torch.rand(1, generator=g)) * 20.0 - 10.0
            cls = "vehicle" if abs(y0) < 6.0 else "static_object"
            rows = (x >= x0) & (x < x0 + 4.0)
            cols = (y >= y0) & (y < y0 + 2.0)
            sem[i][rows[:, None] & cols[None]] = ids[cls]
    return sem.view(*shape, h, w)


def random_targets(cfg: CoPhyConfig, b: int, seed: int = 0) -> Dict[str, torch.Tensor]:
    """The targets ``il_losses`` and GRPO read, with a random ``cognitive_prior`` (B, cognitive_dim)."""
    g = torch.Generator().manual_seed(seed)
    t = torch.arange(1, cfg.num_poses + 1, dtype=torch.float32) * cfg.interval_length
    traj = torch.zeros(b, cfg.num_poses, 3)
    traj[..., 0] = (2.0 + 8.0 * torch.rand(b, 1, generator=g)) * t  # 2-10 m/s straight ahead
    return {
        "trajectory": traj,
        "bev_semantic_map": random_semantic_maps(cfg, (b,), seed),
        "future_bev_semantic_maps": random_semantic_maps(cfg, (b, cfg.wm_steps), seed + 1),
        "cognitive_prior": torch.randn(b, cfg.cognitive_dim, generator=g),
        **random_agent_boxes(cfg, b, g),
    }


def random_agent_boxes(cfg: CoPhyConfig, b: int, g: torch.Generator) -> Dict[str, torch.Tensor]:
    """The agent-box targets (``data.targets``; the detector loss of ``agent_forecast`` reads them): a third of
    ``max_agents`` boxes present, 4 x 2 m vehicles ahead within +-10 m."""
    a = cfg.max_agents
    states = torch.zeros(b, a, 5)
    states[..., 0] = 30.0 * torch.rand(b, a, generator=g)
    states[..., 1] = 20.0 * torch.rand(b, a, generator=g) - 10.0
    states[..., 3], states[..., 4] = 4.0, 2.0
    return {
        "agent_states": states,
        "agent_labels": torch.arange(a).expand(b, a) < a // 3,
        "agent_classes": torch.full((b, a), cfg.bev_class_ids["vehicle"], dtype=torch.long),
    }


def random_prototypes(cfg: CoPhyConfig, seed: int = 0) -> torch.Tensor:
    """N plausible trajectories (N, T, 3): constant speed 0-15 m/s and yaw rate -0.3..0.3 rad/s."""
    g = torch.Generator().manual_seed(seed)
    n = cfg.num_prototypes
    dt = cfg.interval_length
    speed = 15.0 * torch.rand(n, 1, generator=g)
    yaw_rate = 0.6 * torch.rand(n, 1, generator=g) - 0.3
    heading = yaw_rate * torch.arange(1, cfg.num_poses + 1) * dt  # (N, T)
    x = torch.cumsum(speed * torch.cos(heading) * dt, dim=1)
    y = torch.cumsum(speed * torch.sin(heading) * dt, dim=1)
    return torch.stack([x, y, heading], dim=-1)


def random_vocab_file(cfg: CoPhyConfig, seed: int = 0) -> str:
    """Write ``random_prototypes`` to a temporary .npy vocabulary and return its path."""
    from cophy_agent.data.vocabulary import save_vocabulary

    folder = tempfile.mkdtemp(prefix="cophy_bench_")
    path = os.path.join(folder, "vocab.npy")
    save_vocabulary(path, random_prototypes(cfg, seed).numpy(), {"source": "random (benchmark)"})
    return path


def navsim_transfuser(b: int, seed: int = 0):
    """NAVSIM's own ``TransfuserModel`` (random weights; its image backbone asks timm for pretrained weights, which
    are switched off here: no hub), its config and random features of its shapes at batch ``b``; None where NAVSIM
    is not importable."""
    try:
        import timm
        from navsim.agents.transfuser.transfuser_config import TransfuserConfig
        from navsim.agents.transfuser.transfuser_model import TransfuserModel
        from nuplan.planning.simulation.trajectory.trajectory_sampling import TrajectorySampling
    except ImportError:
        return None
    create = timm.create_model
    timm.create_model = lambda *a, **kw: create(*a, **{**kw, "pretrained": False})
    try:
        config = TransfuserConfig()
        model = TransfuserModel(TrajectorySampling(time_horizon=4, interval_length=0.5), config)
    finally:
        timm.create_model = create
    g = torch.Generator().manual_seed(seed)
    h, w = config.lidar_resolution_height, config.lidar_resolution_width
    features = {
        "camera_feature": torch.rand(b, 3, config.camera_height, config.camera_width, generator=g),
        "lidar_feature": torch.rand(b, config.lidar_seq_len, h, w, generator=g),
        "status_feature": torch.rand(b, 8, generator=g),
    }
    return model, config, features
