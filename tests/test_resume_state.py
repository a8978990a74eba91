"""``training.resume_state``: a checkpoint's random streams and the agent's own, put back where they were."""

from __future__ import annotations

import random

import numpy as np
import pytest
import torch

from cophy_agent.training import resume_state

from .conftest import small_config


def _agent(cfg):
    from cophy_agent.agent import CoPhyAgent

    return CoPhyAgent(cfg)


def _draws(agent):
    """The next draws of every stream a training step reads: Python, NumPy, torch and the probe's generator."""
    probe = agent.model.collision_probe.draw(torch.Size([2, 6]), 3)
    return random.random(), float(np.random.rand()), torch.rand(3), probe


def test_capture_and_restore_give_the_same_draws_in_a_fresh_agent(batch):
    cfg = small_config(vocab_path=batch["vocab"], wm_candidates=5, collision_probe=True)
    first = _agent(cfg)
    _draws(first)  # the streams somewhere past their seeds
    state = resume_state.capture(first)
    expected = _draws(first)
    second = _agent(cfg)  # another process's start: every stream elsewhere
    assert not torch.equal(_draws(second)[3], expected[3])
    resume_state.restore(second, state)
    got = _draws(second)
    assert got[:2] == expected[:2]
    assert torch.equal(got[2], expected[2]) and torch.equal(got[3], expected[3])


def test_the_grpo_buffer_is_restored_and_a_probe_state_needs_a_probe(batch):
    from cophy_agent.rl.grpo import GRPOTrainer

    cfg = small_config(vocab_path=batch["vocab"], wm_candidates=5, collision_probe=True)
    agent = _agent(cfg)
    agent._grpo = GRPOTrainer(cfg)
    agent._grpo.buffer.append({"index": torch.tensor([3, 1]), "samples": torch.randn(2, 4, 8, 3)})
    state = resume_state.capture(agent)
    fresh = _agent(cfg)
    resume_state.restore(fresh, state)
    (group,) = fresh._grpo.buffer
    assert torch.equal(group["samples"], agent._grpo.buffer[0]["samples"])
    with pytest.raises(ValueError, match="collision_probe"):
        resume_state.restore(_agent(cfg.replace(collision_probe=False)), state)


def test_cuda_streams_of_another_machine_are_not_restored_silently(batch):
    cfg = small_config(vocab_path=batch["vocab"], wm_candidates=5)
    agent = _agent(cfg)
    state = resume_state.capture(agent)
    state["cuda"] = [torch.zeros(16, dtype=torch.uint8)] * (torch.cuda.device_count() + 1)  # one device more
    with pytest.warns(UserWarning, match="CUDA device"):
        resume_state.restore(agent, state)
