"""Calibrating the selection's thresholds on the validation split (the paper gives no value).

Candidates with s_co >= psi are eligible and the highest s_phy among them is chosen; psi = -1 keeps every
candidate (pure physical score).  We pick the psi of a grid with the lowest mean L2 to the expert on
validation.  With the safety check on (``safety_top_k``), the collision and off-road thresholds are the soft
scores' cut points with the largest Youden's J (TPR - FPR) against ground-truth NC / DAC over the first
``safety_top_k`` candidates of each validation scene: a soft score's scale depends on how sure the trained
decoder is, so a fixed 0.5 is no threshold (the tiny world model's collision scores lie in 0.1-0.3).  All go to
``<run>/selection.json``, which ``load_trained_agent`` applies.
"""

from __future__ import annotations

import dataclasses
import json
import os
from typing import Dict, Optional, Sequence

import numpy as np
import torch
from torch.utils.data import DataLoader

from cophy_agent.data.features import status_velocity
from cophy_agent.io_utils import atomic_write_text
from cophy_agent.losses import trajectory_distance
from cophy_agent.model.selection import hierarchical_select, preference, threshold_eligible
from cophy_agent.rl.rewards import ground_truth_rewards

PSI_GRID = (-1.0, 0.0, 0.25, 0.5, 0.75, 0.9)


@torch.no_grad()
def calibrate_threshold(agent, dataset, grid: Sequence[float] = PSI_GRID, batch_size: int = 16) -> Dict:
    """Mean L2 (over the 8 poses) of the selected candidate on ``dataset`` for every psi of ``grid``."""
    agent.eval()
    device = next(agent.parameters()).device
    dist, s_phy, s_co = [], [], []
    for features, targets in DataLoader(dataset, batch_size=batch_size):
        out = agent.model({k: v.to(device) for k, v in features.items()}, decode_imagined=False)
        dist.append(trajectory_distance(out["candidates"], targets["trajectory"].to(out["candidates"])))
        s_phy.append(out["s_phy"])
        s_co.append(out["s_co"])
    d, p, c = torch.cat(dist), torch.cat(s_phy), torch.cat(s_co)
    rows = torch.arange(len(d))
    table = {float(psi): float(d[rows, hierarchical_select(p, c, psi)].mean()) for psi in grid}
    best = min(table, key=table.get)
    return {
        "selection_threshold": best,
        "mean_l2_by_psi": table,
        "oracle_mean_l2": float(d.min(1).values.mean()),
        "samples": int(len(d)),
    }


def youden_threshold(labels: np.ndarray, scores: np.ndarray) -> Optional[float]:
    """The cut point of ``scores`` (higher = positive) with the largest TPR - FPR against bool ``labels``; None
    when the labels hold one class only."""
    from sklearn.metrics import roc_curve

    labels = np.asarray(labels, dtype=bool).ravel()
    if labels.all() or not labels.any():
        return None
    fpr, tpr, cuts = roc_curve(labels, np.asarray(scores, dtype=np.float64).ravel())
    best = int(np.argmax(tpr - fpr))
    return float(np.clip(cuts[best], 1e-6, 1.0))  # roc_curve's first cut is inf; a threshold must be > 0


@torch.no_grad()
def calibrate_safety(agent, dataset, batch_size: int = 16) -> Dict:
    """The safety check's collision and off-road thresholds (Youden's J, see the module docstring) over the
    first ``safety_top_k`` candidates in selection order of each scene of ``dataset``; a threshold whose ground
    truth has one class only keeps the config's value."""
    agent.eval()
    cfg, model = agent.config, agent.model
    device = next(agent.parameters()).device
    rows = {k: [] for k in ("collision", "offroad", "nc", "dac")}
    for features, targets in DataLoader(dataset, batch_size=batch_size):
        features = {k: v.to(device) for k, v in features.items()}
        encoded = model.encode(features)
        plan = model.plan(encoded, encoded["cognitive_vector"])
        order = preference(plan["s_phy"], threshold_eligible(plan["s_co"], cfg.selection_threshold))
        top = order.topk(min(cfg.safety_top_k, order.shape[1]), dim=1).indices  # (B, k)
        collision, offroad = model.imagined_scores(encoded, plan, top)
        cands = plan["candidates"]
        traj = cands.gather(1, top[..., None, None].expand(-1, -1, *cands.shape[2:]))  # (B, k, T, 3)
        gt = ground_truth_rewards(traj, targets, status_velocity(features["status_feature"]), cfg)
        for key, value in (("collision", collision), ("offroad", offroad), ("nc", gt["nc"]), ("dac", gt["dac"])):
            rows[key].append(value.cpu().numpy())
    arr = {k: np.concatenate(v) for k, v in rows.items()}
    out = {"safety_samples": int(arr["nc"].size)}
    for score, gt_key, field in (
        ("collision", "nc", "safety_collision_threshold"),
        ("offroad", "dac", "safety_offroad_threshold"),
    ):
        cut = youden_threshold(arr[gt_key] < 0.5, arr[score])
        out[field] = getattr(cfg, field) if cut is None else cut
        out[f"{field}_calibrated"] = cut is not None
    return out


SELECTION_FIELDS = ("selection_threshold", "safety_collision_threshold", "safety_offroad_threshold")


def apply_selection(agent, selection: Dict) -> None:
    """Set the calibrated values of ``selection`` (psi and, when present, the safety thresholds) on a built
    agent (its config and its model share them)."""
    values = {k: float(selection[k]) for k in SELECTION_FIELDS if k in selection}
    agent._config = dataclasses.replace(agent._config, **values)
    agent.model.cfg = agent._config


def apply_threshold(agent, psi: float) -> None:
    """Set psi on a built agent (its config and its model share the value)."""
    apply_selection(agent, {"selection_threshold": psi})


def save_selection(run_dir: str, result: Dict) -> str:
    path = os.path.join(run_dir, "selection.json")
    atomic_write_text(path, json.dumps(result, indent=2))
    return path
