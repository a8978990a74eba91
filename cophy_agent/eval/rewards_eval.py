"""The raster driving score: the RL rewards applied to ground-truth BEV maps, and how well imagined maps agree.

``gt_reward_metrics`` scores the trajectory any planner outputs on the ground-truth current and future maps
of its targets (R_NC, R_DAC, R_EP, R_TTC, R_comf, their weighted sum R_phy and the PDMS-shaped aggregate).
``reward_agreement`` asks, for CoPhy, whether the rewards the GRPO stage optimises (computed on the world
model's imagined maps) track the same rewards on ground truth, over a sample of candidates per scene.
"""

from __future__ import annotations

import dataclasses
from typing import Dict, List, Mapping, Optional

import numpy as np
import torch
from torch.utils.data import DataLoader
from tqdm import tqdm

from cophy_agent.config import CoPhyConfig
from cophy_agent.data.features import status_velocity
from cophy_agent.model.trajectory import GaussianWaypointPolicy
from cophy_agent.rl.grpo import group_advantages, imagined_rewards
from cophy_agent.rl.rewards import COMPONENTS, ground_truth_rewards, total_reward

REWARD_KEYS = COMPONENTS + ("phy", "pdms")


def scoring_config(cfg: CoPhyConfig) -> CoPhyConfig:
    """``cfg`` with the paper's reward weights: the raster driving score is the same for every planner, also
    for RL runs that train on other weights (e.g. the ablation's cognitive-only or physical-only rows)."""
    defaults = {f.name: f.default for f in dataclasses.fields(CoPhyConfig) if f.name.startswith("r_w_")}
    return cfg.replace(**defaults)


def to_device(batch: Dict, device) -> Dict:
    """A batch dict with its tensors on ``device`` (other values, e.g. tokens, as they are)."""
    return {k: (v.to(device) if torch.is_tensor(v) else v) for k, v in batch.items()}


@torch.no_grad()
def gt_reward_metrics(
    agent, dataset, batch_size: int = 16, progress: bool = False, predictions: Optional[Mapping[str, np.ndarray]] = None
) -> Dict[str, float]:
    """Mean ground-truth-map rewards of the planned trajectory over a (features, targets) dataset.

    ``predictions`` (token -> (T, 3)), when given, are the plans already made on ``dataset`` (e.g. by
    ``eval.metrics.predict``): they are scored instead of planning again."""
    agent.eval()
    device = next(iter(agent.parameters()), torch.zeros(0)).device
    cfg = scoring_config(agent.config)
    sums: Dict[str, List[np.ndarray]] = {k: [] for k in REWARD_KEYS}
    loader = DataLoader(dataset, batch_size=batch_size, shuffle=False)
    for features, targets in tqdm(loader, desc=f"gt rewards ({agent.name()})", unit="batch", disable=not progress):
        features, targets = to_device(features, device), to_device(targets, device)
        if predictions is None:
            traj = agent.forward(features)["trajectory"]
        else:
            traj = torch.as_tensor(np.stack([predictions[t] for t in targets["token"]]), dtype=torch.float32)
        r = ground_truth_rewards(traj.to(device)[:, None], targets, status_velocity(features["status_feature"]), cfg)
        for k in REWARD_KEYS:
            sums[k].append(r[k][:, 0].float().cpu().numpy())
    out = {k: float(np.concatenate(v).mean()) for k, v in sums.items()}
    out["scenes"] = int(sum(len(v) for v in sums["phy"]))
    return out


def _ranks(x: np.ndarray) -> np.ndarray:
    order = np.argsort(x, kind="stable")
    ranks = np.empty(len(x))
    ranks[order] = np.arange(len(x))
    return ranks


def _pearson(a: np.ndarray, b: np.ndarray) -> float:
    if a.std() == 0 or b.std() == 0:
        return float("nan")
    return float(np.corrcoef(a, b)[0, 1])


@torch.no_grad()
def reward_agreement(
    agent, dataset, candidates_per_scene: int = 16, batch_size: int = 8, seed: int = 0, progress: bool = False
) -> Dict[str, float]:
    """Imagined-map vs ground-truth-map rewards of CoPhy's candidates on a dataset.

    Per scene: the selected candidate plus ``candidates_per_scene - 1`` random others.  Reports the Pearson
    and Spearman correlation of R_phy, the accuracy of the binary NC and DAC, and the ground-truth rates."""
    agent.eval()
    cfg, model = scoring_config(agent.config), agent.model
    device = next(agent.parameters()).device
    gen = torch.Generator().manual_seed(seed)
    imagined: Dict[str, list] = {k: [] for k in ("phy", "nc", "dac")}
    truth: Dict[str, list] = {k: [] for k in ("phy", "nc", "dac")}
    loader = DataLoader(dataset, batch_size=batch_size, shuffle=False)
    for features, targets in tqdm(loader, desc="reward agreement", unit="batch", disable=not progress):
        features, targets = to_device(features, device), to_device(targets, device)
        out = model(features, decode_imagined=False)
        b, n = out["candidates"].shape[:2]
        k = min(candidates_per_scene, n)
        others = torch.stack([torch.randperm(n, generator=gen)[: k - 1] for _ in range(b)]).to(device)
        index = torch.cat([out["selected_index"][:, None], others], dim=1)  # (B, k)
        traj = out["candidates"].gather(1, index[..., None, None].expand(-1, -1, *out["candidates"].shape[2:]))
        c = out["cognitive_vector"]
        encoded = {**out, "velocity": status_velocity(features["status_feature"])}
        im = imagined_rewards(model, encoded, c, c, traj, cfg)
        gt = ground_truth_rewards(traj, targets, encoded["velocity"], cfg)
        for key in imagined:
            imagined[key].append(im[key].flatten().cpu().numpy())
            truth[key].append(gt[key].flatten().cpu().numpy())
    im = {k: np.concatenate(v) for k, v in imagined.items()}
    gt = {k: np.concatenate(v) for k, v in truth.items()}
    return {
        "pearson_phy": _pearson(im["phy"], gt["phy"]),
        "spearman_phy": _pearson(_ranks(im["phy"]), _ranks(gt["phy"])),
        "nc_accuracy": float((im["nc"] == gt["nc"]).mean()),
        "dac_accuracy": float((im["dac"] == gt["dac"]).mean()),
        "gt_nc_rate": float(gt["nc"].mean()),
        "gt_dac_rate": float(gt["dac"].mean()),
        "imagined_nc_rate": float(im["nc"].mean()),
        "imagined_dac_rate": float(im["dac"].mean()),
        "trajectories": int(len(gt["phy"])),
    }


def _group_stats(imagined: np.ndarray, truth: np.ndarray, eps: float = 1e-4) -> Dict[str, float]:
    """Rewards of G samples per group (M, G), imagined and ground truth -> the mean within-group Spearman (groups
    where both vary), how often both rank the same sample best, and the ground-truth reward gained by following
    the imagined advantages: mean over groups of mean_i A_i (R_i^gt - mean R^gt), with A the group-normalised
    imagined reward (``rl.grpo.group_advantages`` at ``eps``: GRPO's direction, in ground-truth reward units;
    > 0: it points up)."""
    varies = (imagined.std(axis=1) > 0) & (truth.std(axis=1) > 0)
    rho = [_pearson(_ranks(a), _ranks(b)) for a, b in zip(imagined[varies], truth[varies])]
    adv = group_advantages(torch.from_numpy(imagined), eps).numpy()  # GRPO's own normalisation
    ideal = group_advantages(torch.from_numpy(truth), eps).numpy()
    centred = truth - truth.mean(axis=1, keepdims=True)
    return {
        "spearman": float(np.mean(rho)) if rho else float("nan"),
        "groups_varying": int(varies.sum()),
        "same_best": float((imagined.argmax(axis=1) == truth.argmax(axis=1))[varies].mean()) if varies.any() else 0.0,
        "gt_gain_imagined": float((adv * centred).mean()),
        "gt_gain_ground_truth": float((ideal * centred).mean()),  # the same with A from the ground truth: its best
    }


@torch.no_grad()
def rl_groups(agent, dataset, rl_cfg: CoPhyConfig, batch_size: int = 8, seed: int = 0):
    """The RL stage's groups over a (features, targets) dataset, batch by batch: yields ``(out, targets, velocity,
    plan, samples)``, the model's output (B, ...), the batch's targets, the ego velocity (B, 2), the selected
    candidate (B, T, 3) and ``rl_group_size`` samples around it (B, G, T, 3), drawn by a fresh policy of ``rl_cfg``
    (its noise and ``rl_init_std``; the agent's own is not touched) from a generator seeded with ``seed``."""
    agent.eval()
    device = next(agent.parameters()).device
    policy = GaussianWaypointPolicy(rl_cfg).to(device)
    gen = torch.Generator().manual_seed(seed)
    for features, targets in DataLoader(dataset, batch_size=batch_size, shuffle=False):
        features, targets = to_device(features, device), to_device(targets, device)
        out = agent.model(features, decode_imagined=False)
        rows = torch.arange(out["selected_index"].shape[0], device=device)
        plan = out["candidates"][rows, out["selected_index"]]  # (B, T, 3)
        samples = policy.sample(plan, rl_cfg.rl_group_size, generator=gen)  # (B, G, T, 3)
        yield out, targets, status_velocity(features["status_feature"]), plan, samples


@torch.no_grad()
def group_agreement(agent, dataset, rl_cfg: CoPhyConfig, batch_size: int = 8, seed: int = 0) -> Dict[str, object]:
    """Does the GRPO signal point where the ground truth does?  Per scene a group of ``rl_group_size`` samples is
    drawn as the RL stage draws them (``rl_groups``), each scored on its imagined maps and on the ground-truth
    maps; per reward term (and R_phy) ``_group_stats`` of imagined vs ground truth, plus the term's mean
    within-group std on both; ``reward`` is GRPO's R = R_phy + R_co (R_co, the same function of the trajectory on
    both sides)."""
    cfg, model = scoring_config(agent.config), agent.model
    keys = COMPONENTS + ("phy", "reward")
    imagined: Dict[str, list] = {k: [] for k in keys}
    truth: Dict[str, list] = {k: [] for k in keys}
    for out, targets, velocity, _, samples in rl_groups(agent, dataset, rl_cfg, batch_size, seed):
        c = out["cognitive_vector"]
        encoded = {**out, "velocity": velocity}
        im = imagined_rewards(model, encoded, c, c, samples, cfg)
        gt = ground_truth_rewards(samples, targets, velocity, cfg)
        gt["reward"] = total_reward(gt, im["co"], cfg)
        for k in keys:
            imagined[k].append(im[k].float().cpu().numpy())
            truth[k].append(gt[k].float().cpu().numpy())
    result: Dict[str, object] = {}
    for k in keys:
        a, b = np.concatenate(imagined[k]), np.concatenate(truth[k])  # (M, G)
        result[k] = {
            **_group_stats(a, b, rl_cfg.rl_adv_eps),
            "std_imagined": float(a.std(axis=1).mean()),
            "std_ground_truth": float(b.std(axis=1).mean()),
            "mean_imagined": float(a.mean()),
            "mean_ground_truth": float(b.mean()),
        }
    result["groups"] = int(a.shape[0])
    return result


@torch.no_grad()
def grpo_room(agent, dataset, rl_cfg: CoPhyConfig, batch_size: int = 8, seed: int = 0) -> Dict[str, Dict[str, float]]:
    """How much ground-truth reward the RL stage could reach at all, on the ground-truth maps of a dataset.

    Per scene, the mean of each reward term (``REWARD_KEYS``) of: ``selected`` (the plan), ``expert`` (the logged
    trajectory), ``best_candidate`` (the candidate with the highest ground-truth R_phy among the N refined ones:
    what a perfect selection would give), ``group_mean`` and ``best_of_group`` (``rl_group_size`` samples drawn
    around the plan as the RL stage draws them, ``rl_cfg``'s noise and ``rl_init_std``; the best by ground-truth
    R_phy: what a perfect ranking of one group would give).  GRPO moves the plan towards its group's better
    samples, so ``best_of_group`` - ``selected`` bounds what one step of it can gain; terms of the best rows are
    those of the sample or candidate best in R_phy.  The groups are ``rl_groups``' (the same as
    ``group_agreement``'s for the same ``seed``)."""
    cfg = scoring_config(agent.config)
    rows = ("selected", "expert", "best_candidate", "group_mean", "best_of_group")
    sums: Dict[str, Dict[str, list]] = {r: {k: [] for k in REWARD_KEYS} for r in rows}

    def first(rewards: Dict[str, torch.Tensor]) -> Dict[str, torch.Tensor]:
        return {k: rewards[k][:, 0] for k in REWARD_KEYS}

    def best(rewards: Dict[str, torch.Tensor]) -> Dict[str, torch.Tensor]:
        pick = rewards["phy"].argmax(dim=1, keepdim=True)  # (B, 1): the best in R_phy per scene
        return {k: rewards[k].gather(1, pick)[:, 0] for k in REWARD_KEYS}

    for out, targets, velocity, plan, samples in rl_groups(agent, dataset, rl_cfg, batch_size, seed):
        group = ground_truth_rewards(samples, targets, velocity, cfg)
        per_scene = {
            "selected": first(ground_truth_rewards(plan[:, None], targets, velocity, cfg)),
            "expert": first(ground_truth_rewards(targets["trajectory"].float()[:, None], targets, velocity, cfg)),
            "best_candidate": best(ground_truth_rewards(out["candidates"], targets, velocity, cfg)),
            "group_mean": {k: group[k].mean(dim=1) for k in REWARD_KEYS},
            "best_of_group": best(group),
        }
        for r in rows:
            for k in REWARD_KEYS:
                sums[r][k].append(per_scene[r][k].float().cpu().numpy())
    return {r: {k: float(np.concatenate(v).mean()) for k, v in sums[r].items()} for r in rows}
