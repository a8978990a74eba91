"""Pictures: BEV semantic maps (current and future) with trajectories, the stitched camera, the vocabulary."""

from __future__ import annotations

import os
import textwrap
from typing import Dict, Optional, Sequence

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.patches import Patch  # noqa: E402

from cophy_agent.config import CoPhyConfig  # noqa: E402
from cophy_agent.data.bev import BEV_PALETTE, bev_to_display, colorize  # noqa: E402


def _bev_extent(cfg: CoPhyConfig):
    half_w = cfg.bev_pixel_width * cfg.bev_pixel_size / 2.0
    return (half_w, -half_w, 0.0, cfg.bev_pixel_height * cfg.bev_pixel_size)  # left=+y, right=-y


def draw_bev(ax, sem: np.ndarray, cfg: CoPhyConfig, title: str = "") -> None:
    """Show a BEV class map (H, W) forward-up, left-left, in metres; the axis limits stay on the map."""
    extent = _bev_extent(cfg)
    ax.imshow(colorize(bev_to_display(np.asarray(sem)), cfg.bev_class_names), extent=extent, interpolation="nearest")
    ax.set_xlim(extent[0], extent[1])
    ax.set_ylim(extent[2], extent[3])
    ax.set_autoscale_on(False)
    ax.set_xlabel("y [m] (left +)")
    ax.set_ylabel("x [m] (forward)")
    if title:
        ax.set_title(title, fontsize=9)


def draw_trajectory(
    ax,
    poses: np.ndarray,
    style: str = "-o",
    color: str = "k",
    label: Optional[str] = None,
    lw: float = 1.5,
    ms: float = 3.0,
    alpha: float = 1.0,
) -> None:
    """Plot poses (T, 3) on a BEV axis from :func:`draw_bev` (the origin, the ego rear axle, is prepended)."""
    poses = np.asarray(poses)
    xy = np.concatenate([np.zeros((1, 2)), poses[:, :2]], axis=0)
    ax.plot(xy[:, 1], xy[:, 0], style, color=color, label=label, lw=lw, ms=ms, alpha=alpha)


def bev_legend(ax, cfg: CoPhyConfig) -> None:
    handles = [Patch(color=np.array(BEV_PALETTE[n]) / 255.0, label=n) for n in cfg.bev_class_names[1:]]
    ax.legend(handles=handles, loc="lower left", fontsize=6, framealpha=0.8)


def scene_figure(
    targets: Dict,
    features: Optional[Dict],
    cfg: CoPhyConfig,
    title: str = "",
    vocabulary: Optional[np.ndarray] = None,
    description: str = "",
):
    """Current and future BEV maps with the expert trajectory, and the stitched camera underneath."""
    k = len(cfg.wm_step_times)
    has_cam = features is not None and "camera_feature" in features
    has_lidar = features is not None and "lidar_feature" in features
    ncols = 1 + k + (1 if has_lidar else 0)
    fig = plt.figure(figsize=(3.2 * ncols, 6.2 if has_cam else 4.4))
    grid = fig.add_gridspec(2 if has_cam else 1, ncols, height_ratios=[3, 1.4] if has_cam else [1])
    traj = np.asarray(targets["trajectory"])
    ax = fig.add_subplot(grid[0, 0])
    draw_bev(ax, np.asarray(targets["bev_semantic_map"]), cfg, "current map (t = 0 s)")
    if vocabulary is not None:
        for proto in vocabulary:
            draw_trajectory(ax, proto, style="-", color="tab:purple", lw=0.4, ms=0, alpha=0.35)
    draw_trajectory(ax, traj, color="black", label="expert")
    bev_legend(ax, cfg)
    future = np.asarray(targets["future_bev_semantic_maps"])
    times = cfg.wm_step_times
    for i in range(k):
        ax = fig.add_subplot(grid[0, 1 + i])
        draw_bev(ax, future[i], cfg, f"future map (t = {times[i]:.1f} s)")
        draw_trajectory(ax, traj, color="black")
        step = int(round(times[i] / cfg.interval_length)) - 1
        if 0 <= step < len(traj):
            ax.plot([traj[step, 1]], [traj[step, 0]], "*", color="gold", ms=12, mec="k")
    if has_lidar:
        ax = fig.add_subplot(grid[0, ncols - 1])
        hist = np.asarray(features["lidar_feature"])[0]
        extent = (cfg.lidar_max_y, cfg.lidar_min_y, cfg.lidar_min_x, cfg.lidar_max_x)
        ax.imshow(hist[::-1, ::-1], extent=extent, cmap="gray_r", interpolation="nearest")
        draw_trajectory(ax, traj, color="tab:red")
        ax.set_title(f"LiDAR histogram (x {cfg.lidar_min_x:g}..{cfg.lidar_max_x:g} m)", fontsize=9)
        ax.set_xlabel("y [m]")
    if has_cam:
        ax = fig.add_subplot(grid[1, :])
        ax.imshow(np.asarray(features["camera_feature"]).transpose(1, 2, 0))
        ax.set_title("stitched cameras l0 | f0 | r0", fontsize=9)
        ax.axis("off")
    if title or description:
        fig.suptitle(title + ("\n" + _wrap(description, 150) if description else ""), fontsize=9)
    fig.tight_layout()
    return fig


def _wrap(text: str, width: int) -> str:
    return "\n".join(textwrap.wrap(text, width))


def vocabulary_figure(vocabulary: np.ndarray, cfg: CoPhyConfig, title: str = "trajectory vocabulary"):
    """All prototypes (N, T, 3) in the ego frame, coloured by their end heading."""
    fig, ax = plt.subplots(figsize=(5, 6))
    end_heading = vocabulary[:, -1, 2]
    cmap = plt.get_cmap("coolwarm")
    lim = max(1e-3, float(np.abs(end_heading).max()))
    for proto, h in zip(vocabulary, end_heading):
        xy = np.concatenate([np.zeros((1, 2)), proto[:, :2]])
        ax.plot(xy[:, 1], xy[:, 0], "-", color=cmap(0.5 + 0.5 * h / lim), lw=0.8)
    ax.invert_xaxis()
    ax.set_aspect("equal")
    ax.set_xlabel("y [m] (left +)")
    ax.set_ylabel("x [m] (forward)")
    ax.set_title(f"{title} (N = {len(vocabulary)})", fontsize=10)
    fig.tight_layout()
    return fig


def save(fig, path: str, dpi: int = 110, reproducible: bool = False) -> str:
    """Save a figure atomically (temp file, then rename) and close it; ``reproducible`` leaves out the software
    stamp, so that the same drawing gives the same bytes (pictures committed to docs/)."""
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    tmp = path + ".tmp.png"
    fig.savefig(tmp, dpi=dpi, metadata={"Software": None} if reproducible else None)
    plt.close(fig)
    os.replace(tmp, path)
    return path


def families_figure(items: Sequence[Dict], cfg: CoPhyConfig):
    """One row per scene: title, current BEV with expert, future map at the horizon and the stitched camera."""
    n = len(items)
    fig = plt.figure(figsize=(15, 3.3 * n))
    grid = fig.add_gridspec(n, 3, width_ratios=[1, 1, 2.6])
    for row, item in enumerate(items):
        targets, features = item["targets"], item.get("features")
        traj = np.asarray(targets["trajectory"])
        ax = fig.add_subplot(grid[row, 0])
        draw_bev(ax, np.asarray(targets["bev_semantic_map"]), cfg, f"{item['title']}: now")
        draw_trajectory(ax, traj)
        ax = fig.add_subplot(grid[row, 1])
        draw_bev(ax, np.asarray(targets["future_bev_semantic_maps"])[-1], cfg, f"t = {cfg.wm_step_times[-1]:.0f} s")
        draw_trajectory(ax, traj)
        if features is not None and "camera_feature" in features:
            ax = fig.add_subplot(grid[row, 2])
            ax.imshow(np.asarray(features["camera_feature"]).transpose(1, 2, 0))
            ax.set_title(_wrap(item.get("description", ""), 120), fontsize=7)
            ax.axis("off")
    fig.tight_layout()
    return fig


def figure_to_array(fig) -> np.ndarray:
    """Render a figure to an RGB array (H, W, 3) uint8 and close it."""
    fig.canvas.draw()
    image = np.asarray(fig.canvas.buffer_rgba())[..., :3].copy()
    plt.close(fig)
    return image


def prediction_figure(out: Dict, targets: Dict, cfg: CoPhyConfig, index: int = 0, title: str = ""):
    """One sample: candidates (coloured by s_phy), the selected and the expert trajectory on the current map;
    the selected candidate's imagined maps beside the ground-truth future maps (ego box at its poses)."""
    import torch

    from cophy_agent.losses import world_model_targets

    def arr(x):
        return x.detach().cpu().numpy() if torch.is_tensor(x) else np.asarray(x)

    k = cfg.wm_steps
    fig, axes = plt.subplots(2, 1 + k, figsize=(3.3 * (1 + k), 6.4))
    cands, s_phy = arr(out["candidates"][index]), arr(out["s_phy"][index])
    selected = arr(out["trajectory"][index])
    expert = arr(targets["trajectory"][index])
    ax = axes[0, 0]
    draw_bev(ax, arr(targets["bev_semantic_map"][index]), cfg, "candidates (s_phy), selected, expert")
    order = np.argsort(s_phy)
    cmap = plt.get_cmap("viridis")
    top = max(float(s_phy.max()), 1e-9)
    for i in order:
        draw_trajectory(ax, cands[i], style="-", color=cmap(float(s_phy[i]) / top), lw=0.6, ms=0, alpha=0.6)
    draw_trajectory(ax, expert, color="black", label="expert")
    draw_trajectory(ax, selected, color="red", label="selected")
    ax.legend(loc="lower left", fontsize=6)
    ax = axes[1, 0]
    draw_bev(ax, arr(out["bev_semantic_map"][index]).argmax(0), cfg, "decoded current map (B0)")
    draw_trajectory(ax, selected, color="red")
    if "imagined_maps" in out:
        sel = torch.as_tensor(selected)[None].float()
        gt = world_model_targets(torch.as_tensor(arr(targets["future_bev_semantic_maps"][index]))[None], sel, cfg)[0]
        imagined = arr(out["imagined_maps"][index]).argmax(1)  # (K, H, W)
        for step in range(k):
            t = cfg.wm_step_times[step]
            draw_bev(axes[0, 1 + step], gt[step].numpy(), cfg, f"ground truth t = {t:.1f} s")
            draw_bev(axes[1, 1 + step], imagined[step], cfg, f"imagined t = {t:.1f} s")
            for row in (0, 1):
                draw_trajectory(axes[row, 1 + step], selected, color="red")
    if title:
        fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    return fig


def comparison_figure(sem: np.ndarray, trajectories: Dict[str, np.ndarray], cfg: CoPhyConfig, title: str = ""):
    """One BEV map (H, W) with several labelled trajectories (each (T, 3)), e.g. expert vs IL vs IL+RL."""
    fig, ax = plt.subplots(figsize=(4.2, 3.4))
    draw_bev(ax, sem, cfg, title=title)
    colors = ("k", "tab:blue", "tab:red", "tab:green", "tab:purple", "tab:orange")
    for (label, poses), color in zip(trajectories.items(), colors):
        draw_trajectory(ax, poses, "-o", color=color, label=label)
    ax.legend(loc="upper right", fontsize=7, framealpha=0.8)
    fig.tight_layout()
    return fig


def imagination_figure(
    truth: np.ndarray, imagined: np.ndarray, trajectories: np.ndarray, labels: Sequence[str], cfg: CoPhyConfig
):
    """Imagined vs ground-truth maps of a few candidates of one scene: truth / imagined (k, K, H, W) class ids,
    trajectories (k, T, 3), a label per candidate.  One row per candidate: ground truth and imagined at each t_k."""
    k, steps = truth.shape[:2]
    fig, axes = plt.subplots(k, 2 * steps, figsize=(2.6 * 2 * steps, 2.3 * k), squeeze=False)
    for row in range(k):
        for step in range(steps):
            t = cfg.wm_step_times[step]
            for col, (maps, kind) in enumerate(((truth, "ground truth"), (imagined, "imagined"))):
                ax = axes[row, 2 * step + col]
                draw_bev(ax, maps[row, step], cfg, f"{labels[row]}\n{kind} t = {t:.0f} s")
                draw_trajectory(ax, trajectories[row], color="red", lw=1.0, ms=2.0)
                ax.set_xlabel("")
                ax.set_ylabel("")
    bev_legend(axes[0, 0], cfg)
    fig.tight_layout()
    return fig
