"""Where a CoPhy plan loses to the expert: the refiner (its candidates) or the selection (its choice).

For each scene of a dataset, L2 to the expert per pose of four trajectories: the selected one, the best of
the N refined candidates (an oracle choice), the refined candidate of the prototype nearest the expert (the
one L_traj trains) and that prototype unrefined.  If the nearest prototype's refined candidate is no better
than the prototype, the refiner is not learning; if the best candidate is much better than the selected one,
the scores are the bottleneck.  With the refiner's kinematic prior a fifth row, T_kin itself (the ego-status
regression every candidate's first second follows).
"""

from __future__ import annotations

from typing import Dict

import torch

from cophy_agent.losses import trajectory_distance

ROWS = ("selected", "best_candidate", "nearest_prototype_refined", "nearest_prototype")
KINEMATIC_ROW = "kinematic_prior"  # T_kin, only with refiner_kinematic_prior


@torch.no_grad()
def candidate_decomposition(agent, dataset, batch_size: int = 16) -> Dict:
    """Mean L2 (m) per pose (T,) of each row of ``ROWS`` over ``dataset`` (features, targets) pairs, the share
    of scenes where the selected candidate is the nearest prototype's, and the mean pairwise spread (m) of the
    candidates' and the prototypes' final positions."""
    agent.eval()
    model = agent.model
    keys = ROWS + ((KINEMATIC_ROW,) if agent.config.refiner_kinematic_prior else ())
    sums = {k: 0.0 for k in keys}
    same, spread_c, spread_p, count = 0.0, 0.0, 0.0, 0
    for features, targets in torch.utils.data.DataLoader(dataset, batch_size=batch_size):
        out = agent(features)
        expert = targets["trajectory"].to(out["candidates"])  # (B, T, 3)
        b = expert.shape[0]
        rows = torch.arange(b)
        cands = out["candidates"]  # (B, N, T, 3)
        protos = model.prototypes[None].expand(b, -1, -1, -1)  # (B, N, T, 3)
        nearest = trajectory_distance(protos, expert).argmin(dim=1)  # (B,)
        picked = {
            "selected": out["trajectory"],
            "best_candidate": cands[rows, trajectory_distance(cands, expert).argmin(dim=1)],
            "nearest_prototype_refined": cands[rows, nearest],
            "nearest_prototype": protos[rows, nearest],
        }
        if KINEMATIC_ROW in sums:
            picked[KINEMATIC_ROW] = out["kinematic_trajectory"]  # (B, T, 3)
        for key, traj in picked.items():
            sums[key] = sums[key] + (traj[..., :2] - expert[..., :2]).norm(dim=-1).sum(dim=0)  # (T,)
        same += float((out["selected_index"] == nearest).sum())
        spread_c += float(torch.cdist(cands[:, :, -1, :2], cands[:, :, -1, :2]).mean(dim=(1, 2)).sum())
        spread_p += float(torch.cdist(protos[:, :, -1, :2], protos[:, :, -1, :2]).mean(dim=(1, 2)).sum())
        count += b
    if count == 0:
        raise ValueError("candidate_decomposition got an empty dataset: pass the tokens of a non-empty split")
    return {
        "l2_per_pose": {k: (v / count).tolist() for k, v in sums.items()},
        "selected_is_nearest": same / count,
        "final_spread_candidates": spread_c / count,
        "final_spread_prototypes": spread_p / count,
        "scenes": count,
    }


def decomposition_markdown(result: Dict, interval: float) -> str:
    """A table of L2 at 1, 2, 3 and 4 s per row (poses every ``interval`` seconds)."""
    secs = (1, 2, 3, 4)
    idx = [round(s / interval) - 1 for s in secs]
    lines = ["| trajectory | " + " | ".join(f"L2 {s} s" for s in secs) + " |", "|---" * (len(secs) + 1) + "|"]
    for key in result["l2_per_pose"]:
        vals = result["l2_per_pose"][key]
        cells = " | ".join(f"{vals[i]:.2f}" for i in idx if i < len(vals))
        lines.append(f"| {key.replace('_', ' ')} | {cells} |")
    lines.append("")
    lines.append(
        f"selected = nearest prototype's candidate in {result['selected_is_nearest']:.0%} of {result['scenes']} scenes;"
        f" spread of final positions: candidates {result['final_spread_candidates']:.1f} m, prototypes"
        f" {result['final_spread_prototypes']:.1f} m"
    )
    return "\n".join(lines) + "\n"
