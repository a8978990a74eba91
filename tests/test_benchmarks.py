"""The benchmark scripts time CoPhy stage by stage: their stages must be the model's own forward."""

from __future__ import annotations

import importlib.util
import os

import pytest
import torch

from cophy_agent.config import CoPhyConfig
from cophy_agent.model.cophy import CoPhyModel

SCRIPTS = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "scripts")


def load_script(name: str):
    spec = importlib.util.spec_from_file_location(name, os.path.join(SCRIPTS, f"{name}.py"))
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.mark.parametrize(
    "cfg",
    [
        CoPhyConfig.tiny(num_prototypes=8),  # kinematic prior and offset embedding on
        CoPhyConfig.tiny(num_prototypes=8, refiner_kinematic_prior=False, score_kinematic_offset=False),
        CoPhyConfig.tiny(num_prototypes=16, wm_candidates=8),  # the world model's shortlist
    ],
    ids=["tiny", "tiny-without-kinematic-prior", "tiny-shortlist"],
)
def test_latency_stages_reproduce_plan(cfg):
    bench = load_script("bench_latency")
    model = CoPhyModel(cfg, load_script("bench_common").random_prototypes(cfg)).eval()
    features = load_script("bench_common").random_features(cfg, 2)
    with torch.no_grad():
        st = bench.stages(model, features)
        plan = model.plan(model.encode(features), st["c"])
        times = bench.breakdown(model, features, repeats=1)
    assert (st["offset"] is not None) == cfg.score_kinematic_offset
    torch.testing.assert_close(st["cands"], plan["candidates"])
    torch.testing.assert_close(st["s_phy_logits"], plan["s_phy_logits"])
    torch.testing.assert_close(st["s_co"], plan["s_co"])
    assert set(times) >= {"encoder", "world model", "physical score"}
    assert ("pre-score" in times) == (cfg.shortlist_size > 0)
    assert st["maps"].shape[1] == (cfg.shortlist_size or cfg.num_prototypes)  # only the shortlist is rolled out
    assert all(t > 0 for t in times.values())
    # the tiny preset's decoder skip and safety check are timed, and the current map is the plan's
    assert ("decoder LiDAR skip" in times) == cfg.decoder_lidar_skip
    assert any(k.startswith("safety check") for k in times) == (cfg.safety_top_k > 0)
    torch.testing.assert_close(st["encoded"]["bev_semantic_map"], model.encode(features)["bev_semantic_map"])


def test_profile_labels_every_module_of_the_tiny_forward():
    from torch.profiler import ProfilerActivity, profile

    bench = load_script("bench_profile")
    cfg = CoPhyConfig.tiny(num_prototypes=8)  # the kinematic prior's inputs must reach the physical score
    model = CoPhyModel(cfg, load_script("bench_common").random_prototypes(cfg)).eval()
    features = load_script("bench_common").random_features(cfg, 1)
    with torch.no_grad(), profile(activities=[ProfilerActivity.CPU]) as prof:
        bench.labelled_forward(model, features)
    labels = {event.key for event in prof.key_averages() if event.key.startswith("## ")}
    assert {"## encoder", "## refiner (+TE)", "## world model (+TE)", "## physical score"} <= labels
