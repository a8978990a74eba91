"""NAVSIM's default trainer without NAVSIM: mixed precision (autocast) and DDP (2 CPU processes, gloo).

NAVSIM's run_training.py trains with ``strategy: ddp`` and ``precision: 16-mixed``.  Under autocast the
networks run in bf16 / fp16; the losses, the GRPO log-probabilities, ratios and rewards must stay fp32 and
finite.  Under DDP every trainable parameter must get a gradient at every step (Lightning's DDP does not
look for unused parameters), the processes must stay in sync and draw different noise.
"""

from __future__ import annotations

import math

import pytest
import torch

from cophy_agent.agent import CoPhyAgent
from cophy_agent.losses import focal_loss, il_losses
from cophy_agent.rl.grpo import clipped_surrogate, group_advantages, imagined_rewards

from .conftest import small_config

BF16 = dict(device_type="cpu", dtype=torch.bfloat16)


def test_focal_loss_is_fp32_under_bf16_autocast():
    logits = (torch.randn(4, 7, 16, 16) * 6).to(torch.bfloat16)
    target = torch.randint(0, 7, (4, 16, 16))
    exact = focal_loss(logits.float(), target, 2.0)
    with torch.autocast(**BF16):
        mixed = focal_loss(logits, target, 2.0)
    # log_softmax in bf16 (what CPU autocast leaves it in) is off by ~1e-3 of the loss
    assert mixed.dtype == torch.float32 and torch.isfinite(mixed)
    torch.testing.assert_close(mixed, exact, rtol=1e-6, atol=1e-6)


def test_grpo_ratio_of_half_precision_log_probs_does_not_overflow():
    logp_new = torch.full((2, 4), 12.0, dtype=torch.float16)  # exp(12) = 162755 > fp16's 65504
    logp_old = torch.zeros(2, 4, dtype=torch.float16)
    adv = -torch.ones(2, 4, dtype=torch.float16)
    objective, stats = clipped_surrogate(logp_new, logp_old, adv, 0.2)
    assert objective.dtype == torch.float32 and torch.isfinite(objective)
    assert objective.item() == pytest.approx(-math.exp(12.0), rel=1e-5)  # min(rho A, clip(rho) A) = rho A
    assert all(torch.isfinite(v) for v in stats.values())
    assert group_advantages(torch.rand(2, 4).to(torch.bfloat16), 1e-6).dtype == torch.float32


def _agent(batch, **overrides):
    cfg = small_config(vocab_path=batch["vocab"], refiner_kinematic_prior=True, score_kinematic_offset=True)
    return CoPhyAgent(cfg.replace(**overrides))


def test_il_losses_scores_and_policy_are_fp32_under_bf16_autocast(batch):
    agent = _agent(batch).train()
    features, targets = batch["features"], batch["targets"]
    prior = targets["cognitive_prior"].float()
    with torch.autocast(**BF16):
        encoded = agent.forward(features)
        plan = agent.model.plan(encoded, agent.planner_condition(prior, encoded["cognitive_vector"]))
        losses = il_losses(agent.config, agent.model, encoded, plan, targets, prior)
    assert encoded["bev_semantic_map"].dtype == torch.bfloat16  # autocast is on: the network runs in bf16 ...
    for name, value in losses.items():  # ... its losses do not
        assert value.dtype == torch.float32 and torch.isfinite(value), name
    assert plan["s_phy"].dtype == plan["s_co"].dtype == torch.float32  # what selection compares with psi
    losses["loss"].backward()
    assert all(torch.isfinite(p.grad).all() for p in agent.parameters() if p.grad is not None)

    # the RL policy: log-probabilities in fp32 (its mixing matmul would run in bf16 under autocast)
    policy = agent.model.refiner.policy
    mean = plan["candidates"][:, 0].detach()
    samples = policy.sample(mean, 6, generator=torch.Generator().manual_seed(0))
    exact = policy.log_prob(mean, samples)
    with torch.autocast(**BF16):
        assert policy.sample(mean.to(torch.bfloat16), 6).dtype == torch.float32
        mixed = policy.log_prob(mean, samples)
    assert mixed.dtype == torch.float32
    torch.testing.assert_close(mixed, exact, rtol=1e-6, atol=1e-5)

    # the rewards of GRPO's rollouts: fp32 (bf16 rewards quantise the advantages)
    with torch.no_grad(), torch.autocast(**BF16):
        encoded = dict(agent.model.encode(features), velocity=torch.zeros(len(prior), 2))
        rewards = imagined_rewards(agent.model, encoded, prior, prior, samples[:, :3], agent.config)
    for name, value in rewards.items():
        assert value.dtype == torch.float32, name
