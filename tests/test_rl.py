"""Rewards on hand-built BEV maps, GRPO's advantages and clipped objective, and an RL step of the refiner only."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from cophy_agent.agent import CoPhyAgent
from cophy_agent.config import CoPhyConfig
from cophy_agent.losses import anchor_losses, il_losses
from cophy_agent.rl.grpo import GRPOTrainer, clipped_surrogate, group_advantages
from cophy_agent.rl.rewards import (
    comfort_reward,
    ground_truth_rewards,
    one_hot_maps,
    physical_rewards,
    pose_map_index,
    progress_reward,
)

from .conftest import small_config

CFG = CoPhyConfig.tiny()
IDS = CFG.bev_class_ids


def _road_map(half_width: float = 6.0, vehicle_x=None) -> torch.Tensor:
    """Class ids (H, W): road where |y| < half_width, walkway elsewhere, a 4 x 2 m vehicle from x = vehicle_x."""
    h, w, size = CFG.bev_pixel_height, CFG.bev_pixel_width, CFG.bev_pixel_size
    y = (torch.arange(w) + 0.5 - w / 2) * size
    x = (torch.arange(h) + 0.5) * size
    sem = torch.full((h, w), IDS["walkway"], dtype=torch.uint8)
    sem[:, y.abs() < half_width] = IDS["road"]
    if vehicle_x is not None:
        rows = (x >= vehicle_x) & (x < vehicle_x + 4.0)
        cols = y.abs() < 1.0
        sem[rows[:, None] & cols[None]] = IDS["vehicle"]
    return sem


def _straight(speed: float, lateral: float = 0.0) -> torch.Tensor:
    """Constant speed along x, drifting linearly to ``lateral`` m at the last pose: (1, 1, T, 3)."""
    t = torch.arange(1, CFG.num_poses + 1, dtype=torch.float32) * CFG.interval_length
    traj = torch.zeros(CFG.num_poses, 3)
    traj[:, 0] = speed * t
    traj[:, 1] = lateral * t / t[-1]
    return traj[None, None]


def _rewards(traj, current, future=None, speed=0.0):
    future = current[None].repeat(CFG.wm_steps, 1, 1) if future is None else future
    targets = {"bev_semantic_map": current[None], "future_bev_semantic_maps": future[None]}
    return ground_truth_rewards(traj, targets, torch.tensor([[speed, 0.0]]), CFG)


def test_footprint_on_a_vehicle_gives_nc_zero_and_standing_still_one():
    sem = _road_map(vehicle_x=14.0)
    assert _rewards(_straight(5.0), sem, speed=5.0)["nc"].item() == 0.0  # reaches x = 20 m
    still = _rewards(torch.zeros(1, 1, CFG.num_poses, 3), sem)
    assert still["nc"].item() == 1.0 and still["dac"].item() == 1.0


def test_footprint_off_the_road_gives_dac_zero():
    sem = _road_map(half_width=3.0)
    assert _rewards(_straight(5.0), sem, speed=5.0)["dac"].item() == 1.0
    assert _rewards(_straight(5.0, lateral=8.0), sem, speed=5.0)["dac"].item() == 0.0
    # a vehicle on the road now is drivable (it stands on the road), not off-road
    assert _rewards(_straight(5.0), _road_map(3.0, vehicle_x=14.0), speed=5.0)["dac"].item() == 1.0


def test_nc_reads_the_map_nearest_in_time():
    # the vehicle is only in the last future map (t = 4 s); a stop short of it passes, driving into it fails
    clear = _road_map()
    future = torch.stack([clear, _road_map(vehicle_x=14.0)])
    assert pose_map_index(CFG).tolist() == [0, 1, 1, 1, 1, 2, 2, 2]  # maps at 0, 2, 4 s; ties -> later
    assert _rewards(_straight(5.0), clear, future, speed=5.0)["nc"].item() == 0.0
    assert _rewards(_straight(2.0), clear, future, speed=2.0)["nc"].item() == 1.0


def test_ttc_follows_its_formula_at_a_measured_distance():
    sem = _road_map(vehicle_x=12.0)
    r = _rewards(torch.zeros(1, 1, CFG.num_poses, 3), sem)
    front = CFG.ego_rear_axle_to_center + CFG.ego_length / 2  # the ego's front bumper at x = 4.05 m
    d = 12.0 - front
    assert r["d_min"].item() == pytest.approx(d, abs=0.3)  # cell centres: within half a cell
    expected = 1.0 / (1.0 + math.exp(-(r["d_min"].item() - CFG.ttc_d0) / CFG.ttc_scale))
    assert r["ttc"].item() == pytest.approx(expected, abs=1e-5)
    assert _rewards(torch.zeros(1, 1, CFG.num_poses, 3), _road_map())["ttc"].item() == 1.0  # nobody in view


def test_progress_reward_formula():
    speed = torch.tensor([5.0])
    on_plan = _straight(5.0)  # x_K = 20 m = mu_v: sigmoid(0)
    assert progress_reward(on_plan, speed, CFG).item() == pytest.approx(0.5)
    ahead = on_plan.clone()
    ahead[..., -1, 0] = 26.0  # sigma_v = max(0.3 * 20, 2) = 6
    assert progress_reward(ahead, speed, CFG).item() == pytest.approx(1 / (1 + math.exp(-1.0)))
    still = torch.zeros(1, 1, CFG.num_poses, 3)  # v = 0: mu = 0, sigma = 2
    assert progress_reward(still, torch.tensor([0.0]), CFG).item() == pytest.approx(0.5)


def test_comfort_reward_formula():
    assert comfort_reward(_straight(5.0), torch.tensor([[5.0, 0.0]]), CFG).item() == pytest.approx(1.0)
    t = torch.arange(1, CFG.num_poses + 1, dtype=torch.float32) * CFG.interval_length
    accel = torch.zeros(1, 1, CFG.num_poses, 3)
    accel[..., 0] = t**2  # a = 2 m/s^2 from rest
    # finite differences: a = (1, 2, 2, ...), jerk = (2, 0, ...)
    a_mean, j_mean = (1 + 2 * (CFG.num_poses - 1)) / CFG.num_poses, 2 / (CFG.num_poses - 1)
    expected = math.exp(-a_mean / CFG.comf_acc_scale) * math.exp(-j_mean / CFG.comf_jerk_scale)
    assert comfort_reward(accel, torch.zeros(1, 2), CFG).item() == pytest.approx(expected, rel=1e-5)


def test_weighted_sum_and_imagined_maps_shape():
    cfg = CFG
    b, s = 2, 3
    current = one_hot_maps(torch.stack([_road_map(), _road_map(vehicle_x=10.0)]), cfg)  # (B, C, H, W)
    future = current[:, None, None].repeat(1, s, cfg.wm_steps, 1, 1, 1)  # per-sample imagined maps
    traj = _straight(3.0).repeat(b, s, 1, 1)
    r = physical_rewards(traj, current, future, torch.tensor([[3.0, 0.0]] * b), cfg)
    assert all(v.shape == (b, s) for v in r.values())
    weighted = r["nc"] + r["dac"] + 0.4 * r["ep"] + 0.4 * r["ttc"] + 0.2 * r["comf"]
    assert torch.allclose(r["phy"], weighted)
    assert r["nc"][0].eq(1).all() and r["nc"][1].eq(0).all()


def test_advantages_are_normalised_per_group_and_equal_rewards_give_zero():
    rewards = torch.tensor([[1.0, 2.0, 3.0, 6.0], [5.0, 5.0, 5.0, 5.0]])
    adv = group_advantages(rewards, 1e-6)
    assert adv[0].mean().abs() < 1e-6 and adv[0].std(unbiased=False) == pytest.approx(1.0, abs=1e-4)
    assert torch.equal(adv[1], torch.zeros(4)) and torch.isfinite(adv).all()


def test_clipped_objective_matches_a_hand_computation():
    logp_old = torch.zeros(1, 3)
    logp_new = torch.log(torch.tensor([[1.5, 0.9, 0.5]]))  # ratios 1.5, 0.9, 0.5
    adv = torch.tensor([[1.0, -2.0, -1.0]])
    # min(r A, clip(r, 0.8, 1.2) A): 1.2 (clipped), -1.8, -0.8 (clipped: min(-0.5, -0.8))
    objective, stats = clipped_surrogate(logp_new, logp_old, adv, 0.2)
    assert objective.item() == pytest.approx((1.2 - 1.8 - 0.8) / 3)
    assert stats["clip_fraction"].item() == pytest.approx(2 / 3)
    assert stats["approx_kl"].item() >= 0


def test_gaussian_policy_log_prob_entropy_and_bounds(batch):
    cfg = small_config(vocab_path=batch["vocab"])
    policy = CoPhyAgent(cfg).model.refiner.policy
    assert torch.allclose(policy.log_std().exp()[0], torch.tensor(cfg.rl_init_std), rtol=1e-4)
    mean = torch.randn(2, cfg.num_poses, 3)
    samples = policy.sample(mean, 5)
    std = policy.log_std().exp()
    # samples are smooth: the offsets are the double integral of the noise, eta = second differences
    offsets = samples - mean[:, None]
    padded = torch.nn.functional.pad(offsets, (0, 0, 2, 0))  # two zero poses before the first
    eta = padded[..., 2:, :] - 2 * padded[..., 1:-1, :] + padded[..., :-2, :]
    manual = (-(eta**2) / (2 * std**2) - std.log() - 0.5 * math.log(2 * math.pi)).sum((-1, -2))
    assert torch.allclose(policy.log_prob(mean, samples), manual, atol=1e-3)
    white = CoPhyAgent(cfg.replace(rl_noise="white")).model.refiner.policy
    manual = (-(offsets**2) / (2 * std**2) - std.log() - 0.5 * math.log(2 * math.pi)).sum((-1, -2))
    assert torch.allclose(white.log_prob(mean, samples), manual, atol=1e-3)
    assert policy.entropy().item() == pytest.approx(float((0.5 + 0.5 * math.log(2 * math.pi) + std.log()).sum()))
    with torch.no_grad():
        policy.raw_log_std.fill_(100.0)
    assert policy.log_std().max().item() <= cfg.rl_log_std_max + 1e-6


def test_rl_step_trains_only_the_refiner(batch, tmp_path):
    # the tiny preset's planner: the kinematic prior (T_kin, gate) stays frozen with the rest
    il_cfg = small_config(vocab_path=batch["vocab"], refiner_kinematic_prior=True, score_kinematic_offset=True)
    il = CoPhyAgent(il_cfg)
    ckpt = str(tmp_path / "il.ckpt")
    torch.save({"state_dict": {f"agent.{k}": v for k, v in il.state_dict().items()}}, ckpt)
    cfg = il_cfg.replace(stage="rl", rl_init_checkpoint=ckpt, vocab_path="", rl_lr=1e-2, rl_group_size=4)
    agent = CoPhyAgent(cfg)  # constructed in RL mode: frozen modules already in eval mode (Lightning never
    frozen = agent.frozen_modules()  # calls train() at fit start)
    assert frozen and not any(m.training for f in frozen for m in f.modules()) and agent.model.refiner.training
    agent.eval().train()  # ... and train() keeps them there
    assert not any(m.training for f in frozen for m in f.modules()) and agent.model.refiner.training
    before = {n: p.detach().clone() for n, p in agent.named_parameters()}
    optimizer = agent.get_optimizers()["optimizer"]
    for _ in range(2):  # the second step also replays the first batch's group (E = 2)
        predictions = agent.forward(batch["features"])
        loss = agent.compute_loss(batch["features"], batch["targets"], predictions)
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
    assert torch.isfinite(loss)
    changed = {n for n, p in agent.named_parameters() if not torch.equal(p, before[n])}
    assert changed and all(n.startswith("model.refiner.") for n in changed)
    prior = [n for n, _ in agent.named_parameters() if n.startswith("model.refiner.kinematic")]
    assert prior and not changed.intersection(prior)  # T_kin's MLP and the gate did not move
    assert any(n.startswith("model.refiner.policy.") for n in changed)
    assert torch.equal(agent.model.prototypes, il.model.prototypes)
    terms = agent.last_loss_terms
    assert terms["rl_groups"] == 2.0 and abs(terms["rl_adv_mean"]) < 1e-4
    assert 0 <= terms["rl_clip_fraction"] <= 1 and terms["rl_reward_nc"] <= 1.0


def test_the_rl_anchor_has_the_full_il_losss_gradient_on_the_trainable_parameters(batch, tmp_path):
    """The RL stage computes only L_IL's refiner term (``anchor_losses``): on the parameters it trains, its gradient is
    that of the whole L_IL."""
    il_cfg = small_config(vocab_path=batch["vocab"], refiner_kinematic_prior=True, score_kinematic_offset=True)
    il = CoPhyAgent(il_cfg)
    ckpt = str(tmp_path / "il.ckpt")
    torch.save({"state_dict": {f"agent.{k}": v for k, v in il.state_dict().items()}}, ckpt)
    agent = CoPhyAgent(il_cfg.replace(stage="rl", rl_init_checkpoint=ckpt, vocab_path="", w_cmd=0.5)).train()
    features, targets = batch["features"], batch["targets"]
    encoded = agent.forward(features)
    prior = targets["cognitive_prior"].float()
    plan = agent.model.plan(encoded, prior)
    trainable = [p for p in agent.parameters() if p.requires_grad]
    full = il_losses(agent.config, agent.model, encoded, plan, targets, prior, agent.command_vectors())["loss"]
    anchor = anchor_losses(agent.config, agent.model, plan, targets)["loss"]
    assert float(anchor) < float(full)  # the frozen modules' terms are not in it ...
    full_grad = torch.autograd.grad(full, trainable, allow_unused=True, retain_graph=True)
    anchor_grad = torch.autograd.grad(anchor, trainable, allow_unused=True)  # (the policy's std is not in L_IL)
    assert sum(g is not None for g in anchor_grad) > 5
    for p, a, b in zip(trainable, full_grad, anchor_grad):  # ... and its gradient is the same
        torch.testing.assert_close(torch.zeros_like(p) if a is None else a, torch.zeros_like(p) if b is None else b)


def test_the_rl_stage_explores_with_its_own_rl_init_std_not_the_il_checkpoints(batch, tmp_path):
    il_cfg = small_config(vocab_path=batch["vocab"])
    il = CoPhyAgent(il_cfg)
    ckpt = str(tmp_path / "il.ckpt")
    torch.save({"state_dict": {f"agent.{k}": v for k, v in il.state_dict().items()}}, ckpt)
    wide = (0.3, 0.12, 0.018)
    agent = CoPhyAgent(il_cfg.replace(stage="rl", rl_init_checkpoint=ckpt, vocab_path="", rl_init_std=wide))
    std = agent.model.refiner.policy.log_std().exp()  # (T, 3)
    torch.testing.assert_close(std, torch.tensor(wide).expand_as(std), rtol=1e-4, atol=1e-6)
    il_std = il.model.refiner.policy.log_std().exp()
    torch.testing.assert_close(il_std, torch.tensor(il_cfg.rl_init_std).expand_as(il_std), rtol=1e-4, atol=1e-6)
    # everything else is the IL checkpoint's
    assert torch.equal(agent.model.refiner.head[-1].weight, il.model.refiner.head[-1].weight)


def test_group_agreement_samples_with_the_rl_configs_noise_and_leaves_the_agents_policy(batch):
    from cophy_agent.eval.rewards_eval import group_agreement

    cfg = small_config(vocab_path=batch["vocab"])
    agent = CoPhyAgent(cfg)
    items = [
        ({k: v[i] for k, v in batch["features"].items()}, {k: v[i] for k, v in batch["targets"].items()})
        for i in range(4)
    ]
    before = agent.model.refiner.policy.raw_log_std.detach().clone()
    wide = cfg.replace(rl_init_std=(0.3, 0.12, 0.018), rl_group_size=4)
    accel = group_agreement(agent, items, wide, batch_size=2)
    white = group_agreement(agent, items, wide.replace(rl_noise="white"), batch_size=2)
    assert torch.equal(agent.model.refiner.policy.raw_log_std, before)
    assert accel["groups"] == white["groups"] == 4
    assert white["ep"]["std_ground_truth"] > 0 and accel["ep"]["std_ground_truth"] > 0
    # the double-integrated noise spreads the last pose about 14x wider than per-waypoint noise of the same std
    assert accel["ep"]["std_ground_truth"] > 3 * white["ep"]["std_ground_truth"]


def test_rl_stage_needs_an_il_checkpoint(batch):
    with pytest.raises(ValueError, match="rl_init_checkpoint"):
        CoPhyAgent(small_config(vocab_path=batch["vocab"], stage="rl"))


def test_grpo_group_with_equal_rewards_is_finite():
    trainer = GRPOTrainer(CFG)
    adv = group_advantages(torch.ones(3, CFG.rl_group_size), CFG.rl_adv_eps)
    objective, _ = clipped_surrogate(torch.zeros(3, CFG.rl_group_size), torch.zeros(3, CFG.rl_group_size), adv, 0.2)
    assert objective.item() == 0.0 and trainer.buffer.maxlen == CFG.rl_epochs_per_batch


def test_raster_score_uses_the_paper_weights_whatever_the_run_trained_on():
    from cophy_agent.eval.rewards_eval import scoring_config

    cognitive_only = CFG.replace(r_w_nc=0.0, r_w_dac=0.0, r_w_ep=0.0, r_w_ttc=0.0, r_w_comf=0.0)
    scoring = scoring_config(cognitive_only)
    assert (scoring.r_w_nc, scoring.r_w_dac, scoring.r_w_ep, scoring.r_w_ttc, scoring.r_w_comf) == (1, 1, 0.4, 0.4, 0.2)
    assert scoring.lr == cognitive_only.lr and scoring.num_prototypes == cognitive_only.num_prototypes


def test_log_rewards_score_the_group_on_the_targets_ground_truth_maps(batch, tmp_path):
    """rl_reward_maps: log: the group's R_phy is the ground-truth-map reward of each sample, and the RL step needs
    the batch's targets for it."""
    from cophy_agent.data.features import status_velocity
    from cophy_agent.rl.rewards import ground_truth_rewards

    il_cfg = small_config(vocab_path=batch["vocab"])
    il = CoPhyAgent(il_cfg)
    ckpt = str(tmp_path / "il.ckpt")
    torch.save({"state_dict": {f"agent.{k}": v for k, v in il.state_dict().items()}}, ckpt)
    cfg = il_cfg.replace(stage="rl", rl_init_checkpoint=ckpt, vocab_path="", rl_group_size=4, rl_reward_maps="log")
    agent = CoPhyAgent(cfg)
    predictions = agent.forward(batch["features"])
    prior = batch["targets"]["cognitive_prior"].float()
    encoded = {**predictions, "velocity": status_velocity(batch["features"]["status_feature"])}
    plan = agent.model.plan(predictions, prior)
    group = GRPOTrainer(cfg).rollout(agent.model, encoded, plan, prior, prior, batch["targets"])
    truth = ground_truth_rewards(group["samples"], batch["targets"], encoded["velocity"], cfg)
    torch.testing.assert_close(group["rewards"]["phy"], truth["phy"])
    assert group["rewards"]["phy"].std(dim=1).sum() > 0  # the samples differ on the logged maps
    with pytest.raises(KeyError, match="rl_reward_maps: log"):
        GRPOTrainer(cfg).rollout(agent.model, encoded, plan, prior, prior)
    loss = agent.compute_loss(batch["features"], batch["targets"], agent.forward(batch["features"]))
    assert torch.isfinite(loss)
    with pytest.raises(ValueError, match="rl_reward_maps must be"):
        small_config(rl_reward_maps="gt")


def test_group_stats_say_whether_the_imagined_advantages_point_up_in_ground_truth():
    from cophy_agent.eval.rewards_eval import _group_stats

    truth = np.array([[0.0, 1.0, 2.0, 3.0], [3.0, 1.0, 0.0, 2.0]])
    same = _group_stats(truth * 2.0 + 1.0, truth)  # a monotone imagined reward: the same ranking
    assert same["spearman"] == pytest.approx(1.0) and same["same_best"] == 1.0
    assert (
        same["gt_gain_imagined"] == pytest.approx(same["gt_gain_ground_truth"], rel=1e-3)
        and same["gt_gain_imagined"] > 0
    )
    reversed_ = _group_stats(-truth, truth)
    assert reversed_["spearman"] == pytest.approx(-1.0) and reversed_["same_best"] == 0.0
    assert reversed_["gt_gain_imagined"] == pytest.approx(-same["gt_gain_imagined"], rel=1e-3)
    flat = _group_stats(np.ones_like(truth), truth)  # an imagined reward that does not vary says nothing
    assert flat["groups_varying"] == 0 and flat["gt_gain_imagined"] == 0.0


def test_grpo_room_bounds_the_plan_by_its_best_candidate_and_scores_the_expert(batch):
    """grpo_room: the plan is one of the candidates, so the best candidate's R_phy is at least the plan's; the best
    sample of a group at least the group's mean; the expert row is the logged trajectory's ground-truth reward."""
    from cophy_agent.data.features import status_velocity
    from cophy_agent.eval.rewards_eval import grpo_room, scoring_config
    from cophy_agent.rl.rewards import ground_truth_rewards

    cfg = small_config(vocab_path=batch["vocab"])
    agent = CoPhyAgent(cfg)
    items = [
        ({k: v[i] for k, v in batch["features"].items()}, {k: v[i] for k, v in batch["targets"].items()})
        for i in range(4)
    ]
    room = grpo_room(agent, items, cfg.replace(rl_init_std=(0.3, 0.12, 0.018), rl_group_size=4), batch_size=2)
    assert set(room) == {"selected", "expert", "best_candidate", "group_mean", "best_of_group"}
    assert room["best_candidate"]["phy"] >= room["selected"]["phy"] - 1e-6
    assert room["best_of_group"]["phy"] >= room["group_mean"]["phy"] - 1e-6
    velocity = status_velocity(batch["features"]["status_feature"][:4])
    targets = {k: v[:4] for k, v in batch["targets"].items()}
    expert = ground_truth_rewards(targets["trajectory"].float()[:, None], targets, velocity, scoring_config(cfg))
    assert room["expert"]["phy"] == pytest.approx(float(expert["phy"].mean()), abs=1e-5)
    assert room["expert"]["comf"] == pytest.approx(float(expert["comf"].mean()), abs=1e-5)
