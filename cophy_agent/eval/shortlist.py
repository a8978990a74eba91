"""How much the world model's shortlist (``wm_candidates``) changes the choice.

For each scene the model plans twice with the same weights: on its shortlist (what inference runs) and with every
candidate rolled out (the shortlist set to all N).  Reported: the recall (the full rollout's choice is on the
shortlist), the agreement (both choose the same candidate) and the mean L2 to the expert of both choices.
"""

from __future__ import annotations

import contextlib
from typing import Dict

import torch
from torch.utils.data import DataLoader

from cophy_agent.losses import trajectory_distance


@contextlib.contextmanager
def full_rollout(model):
    """The model with its shortlist widened to every candidate (the pre-score still orders them), restored after."""
    cfg = model.cfg
    model.cfg = cfg.replace(wm_candidates=cfg.num_prototypes)
    try:
        yield model
    finally:
        model.cfg = cfg


@torch.no_grad()
def shortlist_recall(agent, dataset, batch_size: int = 8) -> Dict:
    """Recall and agreement of the shortlisted choice with the full rollout's over ``dataset`` (features, targets)
    pairs, and the mean final-pose-averaged L2 (m) of both choices.  Needs ``wm_candidates`` > 0."""
    cfg = agent.config
    if cfg.shortlist_size <= 0:
        raise ValueError(
            "shortlist_recall needs a model with a shortlist: 0 < wm_candidates < num_prototypes (else every "
            "candidate is rolled out)"
        )
    agent.eval()
    model = agent.model
    device = next(agent.parameters()).device
    recall = agree = l2_short = l2_full = count = 0.0
    for features, targets in DataLoader(dataset, batch_size=batch_size, shuffle=False):
        features = {k: v.to(device) for k, v in features.items() if torch.is_tensor(v)}
        short = model(features, decode_imagined=False)
        with full_rollout(model):
            full = model(features, decode_imagined=False)
        on_list = (short["rolled"] == full["selected_index"][:, None]).any(dim=1)  # (B,)
        recall += float(on_list.sum())
        agree += float((short["selected_index"] == full["selected_index"]).sum())
        expert = targets["trajectory"].to(short["trajectory"])  # (B, T, 3)
        l2_short += float(trajectory_distance(short["trajectory"][:, None], expert).sum())  # of (B, 1)
        l2_full += float(trajectory_distance(full["trajectory"][:, None], expert).sum())
        count += expert.shape[0]
    if count == 0:
        raise ValueError("shortlist_recall got an empty dataset: pass the tokens of a non-empty split")
    return {
        "wm_candidates": cfg.wm_candidates,
        "num_prototypes": cfg.num_prototypes,
        "recall": recall / count,
        "agreement": agree / count,
        "l2_shortlist": l2_short / count,
        "l2_full_rollout": l2_full / count,
        "scenes": int(count),
    }
