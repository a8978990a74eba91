"""NAVSIM's own scripts on the OpenScene-format export of the synthetic world (``cophy synth --navsim-out``).

Without NAVSIM: the lane graph, routes and PCD encoding of the export, and the packaged configs as plain YAML.
With NAVSIM (v1.1 or main; skipped with a reason otherwise): NAVSIM's ``SceneLoader`` reads the export and our
builders give the same features / targets as on the in-memory scenes; the Hydra search-path plugin resolves
``agent=cophy``; ``run_training.py`` trains the tiny CoPhy for one epoch on a CPU, and with NAVSIM's default trainer
(DDP over 2 CPU processes, bf16-mixed, dataloader workers) for both stages; NAVSIM's PDM scorer gives a
score for every test token (and the logged human trajectory scores high, which checks the exported map); the
submission script writes a pickle with a trajectory per token.  On NAVSIM main the export's two-stage split
(synthetic_two_stage) is scored by run_pdm_score.py, and its submission pickle is read back by NAVSIM's
run_pdm_score_from_submission.py to the same score.
"""

from __future__ import annotations

import dataclasses
import glob
import json
import os
import pickle
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
import yaml

from cophy_agent import navsim_api as nav
from cophy_agent.config import CoPhyConfig, SyntheticWorldConfig, is_path_field
from cophy_agent.synthetic import openscene_export as ox
from cophy_agent.synthetic.world import SCENARIO_FAMILIES, generate_record

from .conftest import navsim_devkit_root, navsim_environ

ROOT = Path(__file__).resolve().parents[1]
CONFIGS = ROOT / "cophy_agent" / "navsim_configs"
needs_navsim = pytest.mark.skipif(
    not nav.NAVSIM_AVAILABLE,
    reason=f"NAVSIM / nuplan-devkit not importable ({nav.NAVSIM_IMPORT_ERROR}); see docs/navsim.md to install them",
)
COUNTS = {"train": 3, "val": 1, "test": 2}
WORLD = SyntheticWorldConfig(camera_hw=(270, 480), lidar_azimuth_steps=512)


# ----------------------------------------------------------------------------- without NAVSIM
def test_pcd_round_trip():
    pc = np.random.default_rng(0).normal(size=(6, 50)).astype(np.float32)
    data = ox.encode_pcd(pc)
    assert data.startswith(b"# .PCD v0.7") and b"DATA binary\n" in data
    np.testing.assert_array_equal(ox.decode_pcd(data), pc)


@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("family", SCENARIO_FAMILIES)
def test_lane_graph_joins_every_connector_and_routes_are_found(family, seed):
    record = generate_record(WORLD, seed, "train", 0, family=family)
    placed, next_fids = ox.place_records([record])
    lanes = ox.build_lane_graph(placed[0], ox._FidCounter(next_fids[record.map_name]))
    fids = {lane.fid for lane in lanes if not lane.is_connector}
    for lane in lanes:
        if lane.is_connector:
            assert lane.exit_lane in fids and lane.entry_lane in fids
    # consecutive lane pieces are merged: no lane ends where another lane starts
    plain = [lane for lane in lanes if not lane.is_connector]
    for a in plain:
        for b in plain:
            assert a is b or np.linalg.norm(a.centerline[-1] - b.centerline[0]) > 1e-3
    route = ox.route_roadblocks(placed[0], lanes)
    assert route, f"{family}: no roadblock on the expert's route"
    groups = {str(lane.group) for lane in lanes}
    assert set(route) <= groups
    # a chain NAVSIM can follow: each roadblock leads into the next through the lane graph (PDM's route correction
    # stops at the first pair that does not, and the lanes after it count as oncoming traffic)
    group_of = {lane.fid: str(lane.group) for lane in lanes}
    links = {(group_of[c.exit_lane], str(c.group)) for c in lanes if c.is_connector}
    links |= {(str(c.group), group_of[c.entry_lane]) for c in lanes if c.is_connector}
    for a, b in zip(route, route[1:]):
        assert (a, b) in links, f"{family}: roadblock {a} does not lead into {b} (route {route})"


def test_placement_moves_scenes_apart_and_renumbers_ids():
    records = [generate_record(WORLD, 0, "test", i) for i in range(6)]
    records = [dataclasses.replace(r, map_name="us-ma-boston") for r in records]
    placed, _ = ox.place_records(records)
    ids = [e.id for r in placed for e in r.map_elements]
    assert len(ids) == len(set(ids))  # unique within the shared map
    currents = np.array([r.ego_poses[r.current_index, :2] for r in placed])
    assert np.min(np.diff(currents[:, 0])) >= ox.SLOT_SPACING - 1e-6
    for before, after in zip(records, placed):  # a pure translation: local geometry unchanged
        d0 = before.ego_poses[:, :2] - before.ego_poses[before.current_index, :2]
        d1 = after.ego_poses[:, :2] - after.ego_poses[after.current_index, :2]
        np.testing.assert_allclose(d0, d1, atol=1e-6)
        assert set(after.light_states.values()) == set(before.light_states.values())


def test_packaged_agent_configs_compose_to_the_presets(monkeypatch):
    """The agent yamls start from CoPhyConfig's presets (structured configs registered by the Hydra plugin):
    composed as NAVSIM's scripts compose them, each gives its preset; a misspelt or mistyped field fails."""
    from hydra import compose, initialize_config_dir
    from hydra.errors import ConfigCompositionException
    from hydra.utils import instantiate

    from cophy_agent.demo import DEMO_RL

    for name in (
        "COPHY_VOCAB_PATH",
        "COPHY_BACKBONE_WEIGHTS_DIR",
        "COPHY_TEXT_ENCODER_PATH",
        "COPHY_RL_INIT_CHECKPOINT",
    ):
        monkeypatch.delenv(name, raising=False)
    expected = {
        "cophy": CoPhyConfig.paper(),
        "cophy_tiny": CoPhyConfig.tiny(),
        "cophy_rl": CoPhyConfig.paper(stage="rl"),
        "cophy_tiny_rl": CoPhyConfig.tiny(stage="rl", **DEMO_RL),
    }
    with initialize_config_dir(str(CONFIGS), version_base=None):
        for agent, reference in expected.items():
            cfg = compose(overrides=[f"+agent={agent}"])
            assert cfg.agent._target_ == "cophy_agent.agent.CoPhyAgent"
            assert instantiate(cfg.agent.config) == reference, agent
            assert cfg.agent.trajectory_sampling.num_poses == reference.num_poses
        changed = compose(overrides=["+agent=cophy_tiny", "agent.config.lr=0.1", "agent.config.d_model=32"])
        assert instantiate(changed.agent.config) == CoPhyConfig.tiny(lr=0.1, d_model=32)
        monkeypatch.setenv("COPHY_VOCAB_PATH", "vocab64.npy")
        assert compose(overrides=["+agent=cophy"]).agent.config.vocab_path == "vocab64.npy"
        for bad in ("agent.config.d_modle=64", "agent.config.d_model=abc"):
            with pytest.raises(ConfigCompositionException):
                compose(overrides=["+agent=cophy", bad])
    # the packaged yaml holds the paths (each from the environment) and what the presets do not say
    text = (CONFIGS / "agent" / "cophy.yaml").read_text()
    assert len(text.splitlines()) < 60
    listed = set(yaml.safe_load(text)["config"])
    paths = {f.name for f in dataclasses.fields(CoPhyConfig) if is_path_field(f.name)}
    assert listed == paths
    for name in paths:
        assert f"{name}: ${{oc.env:COPHY_{name.upper()}," in text, name
    for path in CONFIGS.rglob("*.yaml"):
        assert "/work/" not in path.read_text() and "/home/" not in path.read_text(), path


def test_export_names_the_extra_when_geopandas_is_missing(monkeypatch, tmp_path):
    import builtins

    real_import = builtins.__import__

    def fake_import(name, *args, **kwargs):
        if name == "geopandas":
            raise ImportError("No module named 'geopandas'")
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", fake_import)
    with pytest.raises(ImportError, match=r"cophy-agent\[navsim-export\]"):
        ox.export_openscene(str(tmp_path), WORLD, 0, {"test": 1})


# ----------------------------------------------------------------------------- with NAVSIM
def _is_v1() -> bool:
    return not (navsim_devkit_root() / "navsim" / "planning" / "script" / "run_pdm_score_one_stage.py").is_file()


@pytest.fixture(scope="module")
def export(tmp_path_factory):
    """A tiny export (3 train, 1 val, 2 test scenes) with a random vocabulary and prior store."""
    from cophy_agent.cognition.prior_store import write_prior_store
    from cophy_agent.data.features import CoPhyFeatureBuilder

    root = tmp_path_factory.mktemp("navsim_export")
    data = root / "data"
    # the sensors of two LiDAR sweeps (a superset of one): the two-sweep run reads the older one too
    sensor_config = CoPhyFeatureBuilder(CoPhyConfig(lidar_history_frames=2)).sensor_config()
    summary = ox.export_openscene(str(data), WORLD, 0, COUNTS, sensor_config, progress=False)
    tokens = [t for split in ("train", "val") for t in summary["tokens"][split]]
    rng = np.random.default_rng(0)
    cfg = CoPhyConfig.tiny()
    embeddings = rng.normal(size=(len(tokens), cfg.cognitive_dim)).astype(np.float32)
    write_prior_store(str(root / "priors"), tokens, ["synthetic"] * len(tokens), embeddings, "random-test")
    np.save(root / "vocab.npy", rng.normal(size=(cfg.num_prototypes, cfg.num_poses, 3)).astype(np.float32))
    env = navsim_environ(
        data,
        root / "exp",
        navsim_devkit_root(),
        COPHY_VOCAB_PATH=str(root / "vocab.npy"),
        COPHY_PRIOR_STORE=str(root / "priors"),
        COPHY_CPU="1",
        PYTHON=sys.executable,
        AGENT="cophy_tiny",
    )
    env.pop("COPHY_FORCE_STANDINS", None)
    return {"root": root, "data": data, "summary": summary, "env": env}


def _scene_loader(data: Path, split: str, sensor_config, frame_interval):
    import inspect

    from navsim.common.dataclasses import SceneFilter
    from navsim.common.dataloader import SceneLoader

    kwargs = dict(
        data_path=data / "navsim_logs" / split,
        scene_filter=SceneFilter(frame_interval=frame_interval),
        sensor_config=sensor_config,
    )
    blobs = data / "sensor_blobs" / split
    if "original_sensor_path" in inspect.signature(SceneLoader.__init__).parameters:  # main
        kwargs["original_sensor_path"] = blobs
    else:  # v1.1
        kwargs["sensor_blobs_path"] = blobs
    return SceneLoader(**kwargs)


@needs_navsim
def test_navsim_scene_loader_reads_the_export_and_builders_agree(export, monkeypatch):
    from navsim.common import dataclasses as navsim_dataclasses

    from cophy_agent.data.features import CoPhyFeatureBuilder
    from cophy_agent.data.targets import CoPhyTargetBuilder
    from cophy_agent.synthetic.world import record_to_scene

    # NAVSIM reads NUPLAN_MAPS_ROOT when navsim.common.dataclasses is imported
    monkeypatch.setattr(navsim_dataclasses, "NUPLAN_MAPS_ROOT", str(export["data"] / "maps"))
    cfg = CoPhyConfig()
    fb, tb = CoPhyFeatureBuilder(cfg), CoPhyTargetBuilder(cfg)
    records = {r.token: r for r in ox.exported_records(WORLD, 0, COUNTS)}
    summary = export["summary"]
    checked = 0
    for split, frame_interval, names in (
        (ox.TRAINVAL_SPLIT, None, ("train", "val")),
        (ox.TEST_SPLIT, 1, ("test",)),
    ):
        loader = _scene_loader(export["data"], split, fb.sensor_config(), frame_interval)
        assert sorted(loader.tokens) == sorted(t for n in names for t in summary["tokens"][n])
        for token in loader.tokens:
            if token not in records:  # the second scene of a test log (0.5 s later) has no in-memory twin
                continue
            theirs = loader.get_scene_from_token(token)
            assert type(theirs) is nav.Scene and theirs.map_api.map_name == records[token].map_name
            ours = record_to_scene(records[token], WORLD, fb.sensor_config())
            f_nav, f_mem = fb.compute_features(theirs.get_agent_input()), fb.compute_features(ours.get_agent_input())
            t_nav, t_mem = tb.compute_targets(theirs), tb.compute_targets(ours)
            # LiDAR (PCD float32) and ego status are lossless
            assert torch.equal(f_nav["lidar_feature"], f_mem["lidar_feature"])
            assert torch.equal(f_nav["status_feature"].float(), f_mem["status_feature"].float())
            # JPEG (quality 95) perturbs pixels: small on average, bounded per pixel
            diff = (f_nav["camera_feature"] - f_mem["camera_feature"]).abs()
            assert float(diff.mean()) < 0.01 and float(diff.max()) < 0.6, (float(diff.mean()), float(diff.max()))
            # quaternion round trip of the ego heading: ~1e-15
            torch.testing.assert_close(t_nav["trajectory"], t_mem["trajectory"], atol=1e-5, rtol=0)
            for key, value in t_mem.items():
                if key == "trajectory" or not torch.is_tensor(value):
                    continue
                if "semantic_map" in key:  # nuPlan's map (GPKG, merged lanes) rasterises like SyntheticMap
                    agree = float((t_nav[key] == value).float().mean())
                    assert agree > 0.999, f"{key}: {agree:.5f} of pixels agree"
                else:
                    torch.testing.assert_close(t_nav[key].float(), value.float(), atol=1e-5, rtol=0), key
            checked += 1
    assert checked == sum(COUNTS.values())


@needs_navsim
def test_hydra_plugin_finds_our_configs(export, monkeypatch):
    from hydra import compose, initialize_config_module
    from hydra.errors import MissingConfigException
    from hydra.utils import instantiate

    from cophy_agent.agent import CoPhyAgent

    for key, value in export["env"].items():
        monkeypatch.setenv(key, value)
    with initialize_config_module("navsim.planning.script.config.training", version_base=None):
        paper = compose("default_training", ["agent=cophy", "train_test_split=synthetic_trainval", "experiment_name=x"])
        tiny = compose("default_training", ["agent=cophy_tiny", "train_test_split=synthetic_test", "experiment_name=x"])
        two = compose("default_training", ["train_test_split=synthetic_two_stage", "experiment_name=y"])
    # the two-stage split: the packaged config with the export's tokens, found under OPENSCENE_DATA_ROOT
    info = export["summary"]["two_stage"]
    assert two.train_test_split.data_split == ox.TEST_SPLIT and two.train_test_split.scene_filter.num_future_frames == 8
    assert list(two.train_test_split.scene_filter.tokens) == info["first_stage_tokens"]
    assert list(two.train_test_split.scene_filter.reactive_synthetic_initial_tokens) == info["synthetic_tokens"]
    mapping = two.train_test_split.reactive_all_mapping
    assert len(mapping) == COUNTS["test"] and [t for m in mapping for t in (m[1], m[0])] == info["first_stage_tokens"]
    assert paper.agent.config.d_model == CoPhyConfig().d_model and tiny.agent.config.d_model == 64
    assert tiny.train_test_split.data_split == ox.TEST_SPLIT and tiny.train_test_split.scene_filter.frame_interval == 1
    agent = instantiate(tiny.agent)
    assert isinstance(agent, CoPhyAgent)
    assert agent.config == CoPhyConfig.tiny(vocab_path=export["env"]["COPHY_VOCAB_PATH"])
    assert agent._trajectory_sampling.num_poses == 8 and agent._prior_store == export["env"]["COPHY_PRIOR_STORE"]
    # not an export (no tokens file under OPENSCENE_DATA_ROOT): Hydra names the missing tokens config
    monkeypatch.setenv("OPENSCENE_DATA_ROOT", str(export["root"] / "exp"))
    with initialize_config_module("navsim.planning.script.config.training", version_base=None):
        with pytest.raises(MissingConfigException, match="synthetic_two_stage_tokens/export"):
            compose("default_training", ["train_test_split=synthetic_two_stage", "experiment_name=z"])


def _run(args, env, timeout=600):
    res = subprocess.run(args, env=env, cwd=ROOT, capture_output=True, text=True, timeout=timeout)
    assert res.returncode == 0, f"{' '.join(args)} failed:\n{res.stdout[-3000:]}\n{res.stderr[-6000:]}"
    return res


@pytest.fixture(scope="module")
def checkpoint(export):
    """scripts/train_il.sh: NAVSIM's run_training.py, agent=cophy_tiny, one epoch of 2 batches on the CPU."""
    _run(
        ["bash", "scripts/train_il.sh", "trainer.params.max_epochs=1", "dataloader.params.batch_size=2"],
        dict(export["env"], SPLIT="synthetic_trainval", EXPERIMENT="il"),
    )
    found = glob.glob(str(export["root"] / "exp" / "il" / "**" / "*.ckpt"), recursive=True)
    assert len(found) == 1, found
    return found[0]


@needs_navsim
def test_cophy_vocab_reads_navsim_logs_through_navsims_scene_loader(export, tmp_path):
    """``cophy vocab --navsim-split``: the vocabulary before any caching, from the logged human's trajectories of the
    scenes run_training.py trains on (train_logs), and a clear error when N exceeds the distinct trajectories."""
    from cophy_agent.data.vocabulary import load_vocabulary

    overrides = subprocess.run(
        [sys.executable, "-m", "cophy_agent.synthetic.openscene_export", "overrides", str(export["data"])],
        env=export["env"],
        capture_output=True,
        text=True,
        check=True,
    ).stdout.split()
    out = tmp_path / "vocab.npy"
    args = [sys.executable, "-m", "cophy_agent.cli", "vocab", "--navsim-split", "synthetic_trainval", "--num", "3"]
    res = _run(args + [f"--navsim-override={o}" for o in overrides] + ["--out", str(out)], export["env"])
    info = json.loads(res.stdout[res.stdout.index("{") :])
    assert info["trajectories"] == COUNTS["train"] and info["shape"] == [3, 8, 3]
    vocab = load_vocabulary(str(out))
    assert vocab.shape == (3, 8, 3) and np.all(np.isfinite(vocab))
    provenance = json.loads(out.with_suffix(".json").read_text())
    assert provenance["source"] == "navsim" and provenance["train_test_split"] == "synthetic_trainval"
    too_many = subprocess.run(
        args[:-1] + [str(COUNTS["train"] + 1)] + [f"--navsim-override={o}" for o in overrides] + ["--out", str(out)],
        env=export["env"],
        cwd=ROOT,
        capture_output=True,
        text=True,
    )
    assert too_many.returncode != 0 and "distinct trajectories" in too_many.stderr


@needs_navsim
def test_cophy_priors_on_navsim_scenes_in_two_shards_with_the_template_teacher(export, tmp_path):
    """``cophy priors --navsim-split``: NAVSIM's scenes through its SceneLoader, sharded and resumable, the template
    teacher (named as not a VLM), a prior store over every token; the synthetic teacher is refused there."""
    from cophy_agent.cognition.prior_store import PriorStore

    env = dict(export["env"], NAVSIM_EXP_ROOT=str(tmp_path))
    base = [sys.executable, "-m", "cophy_agent.cli", "priors", "--navsim-split", "synthetic_trainval", "--quiet"]
    first = json.loads(_run(base + ["--teacher", "template", "--shard", "0/2"], env).stdout)
    tokens = export["summary"]["tokens"]["train"] + export["summary"]["tokens"]["val"]
    assert first["tokens"] == len(tokens) and "store" not in first and first["missing_in_all_shards"] > 0
    again = json.loads(_run(base + ["--teacher", "template", "--shard", "0/2"], env).stdout)
    assert again["written"] == 0 and again["skipped"] == first["written"]  # resumed: nothing twice
    second = json.loads(_run(base + ["--teacher", "template", "--shard", "1/2"], env).stdout)
    assert second["missing_in_all_shards"] == 0 and first["written"] + second["written"] == len(tokens)
    assert second["teacher"] == "template:driving-command+ego-status (not a VLM)"
    assert second["store"] == str(tmp_path / "cophy_synthetic_trainval" / "priors" / "template_minilm")
    store = PriorStore(second["store"])
    assert sorted(store.tokens) == sorted(tokens)
    assert store.text(tokens[0]).startswith("The ego vehicle drives at ")
    refused = subprocess.run(base, env=env, cwd=ROOT, capture_output=True, text=True)
    assert refused.returncode != 0 and "--teacher template" in refused.stderr


@needs_navsim
def test_run_training_writes_a_checkpoint_of_our_agent(checkpoint):
    state = torch.load(checkpoint, map_location="cpu", weights_only=False)["state_dict"]
    assert state and all(k.startswith("agent.") for k in state)
    # the tiny preset's vocabulary (N=64 prototypes) travels in the checkpoint
    assert [tuple(v.shape) for k, v in state.items() if k.endswith("prototypes")] == [(64, 8, 3)]


@needs_navsim
def test_run_training_with_one_lidar_sweep_beside_the_tiny_presets_two(export, checkpoint):
    """The tiny preset reads two sweeps from NAVSIM's AgentInput (agent_forecast, the ``checkpoint`` run); one sweep
    (the paper preset's: no forecast, no co-moving command check) through run_training.py is cached beside them
    under another name (NAVSIM keys its cache by it)."""
    state = torch.load(checkpoint, map_location="cpu", weights_only=False)["state_dict"]
    assert any(k.startswith("agent.model.agent_detector.") for k in state)
    _run(
        [
            "bash",
            "scripts/train_il.sh",
            "trainer.params.max_epochs=1",
            "dataloader.params.batch_size=2",
            "trainer.params.limit_train_batches=2",
            "trainer.params.limit_val_batches=1",
            "agent.config.lidar_history_frames=1",
            "agent.config.agent_forecast=false",
            "agent.config.command_co_moving=false",
        ],
        dict(export["env"], SPLIT="synthetic_trainval", EXPERIMENT="il_one_sweep"),
    )
    found = glob.glob(str(export["root"] / "exp" / "il_one_sweep" / "**" / "*.ckpt"), recursive=True)
    assert len(found) == 1, found
    state = torch.load(found[0], map_location="cpu", weights_only=False)["state_dict"]
    stem = [v for k, v in state.items() if k.endswith("decoder.skip_stem.0.weight")]
    assert [tuple(v.shape[:2]) for v in stem] == [(CoPhyConfig.tiny().decoder_skip_channels, 1)]  # one sweep
    assert not any(k.startswith("agent.model.agent_detector.") for k in state)
    cache = export["root"] / "exp" / "training_cache_synthetic_trainval"
    assert glob.glob(str(cache / "**" / "cophy_feature.gz"), recursive=True)
    assert glob.glob(str(cache / "**" / "cophy_feature_L2.gz"), recursive=True)


def _default_trainer_on_cpu(export, agent: str, experiment: str, *extra: str):
    """NAVSIM's run_training.py with its default trainer (strategy ddp, mixed precision, dataloader workers),
    on a CPU: 2 DDP processes (gloo), bf16-mixed, 2 workers each, from the feature cache of ``checkpoint``."""
    res = _run(
        [
            sys.executable,
            str(navsim_devkit_root() / "navsim" / "planning" / "script" / "run_training.py"),
            f"agent={agent}",
            "train_test_split=synthetic_trainval",
            f"experiment_name={experiment}",
            f"cache_path={export['root'] / 'exp' / 'training_cache_synthetic_trainval'}",
            "use_cache_without_dataset=true",  # cached once: DDP processes must not write the cache
            "force_cache_computation=false",
            *ox.log_overrides(str(export["data"])).split(),
            "trainer.params.accelerator=cpu",
            "+trainer.params.devices=2",
            "trainer.params.strategy=ddp",
            "trainer.params.precision=bf16-mixed",
            "dataloader.params.num_workers=2",
            "dataloader.params.batch_size=1",
            "trainer.params.max_epochs=1",
            *extra,
        ],
        export["env"],
    )
    assert "MEMBER: 2/2" in res.stdout + res.stderr  # two processes, not a fallback to one
    found = glob.glob(str(export["root"] / "exp" / experiment / "**" / "*.ckpt"), recursive=True)
    # 3 training scenes over 2 processes (padded to 2 each) at batch 1: 2 optimiser steps, which DDP needs to
    # notice a trainable parameter without gradient (it fails at the start of the second step)
    assert [os.path.basename(f) for f in found] == ["epoch=0-step=2.ckpt"], found
    return found[0]


@needs_navsim
def test_navsims_default_trainer_ddp_bf16_workers_il_rl_and_score(export, checkpoint):
    """The IL and RL stages under DDP + bf16-mixed + workers; the RL checkpoint loads and scores."""
    il = _default_trainer_on_cpu(export, "cophy_tiny", "il_ddp")
    rl = _default_trainer_on_cpu(export, "cophy_tiny_rl", "rl_ddp", f"agent.config.rl_init_checkpoint='{il}'")
    before = torch.load(il, map_location="cpu", weights_only=False)["state_dict"]
    after = torch.load(rl, map_location="cpu", weights_only=False)["state_dict"]
    assert set(before) == set(after) and all(torch.isfinite(v).all() for v in after.values() if v.is_floating_point())
    changed = {k for k in before if not torch.equal(before[k], after[k])}
    assert changed and all(k.startswith("agent.model.refiner.") for k in changed), sorted(changed)[:5]
    script = "scripts/eval_pdms_v1.sh" if _is_v1() else "scripts/eval_epdms_v2.sh"
    _run(["bash", script], dict(export["env"], SPLIT="synthetic_test", CHECKPOINT=rl, EXPERIMENT="rl_ddp_score"))
    rows = _scores(export, "rl_ddp_score")
    for token in export["summary"]["tokens"]["test"]:
        assert bool(rows[token]["valid"]) and 0.0 <= float(rows[token]["score"]) <= 1.0


def _scores(export, experiment: str) -> dict:
    import pandas as pd

    found = glob.glob(str(export["root"] / "exp" / experiment / "*" / "*.csv"))
    assert len(found) == 1, found
    frame = pd.read_csv(found[0])
    return {row["token"]: row for _, row in frame.iterrows()}


@needs_navsim
def test_pdm_score_of_our_agent_and_of_the_logged_human(export, checkpoint):
    test_tokens = export["summary"]["tokens"]["test"]
    assert len(test_tokens) == 2 * COUNTS["test"]  # two adjacent scenes per test log
    script = "scripts/eval_pdms_v1.sh" if _is_v1() else "scripts/eval_epdms_v2.sh"
    env = dict(export["env"], SPLIT="synthetic_test", CHECKPOINT=checkpoint, EXPERIMENT="cophy_score")
    _run(["bash", script], env)
    rows = _scores(export, "cophy_score")
    assert set(test_tokens) <= set(rows)
    for token in test_tokens:
        assert bool(rows[token]["valid"]) and 0.0 <= float(rows[token]["score"]) <= 1.0
    # NAVSIM's scorer on the logged human trajectory: checks the exported map, lane graph and routes
    scorer = "run_pdm_score.py" if _is_v1() else "run_pdm_score_one_stage.py"
    cache = "metric_cache_v1_synthetic_test" if _is_v1() else "metric_cache_v2_synthetic_test"
    _run(
        [
            sys.executable,
            str(navsim_devkit_root() / "navsim" / "planning" / "script" / scorer),
            "agent=human_agent",
            "train_test_split=synthetic_test",
            f"metric_cache_path={export['root'] / 'exp' / cache}",
            "experiment_name=human_score",
            "worker=sequential",
        ],
        export["env"],
    )
    human = _scores(export, "human_score")
    mean = np.mean([float(human[t]["score"]) for t in test_tokens])
    assert mean > 0.85, f"the logged human scores only {mean:.3f} on the exported split"
    for token in test_tokens:
        assert float(human[token]["drivable_area_compliance"]) == 1.0
        assert float(human[token]["no_at_fault_collisions"]) == 1.0


@needs_navsim
def test_eval_wrapper_filters_caching_too_reuses_the_finished_cache_and_prints_the_csv(export, checkpoint):
    """A scene filter given to the wrapper reaches metric caching (NAVSIM caches the two tokens only), a rerun reuses
    that finished cache (one metadata CSV, no re-caching), and the wrapper prints the CSV the scorer wrote."""
    picked = export["summary"]["tokens"]["test"][:2]
    script = "scripts/eval_pdms_v1.sh" if _is_v1() else "scripts/eval_epdms_v2.sh"
    average = "average" if _is_v1() else "average_all_frames"
    env = dict(export["env"], SPLIT="synthetic_test", CHECKPOINT=checkpoint)
    filter_arg = f"train_test_split.scene_filter.tokens=[{','.join(picked)}]"
    first = _run(["bash", script, filter_arg], dict(env, EXPERIMENT="filtered_1"))
    caches = glob.glob(str(export["root"] / "exp" / "metric_cache_v*_synthetic_test_*"))
    assert len(caches) == 1, caches  # its own cache, named by the filter's checksum
    metadata = glob.glob(str(Path(caches[0]) / "metadata" / "*.csv"))
    assert len(metadata) == 1, metadata
    cached = sorted(p.parent.name for p in Path(caches[0]).rglob("metric_cache.pkl"))
    assert cached == sorted(picked), cached
    rows = _scores(export, "filtered_1")
    assert set(rows) == set(picked) | {average}
    printed = [line for line in first.stdout.splitlines() if line.startswith("score CSV: ")]
    assert printed and Path(printed[-1].split()[2]).is_file() and average in printed[-1]
    second = _run(["bash", script, filter_arg], dict(env, EXPERIMENT="filtered_2"))
    assert "reusing the finished metric cache" in second.stderr
    assert glob.glob(str(Path(caches[0]) / "metadata" / "*.csv")) == metadata
    assert set(_scores(export, "filtered_2")) == set(picked) | {average}
    # a filter that matches nothing: a clear error, not NAVSIM's "No objects to concatenate"
    res = subprocess.run(
        ["bash", script, "train_test_split.scene_filter.tokens=[no_such_token]"],
        env=dict(env, EXPERIMENT="filtered_none"),
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert res.returncode == 3 and "metric caching wrote no scene" in res.stderr, res.stderr[-2000:]


@needs_navsim
def test_submission_pickle_has_a_trajectory_per_token(export, checkpoint):
    env = dict(export["env"], SPLIT="synthetic_test", CHECKPOINT=checkpoint, EXPERIMENT="submission")
    _run(["bash", "scripts/submission.sh"], env)
    found = glob.glob(str(export["root"] / "exp" / "submission" / "*" / "submission.pkl"))
    assert len(found) == 1, found
    submission = pickle.load(open(found[0], "rb"))
    key = "predictions" if _is_v1() else "first_stage_predictions"
    predictions = submission[key][0]
    assert set(predictions) == set(export["summary"]["tokens"]["test"])
    for trajectory in predictions.values():
        assert trajectory.poses.shape == (8, 3) and np.all(np.isfinite(trajectory.poses))
    assert submission["team_name"] == "cophy"


def _two_stage_rows(export, experiment: str) -> dict:
    rows = _scores(export, experiment)
    info = export["summary"]["two_stage"]
    tokens = set(info["first_stage_tokens"]) | set(info["synthetic_tokens"])
    assert tokens <= set(rows), sorted(tokens - set(rows))
    for token in tokens:
        assert bool(rows[token]["valid"]), token
    combined = rows["extended_pdm_score_combined"]
    assert bool(combined["valid"])  # NAVSIM's pseudo closed-loop aggregation (weights, two-frame comfort) ran
    return rows


@needs_navsim
def test_two_stage_split_run_pdm_score_and_the_submission_pickle(export, checkpoint):
    """NAVSIM main's two-stage split of the export (train_test_split=synthetic_two_stage): metric caching of both
    stages, run_pdm_score.py for CoPhy (eval_epdms_v2.sh picks it) and the logged human, the submission pickle, and
    NAVSIM's own scorer of submissions (run_pdm_score_from_submission.py) reading that pickle to the same score."""
    if _is_v1():
        pytest.skip("NAVSIM v1.1 has no two-stage split (its run_pdm_score.py is v1's PDMS)")
    info = export["summary"]["two_stage"]
    assert info["split"] == "synthetic_two_stage" and len(info["synthetic_tokens"]) >= 2 * COUNTS["test"]
    env = dict(export["env"], SPLIT="synthetic_two_stage", CHECKPOINT=checkpoint)
    res = _run(["bash", "scripts/eval_epdms_v2.sh"], dict(env, EXPERIMENT="two_stage_cophy"))
    assert "extended_pdm_score_combined" in res.stdout
    cache = export["root"] / "exp" / "metric_cache_v2_synthetic_two_stage"
    cached = {p.parent.name for p in cache.rglob("metric_cache.pkl")}
    assert cached == set(info["first_stage_tokens"]) | set(info["synthetic_tokens"])
    cophy = _two_stage_rows(export, "two_stage_cophy")
    assert 0.0 <= float(cophy["extended_pdm_score_combined"]["score"]) <= 1.0
    # the logged human: the expert in the first stage, the expert's run from each follow-up's state in the second
    script = navsim_devkit_root() / "navsim" / "planning" / "script"
    common = ["train_test_split=synthetic_two_stage", f"metric_cache_path={cache}", "worker=sequential"]
    _run([sys.executable, str(script / "run_pdm_score.py"), "agent=human_agent", "experiment_name=two_stage_human"]
         + common, export["env"])  # fmt: skip
    human = _two_stage_rows(export, "two_stage_human")
    assert float(human["extended_pdm_score_combined"]["score"]) >= 0.95
    for token in info["first_stage_tokens"]:
        assert float(human[token]["no_at_fault_collisions_stage_one"]) == 1.0
        assert float(human[token]["drivable_area_compliance_stage_one"]) == 1.0
    for token in info["synthetic_tokens"]:
        assert float(human[token]["no_at_fault_collisions_stage_two"]) == 1.0
        assert float(human[token]["drivable_area_compliance_stage_two"]) == 1.0
    # the submission pickle, as run_create_submission_pickle.py writes it and run_pdm_score_from_submission.py reads it
    from navsim.common.dataclasses import Trajectory

    _run(["bash", "scripts/submission.sh"], dict(env, EXPERIMENT="two_stage_submission"))
    found = glob.glob(str(export["root"] / "exp" / "two_stage_submission" / "*" / "submission.pkl"))
    assert len(found) == 1, found
    submission = pickle.load(open(found[0], "rb"))
    assert set(submission) == {"team_name", "authors", "email", "institution", "country / region",
                               "first_stage_predictions", "second_stage_predictions"}  # fmt: skip
    first, second = submission["first_stage_predictions"], submission["second_stage_predictions"]
    assert isinstance(first, list) and len(first) == 1 and isinstance(second, list) and len(second) == 1
    assert set(first[0]) == set(info["first_stage_tokens"]) and set(second[0]) == set(info["synthetic_tokens"])
    for trajectory in [*first[0].values(), *second[0].values()]:
        assert isinstance(trajectory, Trajectory) and trajectory.poses.shape == (8, 3)
        assert np.all(np.isfinite(trajectory.poses)) and trajectory.trajectory_sampling.interval_length == 0.5
    _run([sys.executable, str(script / "run_pdm_score_from_submission.py"), f"submission_file_path={found[0]}",
          "experiment_name=two_stage_from_submission"] + common, export["env"])  # fmt: skip
    from_submission = _two_stage_rows(export, "two_stage_from_submission")
    assert float(from_submission["extended_pdm_score_combined"]["score"]) == pytest.approx(
        float(cophy["extended_pdm_score_combined"]["score"]), abs=1e-6
    )


@needs_navsim
def test_cophy_synth_navsim_out_cli(tmp_path):
    out = tmp_path / "cli_export"
    res = subprocess.run(
        [sys.executable, "-m", "cophy_agent.cli", "synth", "--navsim-out", str(out), "--scenes", "2"]
        + ["--split-fractions", "1,0,1", "--camera-hw", "90x160", "--quiet"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        env=dict(os.environ, HF_HUB_OFFLINE="1"),
    )
    assert res.returncode == 0, res.stderr[-3000:]
    splits = json.loads((out / ox.SPLITS_FILE).read_text())
    assert len(splits["train_logs"]) == 1 and len(splits["test_logs"]) == 1
    for location in ox.LOCATION_CRS:
        assert (out / "maps" / location / ox.LOCATION_MAP_VERSION / "map.gpkg").is_file()
    assert json.loads((out / "maps" / f"{ox.MAP_VERSION}.json").read_text()).keys() == set(ox.LOCATION_CRS)
    frames = pickle.load(open(out / "navsim_logs" / ox.TEST_SPLIT / f"{splits['test_logs'][0]}.pkl", "rb"))
    assert len(frames) == WORLD.num_frames + ox.EXTRA_FRAMES
    assert {"token", "ego2global_rotation", "cams", "anns", "lidar_path", "roadblock_ids"} <= set(frames[0])
    assert ox.log_overrides(str(out)).startswith("train_logs=[")


def test_caption_priors_and_vocabulary_cover_the_exported_tokens(tmp_path):
    from cophy_agent.cognition.prior_store import PriorStore

    class CountingEncoder:  # stands in for MiniLM: a text's length, repeated
        encoder_id = "length-test"

        def encode(self, texts):
            return np.array([[float(len(t))] * 4 for t in texts], dtype=np.float32)

    counts = {"train": 4, "val": 1, "test": 1}
    ox.write_caption_priors(str(tmp_path / "priors"), WORLD, 0, counts, CountingEncoder())
    store = PriorStore(str(tmp_path / "priors"), expected_encoder="length-test")
    records = ox.exported_records(WORLD, 0, counts)
    expected = [t for r in records for t in (ox.scene_tokens(r) if r.split == "test" else [r.token])]
    assert store.tokens == expected and len(expected) == 4 + 1 + 2
    assert store.text(records[0].token) == records[0].description
    assert float(store.embedding(records[0].token)[0]) == len(records[0].description)
    vocab = ox.expert_vocabulary(WORLD, 0, counts, 3)
    assert vocab.shape == (3, 8, 3) and np.all(np.isfinite(vocab))


def test_export_refuses_a_folder_with_other_logs(tmp_path):
    folder = tmp_path / "navsim_logs" / ox.TEST_SPLIT
    folder.mkdir(parents=True)
    (folder / "some-other-log.pkl").write_bytes(pickle.dumps([]))
    pytest.importorskip("geopandas", reason="the export needs geopandas (the navsim-export extra)")
    with pytest.raises(ValueError, match="some-other-log.pkl"):
        ox.export_openscene(str(tmp_path), WORLD, 0, {"test": 1}, progress=False)
