"""command_max_reverse: with a command, candidates that drive backwards come after every forward one and are never
its match; the plan without a command is not affected."""

from __future__ import annotations

import pytest
import torch

from cophy_agent.agent import CoPhyAgent
from cophy_agent.config import CoPhyConfig
from cophy_agent.model.selection import command_eligible, preference, reversing

from .conftest import small_config


def poses(xs) -> torch.Tensor:
    """Poses (T, 3) at distances ``xs`` straight ahead of the origin."""
    xs = torch.tensor(xs, dtype=torch.float32)
    return torch.stack([xs, torch.zeros_like(xs), torch.zeros_like(xs)], dim=-1)


def test_reversing_is_a_step_backwards_along_the_previous_heading():
    forward = poses([1.0, 2.0, 3.0, 4.0])
    stopped = poses([0.0, 0.0, 0.0, 0.0])
    jitter = poses([1.0, 0.9, 1.0, 1.1])  # 0.1 m back: within a 0.25 m tolerance
    back = poses([1.0, 2.0, 1.5, 1.0])  # 0.5 m back a step
    turned = torch.zeros(4, 3)  # a U-turn: 1.5 m a step, each along the heading before it, turning 0.8 rad a step
    for i in range(4):
        prev = turned[i - 1] if i else torch.zeros(3)
        turned[i] = prev + torch.tensor([1.5 * torch.cos(prev[2]), 1.5 * torch.sin(prev[2]), 0.8])
    from_start = poses([-0.5, 0.5, 1.0, 1.5])  # its first step backwards from the current pose
    got = reversing(torch.stack([forward, stopped, jitter, back, turned, from_start])[None], 0.25)
    assert got.tolist() == [[False, False, False, True, False, True]]
    assert reversing(jitter[None], 0.05).tolist() == [True]


def test_preference_puts_every_forward_candidate_first_and_a_command_never_matches_a_reversing_one():
    s_phy = torch.tensor([[0.9, 0.05, 0.05]])
    eligible = torch.tensor([[True, True, False]])
    assert preference(s_phy, eligible).argmax(dim=1).item() == 0
    forward = torch.tensor([[False, True, True]])
    order = preference(s_phy, eligible, forward)
    assert order.argsort(dim=1, descending=True).tolist() == [[1, 2, 0]]
    s_co = torch.tensor([[float("-inf"), 0.2, 0.1, float("-inf")]])  # 0 reversing, 3 outside the shortlist
    assert command_eligible(s_co, 3).tolist() == [[False, True, True, False]]


def test_command_max_reverse_takes_the_best_forward_match_and_leaves_the_plain_choice(batch):
    """The plan's candidates here hold one reversing trajectory at the top of s_phy and s_co: off, both the plain
    and the commanded choice are it; with ``command_max_reverse`` the command takes the best forward one and the
    plain choice stays."""
    torch.manual_seed(0)
    cfg = small_config(vocab_path=batch["vocab"], safety_top_k=4, command_top_k=3)
    agent = CoPhyAgent(cfg).eval()
    features = {k: v[:2] for k, v in batch["features"].items()}
    model = agent.model
    real = model.plan

    def plan(encoded, c, keep=None, command=False):
        out = real(encoded, c, keep, command)
        cands = out["candidates"].clone()
        n = cands.shape[1]
        t = torch.arange(1, cfg.num_poses + 1, dtype=cands.dtype)
        cands[..., 0] = t * 2.0  # every candidate straight on at 4 m/s ...
        cands[..., 1:] = 0.0
        cands[:, 0, 4:, 0] = cands[:, 0, 3:4, 0] - (t[4:] - t[3]) * 1.0  # ... but 0 backs up 1 m a step at 2.5 s on
        rank = torch.linspace(1.0, 0.0, n)[None].repeat(cands.shape[0], 1)  # 0 first by s_co and s_phy
        return {**out, "candidates": cands, "s_co": rank, "s_phy": rank.softmax(dim=1)}

    def scores(encoded, plan, index):  # every candidate imagined safe
        zero = torch.zeros(index.shape)
        return zero, zero

    chosen = {}
    model.plan, model.imagined_scores = plan, scores
    try:
        for tolerance in (None, 0.25):
            model.cfg = cfg.replace(command_max_reverse=tolerance)
            with torch.no_grad():
                chosen[tolerance] = (agent(features)["selected_index"], agent(features, command="slow down"))
    finally:
        model.plan, model.cfg = real, cfg
        del model.imagined_scores  # the class's again
    plain, commanded = chosen[None]
    assert (plain == 0).all() and (commanded["selected_index"] == 0).all()
    plain, commanded = chosen[0.25]
    assert (plain == 0).all()  # the plan without a command is not affected
    assert (commanded["selected_index"] == 1).all() and not commanded["command_declined"].any()


def test_command_max_reverse_is_checked():
    with pytest.raises(ValueError, match="command_max_reverse must be >= 0"):
        CoPhyConfig.tiny(command_max_reverse=-0.1)
    assert CoPhyConfig.tiny(command_max_reverse=0.0).command_max_reverse == 0.0
