"""Intent commands: the compliance checks, L_cmd, and the selection rule that keeps a command from trading
imagined safety for compliance."""

from __future__ import annotations

from typing import Optional

import numpy as np
import pytest
import torch

from cophy_agent.agent import CoPhyAgent
from cophy_agent.cognition.intent import INTENT_COMMANDS, compliance, complies
from cophy_agent.config import CoPhyConfig
from cophy_agent.losses import command_loss
from cophy_agent.model.cognition import CognitiveScorer
from cophy_agent.model.selection import command_choice

from .conftest import plans_under, small_config


def straight(speed: float, lateral: float = 0.0, cfg: Optional[CoPhyConfig] = None) -> np.ndarray:
    """A trajectory (T, 3) at ``speed`` m/s along x, ending ``lateral`` m to the left."""
    cfg = cfg or CoPhyConfig()
    t = np.arange(1, cfg.num_poses + 1) * cfg.interval_length
    y = lateral * t / t[-1]
    return np.stack([speed * t, y, np.zeros_like(t)], axis=-1)


def test_compliance_is_one_check_for_numpy_and_torch_trajectories_and_batches():
    cfg = CoPhyConfig()
    expert = straight(8.0)
    cases = {
        "speed up": (straight(9.0), straight(8.2)),
        "slow down": (straight(7.0), straight(7.8)),
        "change lanes to the left": (straight(8.0, 2.0), straight(8.0, 1.0)),
        "change lanes to the right": (straight(8.0, -2.0), straight(8.0, -1.0)),
        "pull over": (straight(6.0, -2.0), straight(8.0, -2.0)),
        "stop": (straight(0.2), straight(1.0)),
    }
    assert set(cases) == set(INTENT_COMMANDS)
    for command, (yes, no) in cases.items():
        assert complies(command, yes, expert, cfg) and not complies(command, no, expert, cfg), command
        batch = torch.from_numpy(np.stack([yes, no]))[None]  # (1, 2, T, 3): candidates of one scene
        got = compliance(command, batch, torch.from_numpy(expert)[None, None], cfg)
        assert got.tolist() == [[True, False]], command
    with pytest.raises(ValueError, match="no compliance check for command 'fly'"):
        complies("fly", expert, expert, cfg)


def test_command_loss_ranks_the_complying_candidates_first():
    torch.manual_seed(0)
    cfg = small_config()
    scorer = CognitiveScorer(cfg)
    expert = torch.from_numpy(straight(8.0, cfg=cfg)).float()[None]  # (1, T, 3)
    speeds = [2.0, 6.0, 8.0, 10.0, 12.0, 0.1]
    candidates = torch.from_numpy(np.stack([straight(v, cfg=cfg) for v in speeds])).float()[None]  # (1, 6, T, 3)
    commands = ["speed up", "slow down"]
    vectors = torch.randn(2, cfg.cognitive_dim)
    before = command_loss(scorer, candidates, expert, commands, vectors, cfg)
    opt = torch.optim.Adam(scorer.parameters(), lr=1e-2)
    for _ in range(100):
        opt.zero_grad()
        command_loss(scorer, candidates, expert, commands, vectors, cfg).backward()
        opt.step()
    after = command_loss(scorer, candidates, expert, commands, vectors, cfg)
    assert after < 0.5 * before
    with torch.no_grad():
        s_co = torch.stack([scorer(candidates, v[None])[0] for v in vectors])  # (2, 6)
    faster = torch.tensor([v >= 8.5 for v in speeds])
    slower = torch.tensor([v <= 7.5 for v in speeds])
    assert s_co[0, faster].min() > s_co[0, ~faster].max()  # "speed up": 10 and 12 m/s above the rest
    assert s_co[1, slower].min() > s_co[1, ~slower].max()  # "slow down": 0.1, 2 and 6 m/s above the rest
    # a command no candidate complies with does not count (and gives no NaN)
    none = command_loss(scorer, candidates[:, 2:3], expert, commands, vectors, cfg)
    assert none.item() == 0.0


def test_a_command_takes_its_first_imagined_safe_candidate_not_colliding_more_than_the_plain_choice():
    order = torch.tensor([[4, 5, 6], [4, 5, 6], [4, 5, 6]])
    hazard = torch.tensor([[1.5, 0.4, 0.2], [0.3, 0.3, 0.3], [1.2, 1.1, 0.9]])
    collision = torch.tensor([[0.6, 0.2, 0.1], [0.25, 0.3, 0.1], [0.6, 0.5, 0.4]])
    reference, reference_collision = torch.tensor([1, 1, 1]), torch.tensor([0.2, 0.2, 0.2])
    index, declined = command_choice(order, hazard, collision, reference, reference_collision, margin=0.0)
    # row 0: 4 is unsafe, 5 is safe and collides no more than the reference: 5; row 1: 4 and 5 collide more
    # than the reference (0.25, 0.3 > 0.2), 6 does not: 6; row 2: 4, 5 unsafe, 6 colliding more: declined
    assert index.tolist() == [5, 6, 1] and declined.tolist() == [False, False, True]
    index, _ = command_choice(order, hazard, collision, reference, reference_collision, margin=0.06)
    assert index.tolist() == [5, 4, 1]


@pytest.fixture(scope="module")
def commanded(batch):
    torch.manual_seed(0)
    cfg = small_config(vocab_path=batch["vocab"], safety_top_k=4, command_top_k=3)
    features = {k: v[:2] for k, v in batch["features"].items()}
    return CoPhyAgent(cfg).eval(), features


def test_a_command_takes_one_of_its_best_matches_or_keeps_the_plain_choice(commanded):
    agent, features = commanded
    with torch.no_grad():
        out = agent(features, command="slow down")
        plain = agent(features)  # the plan without the command, whose choice is the reference
    top = out["s_co"].topk(3, dim=1).indices  # (B, 3): the command's eligible candidates
    rows = torch.arange(2)
    for b in range(2):
        if out["command_declined"][b]:
            assert out["selected_index"][b] == plain["selected_index"][b]
            torch.testing.assert_close(out["trajectory"][b], plain["trajectory"][b])
        else:
            assert out["selected_index"][b] in top[b]
            torch.testing.assert_close(out["trajectory"][b], out["candidates"][rows, out["selected_index"]][b])


def command_and_plain(agent, features, command: str):
    """The agent's plans with ``command`` and without one (no gradients)."""
    with torch.no_grad():
        return agent(features, command=command), agent(features)


def test_a_command_is_declined_where_its_candidates_are_imagined_to_collide(commanded, monkeypatch):
    agent, features = commanded
    model = agent.model

    def scores(encoded, plan, index):  # every candidate imagined on a vehicle (hazard 1.8)
        collision = torch.full(index.shape, 0.9)
        return collision, torch.zeros_like(collision)

    monkeypatch.setattr(model, "imagined_scores", scores)
    out, plain = command_and_plain(agent, features, "speed up")
    # none is imagined safe: the command is declined and the plain plan's choice (its order's first) is kept
    assert out["command_declined"].all()
    assert torch.equal(plain["selected_index"], model.selection_order(plain).argmax(dim=1))
    assert torch.equal(out["selected_index"], plain["selected_index"])
    torch.testing.assert_close(out["trajectory"], plain["trajectory"])
    torch.testing.assert_close(out["imagined_maps"], plain["imagined_maps"])


def test_a_command_is_judged_against_the_plan_without_it_not_its_own_plans_order(commanded, monkeypatch):
    """The command's C also moves the candidates (the refiner reads it): here it takes every candidate 100 m
    further ahead.  The reference is the plain plan's choice, in view, so every match leaves the window further
    and the command is declined; judged against its own plan's order without the command (every candidate
    moved alike) it would have passed (the seed-1 demo's 'speed up', docs/results.md)."""
    agent, features = commanded
    model = agent.model
    real = model.plan

    def plan(encoded, c, keep=None, command=False):
        out = real(encoded, c, keep, command)
        if command:
            out = {**out, "candidates": out["candidates"] + torch.tensor([100.0, 0.0, 0.0])}
        return out

    monkeypatch.setattr(model, "cfg", agent.config.replace(command_in_view=True))
    monkeypatch.setattr(model, "plan", plan)
    out, plain = command_and_plain(agent, features, "speed up")
    assert out["command_declined"].all()
    torch.testing.assert_close(out["trajectory"], plain["trajectory"])
    with pytest.raises(ValueError, match="reference"):
        model.select(out, out, command=True)


def test_command_fields_are_checked():
    with pytest.raises(ValueError, match="w_cmd"):
        CoPhyConfig(w_cmd=-1.0)
    with pytest.raises(ValueError, match="command_safety_margin"):
        CoPhyConfig(command_safety_margin=-0.1)


def test_a_checkpoint_config_with_the_retired_command_switch_loads_at_its_surviving_value():
    from cophy_agent.training.pipeline import config_from_dict

    assert config_from_dict({"command_conditioning": "all", "w_cmd": 0.5}).w_cmd == 0.5
    with pytest.raises(ValueError, match="'command_conditioning' was removed .* only command_conditioning='all'"):
        config_from_dict({"command_conditioning": "score"})


def test_a_command_may_not_leave_the_imagined_window_further_than_the_plain_choice(commanded):
    """command_in_view: beyond the BEV window (32 m ahead) nothing is imagined; a command's candidate that drives
    further out of it than the plain choice is not taken (here every one: the command is declined)."""
    from cophy_agent.rl.rewards import beyond_view

    agent, features = commanded
    cfg = agent.config
    straight = torch.zeros(1, 2, cfg.num_poses, 3)
    straight[0, 0, :, 0] = torch.linspace(1.0, 20.0, cfg.num_poses)  # ends 20 m ahead: in view
    straight[0, 1, :, 0] = torch.linspace(2.0, 40.0, cfg.num_poses)  # ends 40 m ahead: its box out by ~11 m
    out = beyond_view(straight, cfg)[0]
    front = cfg.ego_rear_axle_to_center + cfg.ego_length / 2
    assert out[0] == 0.0 and out[1].item() == pytest.approx(40.0 + front - 32.0, abs=cfg.bev_pixel_size)
    model = agent.model
    with torch.no_grad():
        plain = agent(features)
        model.cfg = cfg.replace(command_in_view=True)
        try:
            reference, extra = model.select(plain, plain, command=False)
            rows = torch.arange(reference.shape[0])
            commanded = {**plain, "candidates": plain["candidates"].clone()}
            commanded["candidates"][..., 0] += 100.0  # every candidate 100 m further ahead than planned
            judged = (plain["candidates"][rows, reference], extra["selected_collision"])
            chosen, out_far = model.select(plain, commanded, command=True, reference=judged)
        finally:
            model.cfg = cfg
    assert out_far["command_declined"].all() and (chosen == -1).all()  # -1: the plain choice stands (forward)


def test_command_relative_takes_only_candidates_doing_what_the_command_asks_of_the_plain_choice(commanded):
    """command_relative: a command's candidate must comply with the command relative to the no-command choice
    (cognition.intent's check, which the evaluation applies against the expert).  Here the command's plan holds
    the plain choice 30 % faster (even candidates) and 30 % slower (odd ones), an odd one first by s_co and
    s_phy, everything imagined safe: without the check "speed up" takes a slower candidate, with it a faster one."""
    agent, features = commanded
    model = agent.model
    cfg = agent.config.replace(safety_collision_threshold=1.0, safety_offroad_threshold=1.0)
    real = model.plan
    with torch.no_grad():
        plain = agent(features)

    def plan(encoded, c, keep=None, command=False):
        out = real(encoded, c, keep, command)
        if command:
            n = out["candidates"].shape[1]
            scale = torch.where(torch.arange(n) % 2 == 0, 1.3, 0.7)[None, :, None]  # (1, N, 1)
            moved = plain["trajectory"][:, None].repeat(1, n, 1, 1)  # (B, N, T, 3)
            moved[..., :2] = moved[..., :2] * scale[..., None]
            rank = torch.linspace(1.0, 0.0, n)[None].repeat(moved.shape[0], 1)  # candidate 0 first ...
            rank[:, 1] = 2.0  # ... but an odd (slower) one before it
            out = {**out, "candidates": moved, "s_co": rank, "s_phy": rank.softmax(dim=1)}
        return out

    configs = {relative: cfg.replace(command_relative=relative) for relative in (False, True)}
    chosen = plans_under(agent, features, "speed up", configs, plan=plan)
    assert agent.command_check("speed up") is not None and agent.command_check("drive like my grandmother") is None
    assert not chosen[False]["command_declined"].any() and (chosen[False]["selected_index"] == 1).all()
    assert not chosen[True]["command_declined"].any() and (chosen[True]["selected_index"] % 2 == 0).all()
