"""The collision probe (``collision_probe``): its label on hand-built maps, L_coll reaching the probe and nothing
else, the plans unchanged by it, and its AUROC in eval.imagination."""

from __future__ import annotations

import pytest
import torch

from cophy_agent.rl.rewards import ground_truth_collisions, ground_truth_rewards

from .conftest import small_config
from .test_rl import CFG, IDS, _road_map, _straight


def test_the_probe_label_is_a_collision_on_the_ground_truth_maps():
    future = _road_map(vehicle_x=14.0)[None].expand(CFG.wm_steps, -1, -1)  # (K, H, W): a vehicle 14 m ahead
    targets = {"bev_semantic_map": _road_map()[None], "future_bev_semantic_maps": future[None]}
    through = _straight(5.0)  # reaches x = 20 m through the vehicle
    beside = _straight(5.0)
    beside[..., 1] = 4.0  # one lane to the left all along
    both = torch.cat([through, beside], dim=1)  # (1, 2, T, 3)
    labels = ground_truth_collisions(both, targets, CFG)  # (1, 2)
    assert labels.tolist() == [[1.0, 0.0]]
    # the label eval.imagination measures the scores against: R_NC = 0 on the same maps
    nc = ground_truth_rewards(both, targets, torch.tensor([[5.0, 0.0]]), CFG)["nc"]
    assert torch.equal(labels, (nc < 0.5).float())
    assert IDS["vehicle"] in future.unique().tolist()


def _agent(cfg, seed=0):
    from cophy_agent.agent import CoPhyAgent

    torch.manual_seed(seed)
    return CoPhyAgent(cfg)


def _il_step(agent, batch):
    """One IL forward and backward at a fixed seed (the world model's random candidate) -> its losses."""
    from cophy_agent.losses import il_losses

    torch.manual_seed(1)
    targets = batch["targets"]
    encoded = agent.train().forward(batch["features"])
    prior = targets["cognitive_prior"].float()
    plan = agent.model.plan(encoded, agent.planner_condition(prior, encoded["cognitive_vector"]))
    losses = il_losses(agent.config, agent.model, encoded, plan, targets, prior)
    losses["loss"].backward()
    return plan, losses


def test_l_coll_trains_the_probe_alone(batch):
    plain_cfg = small_config(vocab_path=batch["vocab"], wm_candidates=5)
    plain = _agent(plain_cfg)
    after_plain = torch.rand(4)  # the next draws of the global RNG (the batches', the random candidate's)
    probed = _agent(plain_cfg.replace(collision_probe=True))
    torch.testing.assert_close(torch.rand(4), after_plain, rtol=0, atol=0)
    assert plain.model.collision_probe is None and probed.model.collision_probe is not None
    # every other module starts from the same weights (the probe is drawn from a forked RNG) ...
    probed_state = probed.model.state_dict()
    for name, value in plain.model.state_dict().items():
        torch.testing.assert_close(probed_state[name], value, rtol=0, atol=0)
    plain_plan, plain_losses = _il_step(plain, batch)
    plan, losses = _il_step(probed, batch)
    assert plan["collision_logits"].shape == plan["rolled"].shape  # (B, R): one per rolled-out candidate
    assert "loss_coll" not in plain_losses and torch.isfinite(losses["loss_coll"])
    torch.testing.assert_close(losses["loss"] - losses["loss_coll"], plain_losses["loss"])
    assert probed.model.collision_probe.head[0].weight.grad.abs().sum() > 0
    with pytest.raises(ValueError, match="collision_probe_candidates"):
        small_config(collision_probe_candidates=0)
    # ... and receives the same gradient: L_coll reaches the probe and nothing else
    plain_params = dict(plain.model.named_parameters())
    for name, param in probed.model.named_parameters():
        if name.startswith("collision_probe."):
            continue
        if param.grad is None:
            assert plain_params[name].grad is None, name
        else:
            torch.testing.assert_close(param.grad, plain_params[name].grad, rtol=0, atol=0, msg=name)


def test_the_probe_changes_no_plan_and_eval_reports_its_auroc(batch):
    from cophy_agent.eval.imagination import imagination_markdown, imagination_metrics

    cfg = small_config(vocab_path=batch["vocab"], wm_candidates=5, safety_top_k=3)
    plain, probed = _agent(cfg).eval(), _agent(cfg.replace(collision_probe=True)).eval()
    with torch.no_grad():
        a, b = plain.forward(batch["features"]), probed.forward(batch["features"])
    torch.testing.assert_close(a["trajectory"], b["trajectory"], rtol=0, atol=0)
    assert "collision_logits" in b and "collision_logits" not in a
    n = batch["features"]["status_feature"].shape[0]
    dataset = [
        ({k: v[i] for k, v in batch["features"].items()}, {k: v[i] for k, v in batch["targets"].items()})
        for i in range(n)
    ]
    out = imagination_metrics(probed, dataset, candidates_per_scene=4, batch_size=3)
    assert "collision_probe" not in imagination_metrics(plain, dataset, candidates_per_scene=4, batch_size=3)
    probe = out["collision_probe"]
    assert probe["gt_rate"] == out["collision"]["gt_rate"]  # the same candidates and labels as the maps' score
    assert 0.0 <= probe["imagined_rate"] <= 1.0
    assert "the collision probe on the imagined states" in imagination_markdown(out)


def test_a_checkpoint_trained_without_the_probe_names_the_switch(batch, tmp_path):
    from cophy_agent.agent import load_agent_state

    cfg = small_config(vocab_path=batch["vocab"])
    path = str(tmp_path / "plain.pt")
    torch.save(_agent(cfg).state_dict(), path)
    with pytest.raises(ValueError, match="trained without collision_probe: set collision_probe: false"):
        load_agent_state(_agent(cfg.replace(collision_probe=True)), path)
    load_agent_state(_agent(cfg), path)  # the config it was trained with loads it
    probed = str(tmp_path / "probed.pt")
    torch.save(_agent(cfg.replace(collision_probe=True)).state_dict(), probed)
    with pytest.raises(ValueError, match="trained with collision_probe: set collision_probe as in its training"):
        load_agent_state(_agent(cfg), probed)


def test_the_switch_hint_names_every_optional_module_and_nothing_for_other_keys():
    from cophy_agent.agent import switch_hint

    hint = switch_hint(["model.collision_probe.net.0.weight"], ["model.agent_detector.head.bias"])
    assert "without collision_probe" in hint and "with agent_detector" in hint
    assert "collision_probe: false" in hint and "agent_forecast as in its training (not false)" in hint
    assert "wm_candidates: 0" in switch_hint(["model.pre_score.mlp.weight"], [])
    assert switch_hint(["model.collision_probe.net.0.weight", "model.refiner.gate"], []) == ""
    assert switch_hint([], ["model.decoder.extra"]) == ""
