"""The world model's shortlist (``wm_candidates``): a light pre-score picks the candidates that are rolled out and
scored by s_phy; selection, losses and the imagination metrics stay inside it."""

from __future__ import annotations

import pytest
import torch

from cophy_agent.agent import CoPhyAgent
from cophy_agent.config import CoPhyConfig
from cophy_agent.eval.shortlist import full_rollout, shortlist_recall
from cophy_agent.losses import il_losses, nearest_prototype
from cophy_agent.model.selection import shortlist, shortlisted_only

from .conftest import N, small_config

R = 5  # the shortlist's size in these tests (of N = 16)


def test_the_shortlist_holds_the_kept_candidates_then_the_best_pre_scores():
    pre = torch.tensor([[0.0, 5.0, 1.0, 4.0, 3.0, 2.0]])
    assert shortlist(pre, 3).tolist() == [[1, 3, 4]]
    assert shortlist(pre, 2, keep=torch.tensor([[0]])).tolist() == [[0, 1, 3]]  # kept first, then 2 by pre-score
    assert shortlist(pre, 10).shape == (1, 6)  # never more than N
    s_co = torch.ones(1, 6)
    masked = shortlisted_only(s_co, torch.tensor([[1, 3]]))
    assert masked.tolist() == [[float("-inf"), 1.0, float("-inf"), 1.0, float("-inf"), float("-inf")]]
    assert torch.equal(shortlisted_only(s_co, None), s_co)


def test_wm_candidates_is_checked_and_at_least_n_rolls_out_every_candidate():
    with pytest.raises(ValueError, match="wm_candidates must be 0"):
        CoPhyConfig.tiny(wm_candidates=-1)
    assert CoPhyConfig.tiny().shortlist_size == 0 and CoPhyConfig.paper().shortlist_size == 32  # the presets'
    small_world = CoPhyConfig.tiny(num_prototypes=16, wm_candidates=16)  # no larger than the shortlist: all
    assert small_world.wm_candidates == 16 and small_world.shortlist_size == 0
    assert CoPhyConfig.tiny(num_prototypes=17, wm_candidates=16).shortlist_size == 16
    assert CoPhyConfig.paper().with_shortlist(0).wm_explore == 0  # the paper's rollout of all N, no exploration
    with pytest.raises(ValueError, match="under safety_top_k=8"):
        CoPhyConfig.tiny(wm_candidates=4, safety_top_k=8)
    with pytest.raises(ValueError, match="wm_candidates is 0"):
        CoPhyConfig.tiny(wm_candidates=0, wm_explore=4)


@pytest.fixture(scope="module")
def shortlisted(batch):
    torch.manual_seed(0)
    cfg = small_config(vocab_path=batch["vocab"], wm_candidates=R, safety_top_k=3, command_top_k=3)
    agent = CoPhyAgent(cfg).eval()
    with torch.no_grad():  # a pre-score that is not flat, so the shortlist is not the first R by index
        agent.model.pre_score.head[-1].weight.normal_(0, 1.0)
    features = {k: v[:4] for k, v in batch["features"].items()}
    return agent, features


def test_only_the_shortlist_is_rolled_out_and_scored(shortlisted):
    agent, features = shortlisted
    cfg = agent.config
    with torch.no_grad():
        out = agent(features)
    b = 4
    rolled = out["rolled"]
    assert rolled.shape == (b, R)
    assert out["wm_states"].shape == (b, R, cfg.wm_steps, cfg.bev_grid**2, cfg.d_model)
    assert out["wm_egos"].shape == (b, R, cfg.wm_steps, cfg.d_model)
    assert torch.equal(rolled, out["pre_logits"].topk(R, dim=1).indices)
    inside = torch.zeros(b, N, dtype=torch.bool).scatter(1, rolled, True)
    assert (out["s_phy"][~inside] == 0).all() and (out["s_phy"][inside] > 0).all()
    torch.testing.assert_close(out["s_phy"].sum(-1), torch.ones(b))
    assert inside.gather(1, out["selected_index"][:, None]).all()  # psi cannot pick a candidate without rollout
    assert out["imagined_maps"].shape == (b, cfg.wm_steps, cfg.num_bev_classes, 128, 256)
    # the places of candidates in the rollout; one outside the shortlist has none
    assert torch.equal(agent.model.slots(out, rolled), torch.arange(R).expand(b, R))
    outside = (~inside).float().argmax(dim=1)  # (B,)
    with pytest.raises(ValueError, match="outside the world model's shortlist"):
        agent.model.slots(out, outside)


def test_a_command_keeps_its_matches_in_the_shortlist(shortlisted):
    agent, features = shortlisted
    with torch.no_grad():
        out = agent(features, command="slow down")
    matches = out["s_co"].topk(3, dim=1).indices  # (B, 3): the command's eligible candidates
    assert out["rolled"].shape == (4, R + 3)
    for b in range(4):
        assert set(matches[b].tolist()) <= set(out["rolled"][b].tolist())
        assert int(out["selected_index"][b]) in out["rolled"][b].tolist()


def test_training_keeps_the_expert_nearest_prototype_and_trains_the_pre_score(shortlisted, batch):
    agent, _ = shortlisted
    agent = CoPhyAgent(agent.config)
    agent.load_state_dict(shortlisted[0].state_dict())
    agent.train()
    features = {k: v[:4] for k, v in batch["features"].items()}
    targets = {k: v[:4] for k, v in batch["targets"].items()}
    predictions = agent(features)
    nearest = nearest_prototype(agent.model.prototypes, targets["trajectory"])  # (B,)
    plan = agent.model.plan(predictions, predictions["cognitive_vector"], keep=nearest[:, None])
    assert (plan["rolled"][:, 0] == nearest).all()
    losses = il_losses(agent.config, agent.model, predictions, plan, targets, targets["cognitive_prior"])
    assert torch.isfinite(losses["loss_pre"]) and torch.isfinite(losses["loss_phy"])
    losses["loss"].backward()
    assert agent.model.pre_score.head[0].weight.grad.abs().sum() > 0
    loss = agent.compute_loss(features, targets, agent(features))  # the NAVSIM route builds the same plan
    assert torch.isfinite(loss)


def test_wm_explore_rolls_out_random_candidates_in_training_only(shortlisted, batch):
    """wm_explore: in training the shortlist also holds random candidates (more than the pre-score's R and the
    expert-nearest one, over a few batches some the pre-score ranks low); inference keeps R."""
    base, features = shortlisted
    agent = CoPhyAgent(base.config.replace(wm_explore=3))
    agent.load_state_dict(base.state_dict())
    targets = {k: v[:4] for k, v in batch["targets"].items()}
    rolled = []
    original = agent.model.plan

    def spy(*args, **kwargs):
        plan = original(*args, **kwargs)
        rolled.append(plan["rolled"])
        return plan

    agent.model.plan = spy
    torch.manual_seed(1)
    for _ in range(3):
        assert torch.isfinite(agent.compute_loss(features, targets, agent(features)))
    plain = base.model.plan(base(features), base(features)["cognitive_vector"])["rolled"]  # (B, R)
    assert plain.shape[1] == R and all(r.shape[1] > R + 1 for r in rolled)
    outside = [set(r[i].tolist()) - set(plain[i].tolist()) for r in rolled for i in range(r.shape[0])]
    assert sum(len(o) > 1 for o in outside) > 0  # more than the expert-nearest one outside the pre-score's R


def test_the_rl_stage_rolls_out_inferences_shortlist_and_samples_around_its_choice(shortlisted, batch, tmp_path):
    """GRPO's plan is inference's: the pre-score's R (no expert-nearest or wm_explore candidates, which IL adds),
    and its group is centred on the first of that plan's selection order."""
    from cophy_agent.rl.grpo import GRPOTrainer

    base, features = shortlisted
    ckpt = str(tmp_path / "il.ckpt")
    torch.save({"state_dict": {f"agent.{k}": v for k, v in base.state_dict().items()}}, ckpt)
    rl_cfg = base.config.replace(wm_explore=3, stage="rl", rl_init_checkpoint=ckpt, vocab_path="", rl_group_size=2)
    agent = CoPhyAgent(rl_cfg).train()
    targets = {k: v[:4] for k, v in batch["targets"].items()}
    plans, groups = [], []
    agent._grpo = GRPOTrainer(agent.config)
    original_plan, original_rollout = agent.model.plan, agent._grpo.rollout
    agent.model.plan = lambda *a, **k: plans.append(original_plan(*a, **k)) or plans[-1]
    agent._grpo.rollout = lambda *a, **k: groups.append(original_rollout(*a, **k)) or groups[-1]
    encoded = agent(features)
    assert torch.isfinite(agent.compute_loss(features, targets, encoded))
    cond = agent.planner_condition(targets["cognitive_prior"].float(), encoded["cognitive_vector"])
    with torch.no_grad():
        plain = original_plan(encoded, cond)  # no candidate kept: inference's shortlist
    assert plans[0]["rolled"].shape[1] == R and torch.equal(plans[0]["rolled"], plain["rolled"])
    assert torch.equal(groups[0]["index"], agent.model.selection_order(plain).argmax(dim=1))


def test_a_shortlist_of_all_n_gives_the_full_rollouts_scores(batch):
    """The shortlist machinery (gather, scatter, slots) is exact: with every candidate on it, s_phy and the
    selection are those of the model without one (same weights)."""
    torch.manual_seed(0)
    cfg = small_config(vocab_path=batch["vocab"], safety_top_k=3, wm_candidates=N)
    full = CoPhyAgent(cfg).eval()
    assert full.model.pre_score is None  # wm_candidates >= N: every candidate rolled out, no pre-score
    listed = CoPhyAgent(cfg.replace(wm_candidates=R)).eval()
    missing, unexpected = listed.load_state_dict(full.state_dict(), strict=False)
    assert not unexpected and missing and all(k.startswith("model.pre_score.") for k in missing)
    features = {k: v[:4] for k, v in batch["features"].items()}
    with torch.no_grad(), full_rollout(listed.model):  # the shortlist widened to all N
        a, b = full(features), listed(features)
    assert not torch.equal(b["rolled"], torch.arange(N).expand(4, N))  # a permutation, not the identity
    torch.testing.assert_close(a["s_phy"], b["s_phy"], atol=1e-6, rtol=1e-5)
    assert torch.equal(a["selected_index"], b["selected_index"])
    torch.testing.assert_close(a["imagined_maps"], b["imagined_maps"], atol=1e-5, rtol=1e-4)


def test_shortlist_recall_compares_the_choice_with_the_full_rollouts(shortlisted, batch):
    agent, _ = shortlisted
    pairs = [
        ({k: v[i] for k, v in batch["features"].items()}, {"trajectory": batch["targets"]["trajectory"][i]})
        for i in range(4)
    ]
    report = shortlist_recall(agent, pairs, batch_size=2)
    assert report["scenes"] == 4 and 0.0 <= report["agreement"] <= report["recall"] <= 1.0
    assert agent.config.wm_candidates == R  # restored after the full rollout
    with pytest.raises(ValueError, match="needs a model with a shortlist"):
        shortlist_recall(CoPhyAgent(small_config(vocab_path=batch["vocab"])), pairs)  # every candidate
