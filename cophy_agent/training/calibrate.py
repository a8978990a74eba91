"""Calibrating the selection threshold psi on the validation split (the paper gives no value).

Candidates with s_co >= psi are eligible and the highest s_phy among them is chosen; psi = -1 keeps every
candidate (pure physical score).  We pick the psi of a grid with the lowest mean L2 to the expert on
validation, and write it to ``<run>/selection.json``, which ``load_trained_agent`` applies.  The safety
check's thresholds are not calibrated: a cut at Youden's J on validation (collision 0.19) cut collisions
0.04 -> 0.02 but raised off-road 0.20 -> 0.24 and lowered the proxy PDMS 0.766 -> 0.741 (docs/results.md,
"After the fixes").
"""

from __future__ import annotations

import dataclasses
import json
import os
from typing import Dict, Sequence

import torch
from torch.utils.data import DataLoader

from cophy_agent.io_utils import atomic_write_text
from cophy_agent.losses import trajectory_distance
from cophy_agent.model.selection import hierarchical_select, shortlisted_only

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
        s_co.append(shortlisted_only(out["s_co"], out.get("rolled")))  # never eligible outside the shortlist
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


def apply_threshold(agent, psi: float) -> None:
    """Set psi on a built agent (its config and its model share the value)."""
    agent._config = dataclasses.replace(agent._config, selection_threshold=float(psi))
    agent.model.cfg = agent._config


def save_selection(run_dir: str, result: Dict) -> str:
    path = os.path.join(run_dir, "selection.json")
    atomic_write_text(path, json.dumps(result, indent=2))
    return path
