"""The config switches that no other test reached: each does what its comment in the config says."""

from __future__ import annotations

import pytest
import torch

from cophy_agent.agent import CoPhyAgent
from cophy_agent.model.backbones import make_backbone

from .conftest import small_config


def test_decode_imagined_decides_whether_inference_draws_the_selected_candidates_maps(batch):
    features = {k: v[:2] for k, v in batch["features"].items()}
    for decode in (True, False):
        agent = CoPhyAgent(small_config(vocab_path=batch["vocab"], decode_imagined=decode)).eval()
        with torch.no_grad():
            out = agent(features)
        assert ("imagined_maps" in out) == decode


def test_rl_learn_std_false_keeps_the_policys_std_fixed_in_the_rl_stage(batch, tmp_path):
    il_cfg = small_config(vocab_path=batch["vocab"])
    ckpt = str(tmp_path / "il.ckpt")
    torch.save({"state_dict": {f"agent.{k}": v for k, v in CoPhyAgent(il_cfg).state_dict().items()}}, ckpt)
    for learn in (True, False):
        cfg = il_cfg.replace(stage="rl", rl_init_checkpoint=ckpt, vocab_path="", rl_learn_std=learn)
        policy = CoPhyAgent(cfg).model.refiner.policy
        assert policy.raw_log_std.requires_grad == learn


def test_schedule_total_steps_makes_the_schedule_step_wise(batch):
    per_epoch = CoPhyAgent(small_config(vocab_path=batch["vocab"])).get_optimizers()
    assert per_epoch["lr_scheduler"]["interval"] == "epoch"
    cfg = small_config(vocab_path=batch["vocab"], schedule_total_steps=40, max_epochs=4, warmup_epochs=1.0)
    stepped = CoPhyAgent(cfg).get_optimizers()
    assert stepped["lr_scheduler"]["interval"] == "step"
    scheduler, lr = stepped["lr_scheduler"]["scheduler"], cfg.lr
    factors = []
    for _ in range(40):
        factors.append(scheduler.get_last_lr()[0] / lr)
        stepped["optimizer"].step()
        scheduler.step()
    assert factors[0] < factors[9] <= 1.0  # warm-up over the first 10 steps (one epoch), then cosine down
    assert factors[-1] < 0.1


def test_backbone_pretrained_reads_weights_dir_and_names_a_missing_file(tmp_path):
    with pytest.raises(ValueError, match="tiny_resnet has no pretrained weights"):
        make_backbone("tiny_resnet", 3, pretrained=True)
    with pytest.raises((ValueError, FileNotFoundError), match="resnet18"):
        make_backbone("resnet18", 3, pretrained=True, weights_dir=str(tmp_path))  # an empty folder
