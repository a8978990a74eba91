"""Integration with a real NAVSIM install (v1.1 or main): skipped with a reason when NAVSIM is absent.

Checked here: the synthetic world produces NAVSIM's own ``Scene``/``AgentInput``; our builders give the same
outputs on NAVSIM's classes as on the stand-ins; our features equal TransFuser's and our BEV map agrees with
TransFuser's target; NAVSIM's ``Dataset`` and ``CacheOnlyDataset`` run our builders and read our cache.
"""

from __future__ import annotations

import hashlib
import inspect
import json
import os
import subprocess
import sys

import numpy as np
import pytest
import torch

from cophy_agent import navsim_api as nav
from cophy_agent.config import CoPhyConfig, SyntheticWorldConfig
from cophy_agent.data.cache import cache_scenes
from cophy_agent.data.dataset import CachedFeatureTargetDataset
from cophy_agent.data.features import CoPhyFeatureBuilder
from cophy_agent.data.targets import CoPhyTargetBuilder
from cophy_agent.synthetic.world import SyntheticSceneLoader, generate_record, record_to_scene

pytestmark = pytest.mark.skipif(
    not nav.NAVSIM_AVAILABLE,
    reason=f"NAVSIM / nuplan-devkit not importable ({nav.NAVSIM_IMPORT_ERROR}); see docs/navsim.md to install them",
)

FAMILIES = ("turn", "pedestrian_crossing", "static_obstacle")


def _digest(world_cfg: SyntheticWorldConfig, families=FAMILIES) -> dict:
    cfg = CoPhyConfig()
    fb, tb = CoPhyFeatureBuilder(cfg), CoPhyTargetBuilder(cfg)
    out = {}
    for fam in families:
        scene = record_to_scene(generate_record(world_cfg, 0, "test", 1, family=fam), world_cfg, fb.sensor_config())
        data = {**fb.compute_features(scene.get_agent_input()), **tb.compute_targets(scene)}
        # NAVSIM's SE(2) conversion differs from ours in the last float bits: compare the trajectory by value
        out[fam + "/trajectory"] = data.pop("trajectory").tolist()
        h = hashlib.sha256()
        for key in sorted(data):
            value = data[key]
            h.update(key.encode())
            h.update(value.numpy().tobytes() if isinstance(value, torch.Tensor) else str(value).encode())
        out[fam] = h.hexdigest()
    return out


def test_world_builds_navsims_own_classes(world_cfg):
    from navsim.common.dataclasses import AgentInput, Scene, Trajectory

    scene = record_to_scene(generate_record(world_cfg, 0, "test", 0), world_cfg)
    assert type(scene) is Scene and type(scene.get_agent_input()) is AgentInput
    assert type(scene.get_future_trajectory(8)) is Trajectory


def test_builders_agree_between_navsim_and_standins(world_cfg):
    ours = _digest(world_cfg)
    code = (
        "import json; from cophy_agent.config import SyntheticWorldConfig; "
        "from tests.test_navsim_integration import _digest; "
        f"print(json.dumps(_digest(SyntheticWorldConfig(camera_hw={world_cfg.camera_hw!r}, "
        f"lidar_azimuth_steps={world_cfg.lidar_azimuth_steps}))))"
    )
    env = dict(os.environ, COPHY_FORCE_STANDINS="1")
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    res = subprocess.run([sys.executable, "-c", code], env=env, cwd=root, capture_output=True, text=True, check=True)
    theirs = json.loads(res.stdout.strip().splitlines()[-1])
    assert set(theirs) == set(ours)
    for key in ours:
        if key.endswith("/trajectory"):
            np.testing.assert_allclose(theirs[key], ours[key], atol=1e-5)
        else:
            assert theirs[key] == ours[key], key  # bit-identical features and maps


def _transfuser():
    from navsim.agents.transfuser.transfuser_config import TransfuserConfig
    from navsim.agents.transfuser.transfuser_features import TransfuserFeatureBuilder, TransfuserTargetBuilder

    config = TransfuserConfig()
    if "trajectory_sampling" in inspect.signature(TransfuserTargetBuilder.__init__).parameters:  # main
        targets = TransfuserTargetBuilder(nav.TrajectorySampling(time_horizon=4, interval_length=0.5), config)
    else:  # v1.1
        targets = TransfuserTargetBuilder(config)
    return TransfuserFeatureBuilder(config), targets


def test_features_equal_transfusers_at_openscene_size():
    world = SyntheticWorldConfig(camera_hw=(1080, 1920), lidar_azimuth_steps=512)
    cfg = CoPhyConfig()
    tf_features, _ = _transfuser()
    for fam in ("turn", "car_follow_braking"):
        scene = record_to_scene(
            generate_record(world, 0, "test", 2, family=fam), world, nav.SensorConfig.build_all_sensors(include=[3])
        )
        agent_input = scene.get_agent_input()
        ours = CoPhyFeatureBuilder(cfg).compute_features(agent_input)
        theirs = tf_features.compute_features(agent_input)
        for key in ("camera_feature", "lidar_feature", "status_feature"):
            assert ours[key].shape == theirs[key].shape, key
            torch.testing.assert_close(ours[key], theirs[key].to(ours[key].dtype), atol=1e-6, rtol=0), key


def test_bev_map_agrees_with_transfusers_target(world_cfg):
    cfg = CoPhyConfig()
    _, tf_targets = _transfuser()
    for i, fam in enumerate(("turn", "lane_follow_curve", "pedestrian_crossing", "static_obstacle")):
        scene = record_to_scene(generate_record(world_cfg, 3, "test", i, family=fam), world_cfg)
        ours = CoPhyTargetBuilder(cfg).compute_targets(scene)
        theirs = tf_targets.compute_targets(scene)
        torch.testing.assert_close(ours["trajectory"], theirs["trajectory"].float(), atol=1e-5, rtol=0)
        a, b = ours["bev_semantic_map"].numpy().astype(int), theirs["bev_semantic_map"].numpy().astype(int)
        compare = a != cfg.bev_class_ids["ego"]  # TransFuser has no ego class
        agreement = float((a[compare] == b[compare]).mean())
        assert agreement > 0.995, f"{fam}: only {agreement:.4f} of BEV pixels agree with TransFuser"
        vehicles = ours["agent_classes"].numpy() == cfg.bev_class_ids["vehicle"]
        n = int(vehicles.sum())
        assert n == int(theirs["agent_labels"].sum())
        np.testing.assert_allclose(
            ours["agent_states"].numpy()[vehicles], theirs["agent_states"].numpy()[:n], atol=1e-5
        )


def test_navsims_datasets_run_our_builders_and_read_our_cache(tmp_path, world_cfg):
    from navsim.planning.training.dataset import CacheOnlyDataset, Dataset

    cfg = CoPhyConfig()
    fb, tb = [CoPhyFeatureBuilder(cfg)], [CoPhyTargetBuilder(cfg)]
    loader = SyntheticSceneLoader(world_cfg, 0, "val", 3, fb[0].sensor_config())
    ours_dir, theirs_dir = str(tmp_path / "ours"), str(tmp_path / "theirs")
    cache_scenes(loader, fb, tb, ours_dir, progress=False)
    navsim_cache = CacheOnlyDataset(ours_dir, fb, tb)
    assert sorted(navsim_cache.tokens) == sorted(loader.tokens)
    Dataset(loader, fb, tb, cache_path=theirs_dir)  # NAVSIM computes the cache with our builders
    ours = CachedFeatureTargetDataset(theirs_dir, fb, tb)
    token = loader.tokens[0]
    f_navsim, t_navsim = navsim_cache[navsim_cache.tokens.index(token)]
    f_ours, t_ours = ours[ours.tokens.index(token)]
    for key in f_ours:
        assert torch.equal(f_ours[key], f_navsim[key]), key
    for key in ("bev_semantic_map", "future_bev_semantic_maps", "trajectory"):
        assert torch.equal(t_ours[key], t_navsim[key]), key


def test_cophy_agent_is_a_navsim_agent(tmp_path, world_cfg):
    from navsim.agents.abstract_agent import AbstractAgent
    from navsim.common.dataclasses import Trajectory
    from navsim.planning.training.agent_lightning_module import AgentLightningModule

    from cophy_agent.agent import CoPhyAgent

    vocab = tmp_path / "v.npy"
    np.save(vocab, np.random.default_rng(0).normal(size=(64, 8, 3)).astype(np.float32))
    cfg = CoPhyConfig.tiny(vocab_path=str(vocab))
    agent = CoPhyAgent(cfg)
    assert isinstance(agent, AbstractAgent) and agent.requires_scene is False
    scene = record_to_scene(generate_record(world_cfg, 0, "test", 0), world_cfg, agent.get_sensor_config())
    traj = agent.compute_trajectory(scene.get_agent_input())
    assert type(traj) is Trajectory and traj.poses.shape == (8, 3) and traj.trajectory_sampling.num_poses == 8
    module = AgentLightningModule(agent)  # NAVSIM's own wrapper: keys carry "agent."
    assert all(k.startswith("agent.") for k in module.state_dict())
    torch.save({"state_dict": module.state_dict()}, tmp_path / "navsim.ckpt")
    again = CoPhyAgent(cfg.replace(vocab_path=""), checkpoint_path=str(tmp_path / "navsim.ckpt"))
    again.initialize()
    np.testing.assert_allclose(again.compute_trajectory(scene.get_agent_input()).poses, traj.poses, atol=1e-6)
