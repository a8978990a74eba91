"""Intent-compliance report: plans with and without each command, compliance and collisions per command."""

from __future__ import annotations

from typing import Dict, Mapping, Optional, Sequence

import numpy as np
import torch
from torch.utils.data import DataLoader
from tqdm import tqdm

from cophy_agent.cognition.intent import INTENT_COMMANDS, complies
from cophy_agent.config import CoPhyConfig
from cophy_agent.eval.metrics import SceneGeometry


@torch.no_grad()
def plan_with_commands(
    agent,
    dataset,
    commands: Sequence[str],
    batch_size: int = 16,
    progress: bool = False,
    declined: Optional[Dict[str, Dict[str, bool]]] = None,
) -> Dict[str, Dict[str, np.ndarray]]:
    """token -> trajectory (T, 3) for no command ("") and for each command, over a (features, targets) set.
    ``declined`` (a dict, filled where the safety check reports it): command -> token -> whether the command was
    declined (none of its candidates imagined safe enough; ``CoPhyModel.select``)."""
    agent.eval()
    out: Dict[str, Dict[str, np.ndarray]] = {c: {} for c in ("",) + tuple(commands)}
    device = next(agent.parameters()).device
    for features, targets in tqdm(
        DataLoader(dataset, batch_size=batch_size), desc="intent commands", unit="batch", disable=not progress
    ):
        features = {k: v.to(device) for k, v in features.items()}
        for command in out:
            planned = agent.forward(features, command=command)
            traj = planned["trajectory"].cpu().numpy()
            for token, t in zip(targets["token"], traj):
                out[command][token] = t
            if declined is not None and command and "command_declined" in planned:
                flags = planned["command_declined"].tolist()
                declined.setdefault(command, {}).update(zip(targets["token"], flags))
    return out


def intent_report(
    plans: Mapping[str, Mapping[str, np.ndarray]],
    scene_loader,
    cfg: CoPhyConfig,
    progress: bool = False,
    declined: Optional[Mapping[str, Mapping[str, bool]]] = None,
) -> Dict[str, Dict[str, float]]:
    """Per command: compliance rate with the command and without it (the no-command plan judged by the same
    check), collision rates with and without, the share of scenes whose plan moved by > 0.5 m and, with
    ``declined`` (``plan_with_commands``), the share of scenes where the safety check declined the command."""
    base = plans[""]
    report: Dict[str, Dict[str, float]] = {}
    geometry = {
        t: SceneGeometry(scene_loader.get_scene_from_token(t), cfg)
        for t in tqdm(list(base), desc="scene geometry", disable=not progress)
    }
    for command, planned in plans.items():
        if not command:
            continue
        rows = []
        for token, traj in planned.items():
            geo = geometry[token]
            rows.append(
                (
                    complies(command, traj, geo.expert, cfg),
                    complies(command, base[token], geo.expert, cfg),
                    geo.collides(traj, cfg),
                    geo.collides(base[token], cfg),
                    float(np.linalg.norm(traj[-1, :2] - base[token][-1, :2])) > 0.5,
                )
            )
        a = np.asarray(rows, dtype=float)
        report[command] = {
            "compliance_with": float(a[:, 0].mean()),
            "compliance_without": float(a[:, 1].mean()),
            "collision_with": float(a[:, 2].mean()),
            "collision_without": float(a[:, 3].mean()),
            "plan_changed": float(a[:, 4].mean()),
            "scenes": len(rows),
        }
        if declined and command in declined:
            report[command]["declined"] = float(np.mean([declined[command][t] for t in planned]))
    return report


def command_report(agent, dataset, scene_loader, progress: bool = False) -> Dict[str, Dict[str, float]]:
    """The intent report of ``agent`` over a cached ``dataset`` for every command of ``INTENT_COMMANDS``
    (``plan_with_commands``, then ``intent_report`` with the declined shares)."""
    declined: Dict[str, Dict[str, bool]] = {}
    plans = plan_with_commands(agent, dataset, INTENT_COMMANDS, progress=progress, declined=declined)
    return intent_report(plans, scene_loader, agent.config, progress=progress, declined=declined)
