"""Draw a command's co-moving check (``command_co_moving``, cophy_agent/model/co_moving.py) on one scene: the current
LiDAR sweep with the returns that moved forward since the previous one, the plan without the command, the command's
choice without the check and with it (the checkpoint's ``command_co_moving_pace``, or ``--pace``); in the middle the
choice without the check placed relative to the plain plan, pose by pose over the check's horizon, on the moving
returns now (pace "reference"); on the right its own poses on the moving bodies moved ahead at their measured speeds
to each pose's time (pace "measured"); red where a pose is blocked.

    python scripts/draw_co_moving.py --data W --checkpoint RUN/checkpoints/last.ckpt \
        --token f6431f69 --command "change lanes to the right" --out docs/img/co_moving.png
"""

from __future__ import annotations

import argparse
import os
import sys


def main(argv=None) -> int:
    os.environ.setdefault("HF_HUB_OFFLINE", "1")
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np
    import torch

    from cophy_agent.data.dataset import cached_dataset
    from cophy_agent.eval.metrics import footprints
    from cophy_agent.model.co_moving import (
        check_poses,
        co_moving_cover,
        forward_gaps,
        moving_returns,
        relative_poses,
        traffic_ahead,
    )
    from cophy_agent.synthetic.storage import SyntheticDataset
    from cophy_agent.training.pipeline import cache_dir_for, load_trained_agent

    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--data", required=True, help="a synthetic dataset (cophy synth / cophy demo's data folder)")
    p.add_argument("--checkpoint", required=True, help="a CoPhy checkpoint (its features must be cached)")
    p.add_argument("--split", default="test")
    p.add_argument("--token", required=True, help="the scene's token, or its first characters")
    p.add_argument("--command", required=True, help='an intent command, e.g. "change lanes to the right"')
    p.add_argument("--pace", choices=("reference", "measured", "both"), help="command_co_moving_pace of the plans")
    p.add_argument("--out", required=True, help="the picture (.png)")
    a = p.parse_args(argv)
    agent = load_trained_agent(a.checkpoint).eval()
    cfg = agent.config if a.pace is None else agent.config.replace(command_co_moving_pace=a.pace)
    if cfg.lidar_history_frames < 2:
        raise SystemExit(f"the checkpoint's lidar_history_frames is {cfg.lidar_history_frames}: the check needs 2")
    data = SyntheticDataset(a.data)
    tokens = [t for t in data.tokens(a.split) if t.startswith(a.token)]
    if len(tokens) != 1:
        raise SystemExit(f"--token {a.token!r} matches {len(tokens)} scenes of the {a.split} split; give more of it")
    features, _ = cached_dataset(agent, cache_dir_for(a.data, cfg), tokens, in_memory=True)[0]
    features = {k: v[None] for k, v in features.items()}
    plans = {}
    with torch.no_grad():
        plans["plain"] = agent(features)["trajectory"][0]  # (T, 3)
        for on in (False, True):
            agent._config = agent.model.cfg = cfg.replace(command_co_moving=on)
            plans[on] = agent(features, command=a.command)["trajectory"][0]
    agent._config = agent.model.cfg = cfg
    lidar = features["lidar_feature"].float()  # (1, F, H, W)
    check = cfg.replace(command_co_moving=True)
    gaps = forward_gaps(lidar, check)  # (1, H, W)
    moving = moving_returns(lidar, check, gaps)[0].numpy()  # (H, W)
    now = lidar[0, 0].numpy()
    ppm, horizon = cfg.lidar_pixels_per_meter, check_poses(check)

    def scatter(ax, hist, colour):
        rows, cols = np.nonzero(hist)
        ax.scatter(-(cols + 0.5) / ppm - cfg.lidar_min_y, (rows + 0.5) / ppm + cfg.lidar_min_x, s=1, c=colour)

    def returns(ax):
        scatter(ax, now > 0, "0.6")
        scatter(ax, moving > 0, "red")

    def boxes(ax, traj, colour, label, blocked=None):
        for k, fp in enumerate(footprints(np.asarray(traj), cfg)):
            x, y = fp.exterior.xy
            ax.plot(-np.asarray(y), x, color="red" if blocked is not None and blocked[k] else colour, lw=1)
        ax.plot(-np.asarray(traj)[:, 1], np.asarray(traj)[:, 0], color=colour, lw=2, label=label)

    fig, (left, middle, right) = plt.subplots(1, 3, figsize=(16, 6))
    returns(left)
    declined = torch.equal(plans[True], plans["plain"])
    boxes(left, plans["plain"], "tab:blue", "no command" + (" = the command with the check on" if declined else ""))
    boxes(left, plans[False], "tab:orange", f'"{a.command}", check off')
    if not declined and not torch.equal(plans[True], plans[False]):
        boxes(left, plans[True], "tab:green", f'"{a.command}", check on')
    left.set_title("ego frame: LiDAR now (grey), moved forward (red)")
    blocked = {}
    for pace in ("reference", "measured"):
        cover = co_moving_cover(
            plans[False][None, None], plans["plain"][None, None], lidar, check.replace(command_co_moving_pace=pace)
        )[0, 0]  # (T',)
        blocked[pace] = (cover >= check.command_co_moving_min_value).tolist()
    rel = relative_poses(plans[False][None, None], plans["plain"][None, None])[0, 0, :horizon]  # (T', 3)
    returns(middle)
    boxes(middle, rel, "tab:orange", "check off: pose minus the plain plan's", blocked=blocked["reference"])
    middle.set_title('pace "reference": minus the plain plan\'s poses')
    ahead = traffic_ahead(lidar, gaps, check)[0].numpy()  # (T', H, W)
    scatter(right, now > 0, "0.85")
    shades = plt.cm.viridis(np.linspace(0.0, 0.9, horizon))
    for k in range(horizon):
        scatter(right, ahead[k] > 0, [shades[k]])
    boxes(right, plans[False][:horizon], "tab:orange", "check off: its own poses", blocked=blocked["measured"])
    last = horizon * cfg.interval_length
    right.set_title(f'pace "measured": moved ahead (dark {cfg.interval_length:g} s .. light {last:g} s)')
    for ax, reach in ((left, (-12, 45)), (middle, (-20, 20)), (right, (-12, 45))):
        ax.set_xlim(-16, 16)
        ax.set_ylim(*reach)
        ax.set_aspect("equal")
        ax.set_xlabel("-y (m): the left of the ego on the left")
        ax.set_ylabel("x (m, forward)")
        ax.legend(loc="lower left", fontsize=8)
    fig.suptitle(
        f"co-moving check, scene {tokens[0]}: plans with pace {cfg.command_co_moving_pace!r}, red poses blocked "
        f"(first {check.command_co_moving_horizon:g} s)"
    )
    fig.tight_layout()
    os.makedirs(os.path.dirname(os.path.abspath(a.out)), exist_ok=True)
    fig.savefig(a.out, dpi=110)
    for pace, flags in blocked.items():
        print(f"pace {pace}: the choice without the check is blocked at poses {[k for k, b in enumerate(flags) if b]}")
    print(f"wrote {a.out} (the first {horizon} poses checked)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
