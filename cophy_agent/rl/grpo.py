"""GRPO for the refiner: groups of G trajectories per scene, rewards from the frozen world model's imagined maps.

One training step (``GRPOTrainer.loss``), with everything but the refiner frozen and in eval mode:

1. rollout with the current (= old) policy, no gradients: refine the prototypes, pick the candidate that
   hierarchical selection chooses, sample G trajectories around it from the Gaussian policy, roll each out
   with the frozen WM, decode the imagined maps, score R = R_phy + R_co, normalise per group into advantages
   (``rl_reward_maps: log``: R_phy on the sample's ground-truth maps instead of the imagined ones);
2. push the group into a FIFO of the last E groups: each batch's samples enter E consecutive updates with
   their old log-probabilities frozen at sampling time (PPO's E epochs per batch, expressed so that every
   optimiser step is one Lightning step and NAVSIM's own ``AgentLightningModule`` can run the stage);
3. loss = -(PPO-clip surrogate, averaged over the groups) - entropy_coef * H + il_coef * L_IL (expert anchor).

Under mixed precision (NAVSIM's default trainer: ``precision: 16-mixed``) the networks run in fp16 / bf16 but
the imagined probabilities, the rewards, the advantages, the log-probabilities and the ratios are fp32: a
log-ratio of 11 overflows exp() in fp16, and bf16 rewards (3 significant digits) would quantise the advantages.
Under DDP every process keeps the FIFO of its own batches (the groups are per scene, so nothing is gathered);
``cophy_agent.training.callbacks.DistinctRankSeeds`` gives each process its own sampling noise.
"""

from __future__ import annotations

import collections
from typing import Dict, Optional

import torch
import torch.nn.functional as F

from cophy_agent.config import CoPhyConfig
from cophy_agent.rl.rewards import (
    COMPONENTS,
    cognitive_reward,
    ground_truth_rewards,
    physical_rewards,
    total_reward,
)


def group_advantages(rewards: torch.Tensor, eps: float) -> torch.Tensor:
    """A_i = (R_i - mean_group) / (std_group + eps): rewards (B, G) -> (B, G); equal rewards give 0."""
    rewards = rewards.float()
    mean = rewards.mean(dim=1, keepdim=True)
    std = rewards.std(dim=1, keepdim=True, unbiased=False)
    return (rewards - mean) / (std + eps)


def clipped_surrogate(logp_new: torch.Tensor, logp_old: torch.Tensor, adv: torch.Tensor, clip: float):
    """PPO-clip objective mean(min(rho A, clip(rho, 1 - eps, 1 + eps) A)) and its statistics; inputs (B, G).
    In fp32 whatever the inputs' dtype (exp of a log-ratio above 11 is inf in fp16)."""
    log_ratio = logp_new.float() - logp_old.float()
    adv = adv.float()
    ratio = log_ratio.exp()
    objective = torch.minimum(ratio * adv, ratio.clamp(1 - clip, 1 + clip) * adv).mean()
    with torch.no_grad():
        stats = {
            "ratio": ratio.mean(),
            "clip_fraction": ((ratio - 1).abs() > clip).float().mean(),
            "approx_kl": ((ratio - 1) - log_ratio).mean(),  # the non-negative k3 estimator
        }
    return objective, stats


def imagined_probabilities(model, wm_states, skip=None, chunk: int = 256) -> torch.Tensor:
    """Decode every imagined step of every trajectory: a rollout (B, S, K, L, d) [, the scenes' decoder skip
    (B, c, h, w)] -> probabilities (B, S, K, C, H, W)."""
    b, s, k = wm_states.shape[:3]
    flat = wm_states.flatten(0, 2)
    scene = torch.arange(b, device=flat.device).repeat_interleave(s * k)  # the scene of each flat row
    probs = []
    for i in range(0, len(flat), chunk):
        rows_skip = None if skip is None else skip[scene[i : i + chunk]]
        probs.append(F.softmax(model.decoder(flat[i : i + chunk], rows_skip).float(), dim=1))  # fp32 under autocast
    return torch.cat(probs).unflatten(0, (b, s, k))


@torch.no_grad()
def rewards_from_states(model, encoded: Dict, wm_states, traj: torch.Tensor, co_cond: torch.Tensor, cfg) -> Dict:
    """Score trajectories (B, S, T, 3) on the decoded imagined maps of their WM rollout (B, S, K, L, d).

    ``co_cond`` is the C of the cognitive reward.  Returns the reward components (B, S), ``co`` and the total
    ``reward``, all fp32."""
    traj = traj.float()
    future = model.with_forecast(encoded, imagined_probabilities(model, wm_states, encoded.get("bev_skip")))
    current = F.softmax(encoded["bev_semantic_map"].float(), dim=1)
    out = physical_rewards(traj, current, future, encoded["velocity"].float(), cfg)
    out["co"] = cognitive_reward(model.cognitive_scorer, traj, co_cond)
    out["reward"] = total_reward(out, out["co"], cfg)
    return out


@torch.no_grad()
def log_rewards(model, encoded: Dict, targets: Dict, co_cond: torch.Tensor, traj: torch.Tensor, cfg) -> Dict:
    """Score trajectories (B, S, T, 3) on the ground-truth maps of ``targets`` (``rl_reward_maps: log``): the
    reward components (B, S), ``co`` and the total ``reward``, fp32."""
    out = ground_truth_rewards(traj.float(), targets, encoded["velocity"].float(), cfg)
    out["co"] = cognitive_reward(model.cognitive_scorer, traj.float(), co_cond)
    out["reward"] = total_reward(out, out["co"], cfg)
    return out


@torch.no_grad()
def imagined_rewards(model, encoded: Dict, cond: torch.Tensor, co_cond: torch.Tensor, traj: torch.Tensor, cfg):
    """Roll trajectories (B, S, T, 3) out with the frozen WM (seeing C = ``cond``) and score them on the
    imagined maps (``rewards_from_states``)."""
    wm_states, _ = model.world_model(encoded["bev_tokens"], model.traj_encoder(traj), cond)
    return rewards_from_states(model, encoded, wm_states, traj, co_cond, cfg)


class GRPOTrainer:
    """The RL stage's loss for a ``CoPhyAgent`` whose trainable parameters are the refiner's only."""

    def __init__(self, cfg: CoPhyConfig, seed: Optional[int] = None):
        self.cfg = cfg
        self.buffer = collections.deque(maxlen=cfg.rl_epochs_per_batch)
        self.generator = None
        if seed is not None:
            self.generator = torch.Generator().manual_seed(seed)

    @torch.no_grad()
    def rollout(
        self,
        model,
        encoded: Dict,
        plan: Dict,
        cond: torch.Tensor,
        co_cond: torch.Tensor,
        targets: Optional[Dict] = None,
    ) -> Dict:
        """Sample a group of G trajectories per scene from the current policy and score them (on the imagined
        maps, or with ``rl_reward_maps: log`` on the ground-truth maps of ``targets``).

        ``plan`` is this step's plan (computed with the current parameters, so its values are the old
        policy's); the selected candidate's own reward is scored beside the samples for logging."""
        cfg = self.cfg
        index = model.selection_order(plan).detach().argmax(dim=1)  # (B,): psi, then s_phy, inside any shortlist
        rows = torch.arange(index.shape[0], device=index.device)
        mean = plan["candidates"].detach()[rows, index]  # (B, T, 3)
        policy = model.refiner.policy
        samples = policy.sample(mean, cfg.rl_group_size, generator=self._generator_for(mean.device))
        if cfg.rl_reward_maps == "log":
            if targets is None or "future_bev_semantic_maps" not in targets:
                raise KeyError(
                    "rl_reward_maps: log reads the ground-truth maps of the targets ('bev_semantic_map', "
                    "'future_bev_semantic_maps'): pass the batch's targets (CoPhyAgent.compute_loss does)"
                )
            # the samples and the selected candidate in one call (the ground-truth maps are one-hot encoded once)
            both = log_rewards(model, encoded, targets, co_cond, torch.cat([samples, mean[:, None]], dim=1), cfg)
            rewards, mean_reward = {k: v[:, :-1] for k, v in both.items()}, both["reward"][:, -1]
        else:
            rewards = imagined_rewards(model, encoded, cond, co_cond, samples, cfg)
            # the selected candidate was already rolled out by the plan: decode its states, not a second rollout
            mean_states = plan["wm_states"].detach()[rows, model.slots(plan, index)][:, None]  # (B, 1, K, L, d)
            mean_reward = rewards_from_states(model, encoded, mean_states, mean[:, None], co_cond, cfg)["reward"]
            mean_reward = mean_reward[:, 0]
        return {
            "memory": {k: encoded[k].detach() for k in ("bev_tokens", "status_token", "ego_status")},
            "cond": cond.detach(),
            "index": index,
            "samples": samples,
            "logp_old": policy.log_prob(mean, samples),
            "advantages": group_advantages(rewards["reward"], cfg.rl_adv_eps),
            "rewards": rewards,
            "mean_reward": mean_reward,
        }

    def _generator_for(self, device):
        return self.generator if self.generator is not None and device.type == "cpu" else None

    def selected_mean(self, model, group: Dict, candidates: Optional[torch.Tensor] = None) -> torch.Tensor:
        """The current policy's mean (B, T, 3) for a stored group (the refiner re-run on its inputs)."""
        if candidates is None:
            candidates = model.refine(group["memory"], group["cond"])
        rows = torch.arange(group["index"].shape[0], device=group["index"].device)
        return candidates[rows, group["index"]]

    def loss(
        self,
        model,
        encoded: Dict,
        plan: Dict,
        il_loss: torch.Tensor,
        cond,
        co_cond,
        training: bool = True,
        targets: Optional[Dict] = None,
    ):
        """The GRPO loss on a batch; ``plan`` is the current batch's plan with gradients (also used by L_IL);
        ``targets``: the batch's, read with ``rl_reward_maps: log``."""
        cfg = self.cfg
        group = self.rollout(model, encoded, plan, cond, co_cond, targets)
        groups = list(self.buffer)[-(cfg.rl_epochs_per_batch - 1) :] if cfg.rl_epochs_per_batch > 1 else []
        if training:
            self.buffer.append(group)
        policy = model.refiner.policy
        objectives, stats = [], collections.defaultdict(list)
        for g in groups + [group]:
            mean = self.selected_mean(model, g, plan["candidates"] if g is group else None)
            objective, s = clipped_surrogate(
                policy.log_prob(mean, g["samples"]), g["logp_old"], g["advantages"], cfg.rl_clip
            )
            objectives.append(objective)
            for k, v in s.items():
                stats[k].append(v)
        surrogate = torch.stack(objectives).mean()
        entropy = policy.entropy()
        loss = -surrogate - cfg.rl_entropy_coef * entropy + cfg.rl_il_coef * il_loss
        r = group["rewards"]
        terms = {f"rl_reward_{k}": r[k].mean() for k in COMPONENTS + ("co", "reward")}
        terms.update(
            {
                "rl_selected_reward": group["mean_reward"].mean(),
                "rl_surrogate": surrogate.detach(),
                "rl_entropy": entropy.detach(),
                "rl_std_xy": policy.log_std()[:, :2].exp().mean().detach(),
                "rl_adv_mean": group["advantages"].mean(),
                "rl_adv_std": group["advantages"].std(dim=1, unbiased=False).mean(),
                "rl_il": il_loss.detach(),
                "rl_groups": torch.tensor(float(len(groups) + 1)),
            }
        )
        terms.update({f"rl_{k}": torch.stack(v).mean() for k, v in stats.items()})
        return loss, {k: float(v) for k, v in terms.items()}
