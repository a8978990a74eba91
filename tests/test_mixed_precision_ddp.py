"""NAVSIM's default trainer without NAVSIM: mixed precision (autocast) and DDP (2 CPU processes, gloo).

NAVSIM's run_training.py trains with ``strategy: ddp`` and ``precision: 16-mixed``.  Under autocast the
networks run in bf16 / fp16; the losses, the GRPO log-probabilities, ratios and rewards must stay fp32 and
finite.  Under DDP every trainable parameter must get a gradient at every step (Lightning's DDP does not
look for unused parameters), the processes must stay in sync and draw different noise.
"""

from __future__ import annotations

import json
import math

import pytest
import pytorch_lightning as pl
import torch

from cophy_agent.agent import CoPhyAgent
from cophy_agent.losses import focal_loss, il_losses
from cophy_agent.rl.grpo import clipped_surrogate, group_advantages, imagined_rewards
from cophy_agent.training.callbacks import rank_seed

from .conftest import small_config


def _cpu_autocast_supports(dtype) -> bool:
    with torch.autocast("cpu", dtype=dtype):  # torch < 2.1 warns and turns CPU autocast off for fp16
        return torch.nn.functional.linear(torch.ones(1, 2), torch.ones(3, 2)).dtype == dtype


# fp16 is what NAVSIM's default (16-mixed) gives on a GPU; on a CPU Lightning turns it into bf16-mixed
HALF = [
    torch.bfloat16,
    pytest.param(
        torch.float16,
        marks=pytest.mark.skipif(not _cpu_autocast_supports(torch.float16), reason="no fp16 CPU autocast here"),
    ),
]


@pytest.mark.parametrize("dtype", HALF)
def test_focal_loss_is_fp32_under_autocast(dtype):
    logits = (torch.randn(4, 7, 16, 16) * 6).to(dtype)
    target = torch.randint(0, 7, (4, 16, 16))
    exact = focal_loss(logits.float(), target, 2.0)
    with torch.autocast("cpu", dtype=dtype):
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


@pytest.mark.parametrize("dtype", HALF)
def test_il_losses_scores_and_policy_are_fp32_under_autocast(batch, dtype):
    agent = _agent(batch).train()
    features, targets = batch["features"], batch["targets"]
    prior = targets["cognitive_prior"].float()
    autocast = dict(device_type="cpu", dtype=dtype)
    with torch.autocast(**autocast):
        encoded = agent.forward(features)
        plan = agent.model.plan(encoded, agent.planner_condition(prior, encoded["cognitive_vector"]))
        losses = il_losses(agent.config, agent.model, encoded, plan, targets, prior)
    assert encoded["bev_semantic_map"].dtype == dtype  # autocast is on: the network runs in half precision ...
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
    with torch.autocast(**autocast):
        assert policy.sample(mean.to(dtype), 6).dtype == torch.float32
        mixed = policy.log_prob(mean, samples)
    assert mixed.dtype == torch.float32
    torch.testing.assert_close(mixed, exact, rtol=1e-6, atol=1e-5)

    # the rewards of GRPO's rollouts: fp32 (bf16 rewards quantise the advantages)
    with torch.no_grad(), torch.autocast(**autocast):
        encoded = dict(agent.model.encode(features), velocity=torch.zeros(len(prior), 2))
        rewards = imagined_rewards(agent.model, encoded, prior, prior, samples[:, :3], agent.config)
    for name, value in rewards.items():
        assert value.dtype == torch.float32, name


def test_rank_seeds_differ_and_rank_zero_keeps_the_seed():
    assert rank_seed(7, 0) == 7
    assert len({rank_seed(7, r) for r in range(8)}) == 8
    assert all(0 <= rank_seed(2**63 - 1, r) < 2**63 for r in range(4))


# ----------------------------------------------------------------------------- 2 processes, gloo
class _Recorder(pl.Callback):
    """Writes what each process saw to ``folder/rank{r}.json`` (runs after DistinctRankSeeds)."""

    def __init__(self, folder: str):
        self.folder = folder
        self.noise = None

    def on_train_batch_start(self, trainer, pl_module, batch, batch_idx):
        if self.noise is None:
            state = torch.get_rng_state()  # peek at the stream GRPO, dropout and L_IL's sampling draw from
            self.noise = torch.rand(4).tolist()
            torch.set_rng_state(state)

    def on_train_end(self, trainer, pl_module):
        agent = pl_module.agent
        record = {
            "noise": self.noise,
            "checksum": float(sum(p.detach().double().sum() for p in agent.parameters())),
            "terms": agent.last_loss_terms,
            "metrics": {k: float(v) for k, v in trainer.callback_metrics.items() if "loss_traj" in k},
            "steps": trainer.global_step,
        }
        with open(f"{self.folder}/rank{trainer.global_rank}.json", "w") as f:
            json.dump(record, f)


@pytest.mark.parametrize("stage", ["il", "rl"])
def test_two_process_ddp_in_bf16_keeps_the_processes_in_sync(batch, tmp_path, stage):
    """Lightning's DDP (ddp_spawn: the same DDP wrapper as NAVSIM's ``ddp``, started in-process), 2 CPU
    processes over gloo, bf16-mixed, one epoch of 2 steps; the RL stage from an IL checkpoint."""
    from cophy_agent.training.lightning_module import AgentLightningModule

    il = _agent(batch)
    if stage == "il":
        agent = il
    else:
        ckpt = str(tmp_path / "il.ckpt")
        torch.save({"state_dict": {f"agent.{k}": v for k, v in il.state_dict().items()}}, ckpt)
        agent = _agent(batch, stage="rl", rl_init_checkpoint=ckpt, vocab_path="", rl_group_size=4, rl_lr=1e-2)
    before = {n: p.detach().clone() for n, p in agent.named_parameters()}
    features, targets = batch["features"], batch["targets"]
    samples = [({k: v[i] for k, v in features.items()}, {k: v[i] for k, v in targets.items()}) for i in range(8)]
    loader = torch.utils.data.DataLoader(samples, batch_size=2)  # 8 samples / (2 processes x 2) = 2 steps
    pl.seed_everything(0)  # every process starts from seed 0, as in NAVSIM's run_training.py
    trainer = pl.Trainer(
        accelerator="cpu",
        devices=2,
        strategy="ddp_spawn",
        precision="bf16-mixed",
        max_epochs=1,
        limit_val_batches=0,
        logger=False,
        enable_checkpointing=False,
        enable_progress_bar=False,
        enable_model_summary=False,
        callbacks=agent.get_training_callbacks() + [_Recorder(str(tmp_path))],
    )
    trainer.fit(AgentLightningModule(agent), loader)  # a parameter without gradient fails the 2nd step here
    ranks = [json.loads((tmp_path / f"rank{r}.json").read_text()) for r in (0, 1)]
    assert [r["steps"] for r in ranks] == [2, 2]
    assert ranks[0]["checksum"] == ranks[1]["checksum"]  # gradients averaged: the same parameters everywhere
    assert ranks[0]["noise"] != ranks[1]["noise"]  # DistinctRankSeeds: each process its own noise
    for r in ranks:
        assert r["terms"] and all(math.isfinite(v) for v in r["terms"].values()), r["terms"]
    # the logged epoch means are averaged over the processes (sync_dist), so both report the same value
    assert ranks[0]["metrics"]["train/loss_traj_epoch"] == ranks[1]["metrics"]["train/loss_traj_epoch"]
    assert ranks[0]["terms"]["loss_traj"] != ranks[1]["terms"]["loss_traj"]  # ... of different data
    # ddp_spawn copies rank 0's weights back: training moved them (only the refiner in the RL stage)
    changed = {n for n, p in agent.named_parameters() if not torch.equal(p.detach(), before[n])}
    assert changed
    if stage == "rl":
        assert all(n.startswith("model.refiner.") for n in changed), sorted(changed)[:3]
        assert ranks[0]["terms"]["rl_groups"] == 2.0  # the second step replayed the first batch's group
    else:
        assert any(n.startswith("model.encoder.") for n in changed)


def test_transformer_encoders_run_in_fp32_in_eval_under_cpu_autocast(monkeypatch):
    """torch 2.0 (NAVSIM's pin) takes the fused inference path under CPU autocast and fails on bf16 inputs
    against fp32 weights; our encoders leave autocast (fp32 input) for inference, and keep it for training."""
    from cophy_agent.model.encoder import cpu_autocast_enabled, transformer_encoder

    seen = []
    inner = torch.nn.TransformerEncoder.forward

    def spy(self, src, *args, **kwargs):
        seen.append((cpu_autocast_enabled(), src.dtype))
        return inner(self, src, *args, **kwargs)

    monkeypatch.setattr(torch.nn.TransformerEncoder, "forward", spy)
    enc = transformer_encoder(small_config(), 1).eval()
    x = torch.randn(2, 5, small_config().d_model)
    with torch.no_grad(), torch.autocast("cpu", dtype=torch.bfloat16):
        out = enc(x.bfloat16())
    assert seen[-1] == (False, torch.float32) and torch.isfinite(out).all()
    enc.train()
    with torch.autocast("cpu", dtype=torch.bfloat16):
        enc(x)
    assert seen[-1] == (True, torch.float32)  # training: autocast stays on
