"""Cache round trip and resume, vocabulary, the on-disk synthetic dataset and the CLI verbs."""

from __future__ import annotations

import json
import os
import pickle

import numpy as np
import pytest
import torch

from cophy_agent.cli import main as cli_main
from cophy_agent.config import CoPhyConfig
from cophy_agent.data.cache import builder_file, cache_scenes, cached_tokens
from cophy_agent.data.dataset import CachedFeatureTargetDataset, InMemoryDataset, SceneFeatureTargetDataset
from cophy_agent.data.features import CoPhyFeatureBuilder
from cophy_agent.data.targets import CoPhyTargetBuilder
from cophy_agent.data.vocabulary import build_vocabulary, load_vocabulary, save_vocabulary
from cophy_agent.io_utils import load_gzip_pickle, read_json
from cophy_agent.synthetic.storage import SyntheticDataset, write_dataset
from cophy_agent.synthetic.world import SyntheticSceneLoader, record_to_scene

from .conftest import agent_sensors


def _equal(a, b):
    assert set(a) == set(b)
    for k in a:
        if isinstance(a[k], torch.Tensor):
            assert a[k].dtype == b[k].dtype and torch.equal(a[k], b[k]), k
        else:
            assert a[k] == b[k], k


def test_cache_round_trip_is_exact_and_resumes(tmp_path, world_cfg, cfg):
    loader = SyntheticSceneLoader(world_cfg, 0, "train", 4, agent_sensors(cfg))
    fb, tb = [CoPhyFeatureBuilder(cfg)], [CoPhyTargetBuilder(cfg)]
    stats = cache_scenes(loader, fb, tb, str(tmp_path), progress=False)
    assert stats == {"computed": 4, "skipped": 0}
    token = loader.tokens[2]
    log = loader.records[token].log_name
    assert os.path.isfile(os.path.join(tmp_path, log, token, "cophy_feature.gz"))  # NAVSIM's layout
    cached = CachedFeatureTargetDataset(str(tmp_path), fb, tb)
    fresh = SceneFeatureTargetDataset(loader, fb, tb)
    i = cached.tokens.index(token)
    _equal(cached[i][0], fresh[fresh.tokens.index(token)][0])
    _equal(cached[i][1], fresh[fresh.tokens.index(token)][1])
    # a deleted file is recomputed, the rest skipped; no temporary files remain
    os.remove(builder_file(str(tmp_path), log, token, "cophy_target"))
    assert len(cached_tokens(str(tmp_path), fb + tb)) == 3
    assert cache_scenes(loader, fb, tb, str(tmp_path), progress=False) == {"computed": 1, "skipped": 3}
    leftovers = [f for _, _, files in os.walk(tmp_path) for f in files if f.endswith(".tmp")]
    assert leftovers == []
    batch = torch.utils.data.default_collate([cached[0], cached[1]])
    assert batch[0]["camera_feature"].shape == (2, 3, 256, 1024) and len(batch[1]["token"]) == 2


def test_in_memory_dataset_gives_back_identical_samples_in_less_memory(world_cfg, cfg):
    """Float tensors of 8-bit values (the camera: pixels / 255) are held as uint8 and given back bit-identical;
    other floats stay as they are; memory: under 40 % of the float samples."""
    loader = SyntheticSceneLoader(world_cfg, 0, "train", 2, agent_sensors(cfg))
    fresh = SceneFeatureTargetDataset(loader, [CoPhyFeatureBuilder(cfg)], [CoPhyTargetBuilder(cfg)])
    memory = InMemoryDataset(fresh)
    for i in range(len(fresh)):
        _equal(memory[i][0], fresh[i][0])
        _equal(memory[i][1], fresh[i][1])
    floats = sum(
        v.numel() * v.element_size() for i in range(2) for p in fresh[i] for v in p.values() if torch.is_tensor(v)
    )
    assert memory.nbytes() < 0.4 * floats
    odd = {"x": torch.full((64, 64), 0.3)}  # not k / 255: kept as it is
    assert InMemoryDataset([(odd, {})]).samples[0][0]["x"] is odd["x"]


def test_cached_dataset_reports_missing_tokens(tmp_path, world_cfg, cfg):
    fb, tb = [CoPhyFeatureBuilder(cfg)], [CoPhyTargetBuilder(cfg)]
    with pytest.raises(FileNotFoundError, match="cophy cache"):
        CachedFeatureTargetDataset(str(tmp_path / "nope"), fb, tb)
    loader = SyntheticSceneLoader(world_cfg, 0, "val", 1, agent_sensors(cfg))
    cache_scenes(loader, fb, tb, str(tmp_path), progress=False)
    with pytest.raises(KeyError, match="not cached"):
        CachedFeatureTargetDataset(str(tmp_path), fb, tb, tokens=["0123456789abcdef"])


def test_vocabulary_clusters_and_round_trips(tmp_path):
    rng = np.random.default_rng(0)
    base = np.stack([np.linspace(1, 8, 8) * s for s in (1.0, 2.0, 3.0)])  # three speeds
    trajs = np.zeros((90, 8, 3))
    trajs[:, :, 0] = np.repeat(base, 30, axis=0) + rng.normal(0, 0.05, (90, 8))
    vocab = build_vocabulary(trajs, 3, seed=0)
    assert vocab.shape == (3, 8, 3) and vocab.dtype == np.float32
    np.testing.assert_allclose(np.sort(vocab[:, -1, 0]), [8.0, 16.0, 24.0], atol=0.1)
    path, meta = save_vocabulary(str(tmp_path / "v.npy"), vocab, {"source": "test", "seed": 0, "count": 90})
    np.testing.assert_array_equal(load_vocabulary(path, num_prototypes=3, num_poses=8), vocab)
    assert read_json(meta)["num_prototypes"] == 3
    with pytest.raises(ValueError, match="num_prototypes=4"):
        load_vocabulary(path, num_prototypes=4)
    with pytest.raises(ValueError, match="distinct trajectories"):
        build_vocabulary(trajs[:2], 3)
    with pytest.raises(FileNotFoundError, match="cophy vocab"):
        load_vocabulary(str(tmp_path / "missing.npy"))


def test_vocabulary_k_means_runs_on_vocab_threads_whatever_the_process_allows(monkeypatch):
    """The prototypes depend on k-means' thread count (1 and 2 gave other ones on a 400-scene world, and
    torch.set_num_threads caps OpenMP), so build_vocabulary pins it to ``vocab_threads``."""
    from sklearn.cluster import KMeans
    from threadpoolctl import threadpool_info, threadpool_limits

    import cophy_agent.data.vocabulary as vocabulary
    from cophy_agent.config import CoPhyConfig

    seen = []

    class Spy(KMeans):
        def fit(self, x, y=None, sample_weight=None):
            seen.append(sorted({p["num_threads"] for p in threadpool_info()}))
            return super().fit(x, y, sample_weight)

    monkeypatch.setattr(vocabulary, "KMeans", Spy)
    trajs = np.cumsum(np.random.default_rng(0).normal(size=(40, 8, 3)), axis=1)
    with threadpool_limits(limits=1):
        one = build_vocabulary(trajs, 4, seed=0)
    three = build_vocabulary(trajs, 4, seed=0, threads=3)
    assert seen[0] == [CoPhyConfig().vocab_threads] == [2] and seen[1] == [3]
    np.testing.assert_array_equal(one, three)
    with pytest.raises(ValueError, match="vocab_threads must be >= 1"):
        build_vocabulary(trajs, 4, threads=0)


def test_dataset_on_disk_matches_generation_and_resumes(tmp_path, world_cfg, cfg):
    root = str(tmp_path / "data")
    counts = {"train": 3, "test": 2}
    stats = write_dataset(root, world_cfg, 7, counts, agent_sensors(cfg), progress=False)
    assert stats["generated"] == 5 and stats["scenes_per_second"] > 0
    again = write_dataset(root, world_cfg, 7, counts, agent_sensors(cfg), progress=False)
    assert again["generated"] == 0 and again["skipped"] == 5
    data = SyntheticDataset(root)
    assert data.splits == ["train", "test"]
    token = data.tokens("test")[1]
    from_disk = data.scene("test", token, agent_sensors(cfg))
    record = data.records("test")[1]
    rendered = record_to_scene(record, world_cfg, agent_sensors(cfg))
    np.testing.assert_array_equal(from_disk.frames[3].cameras.cam_f0.image, rendered.frames[3].cameras.cam_f0.image)
    np.testing.assert_array_equal(from_disk.frames[3].lidar.lidar_pc, rendered.frames[3].lidar.lidar_pc)
    # a sensor that was not written is rendered on demand
    from cophy_agent import navsim_api as nav

    back = data.scene("test", token, nav.SensorConfig.build_all_sensors(include=[3])).frames[3].cameras.cam_b0
    assert back.image is not None and back.image.shape == (135, 240, 3)
    with pytest.raises(ValueError, match="different seed"):
        write_dataset(root, world_cfg, 8, counts, agent_sensors(cfg), progress=False)


def _files(root: str) -> dict:
    """Relative path -> the bytes of every sensor file, or the record of every scene file (its gzip header holds
    the time of writing, so records are compared, not their files)."""
    out = {}
    for folder, _, names in os.walk(root):
        for name in names:
            path = os.path.join(folder, name)
            rel = os.path.relpath(path, root)
            if name.endswith(".pkl.gz"):
                out[rel] = load_gzip_pickle(path)
            elif name != "manifest.json":
                out[rel] = open(path, "rb").read()
    return out


def test_worker_processes_write_the_same_world_and_resume(tmp_path, world_cfg, cfg):
    counts = {"train": 5, "val": 1, "test": 2}
    one, two = str(tmp_path / "one"), str(tmp_path / "two")
    write_dataset(one, world_cfg, 3, counts, agent_sensors(cfg), progress=False)
    # two processes, over a world whose first scene and one sensor file are already there (an interrupted run)
    write_dataset(two, world_cfg, 3, {"train": 1}, agent_sensors(cfg), progress=False)
    first = SyntheticDataset(two).tokens("train")[0]
    lidar = next(p for p in (tmp_path / "two" / "sensors" / first).rglob("lidar_pc.npy"))
    lidar.unlink()
    stats = write_dataset(two, world_cfg, 3, counts, agent_sensors(cfg), progress=False, workers=2)
    assert stats["generated"] == 7 and stats["skipped"] == 1
    assert SyntheticDataset(one).manifest["tokens"] == SyntheticDataset(two).manifest["tokens"]
    a, b = _files(one), _files(two)
    assert sorted(a) == sorted(b) and len(a) > 8
    for rel in a:
        assert pickle.dumps(a[rel]) == pickle.dumps(b[rel]), rel  # sensor bytes, or every array of a record
    with pytest.raises(ValueError, match="workers must be an integer >= 1"):
        write_dataset(str(tmp_path / "three"), world_cfg, 3, counts, agent_sensors(cfg), progress=False, workers=0)


def test_a_truncated_scene_file_is_named_with_the_fix(tmp_path, world_cfg, cfg):
    root = str(tmp_path / "d")
    write_dataset(root, world_cfg, 0, {"train": 2}, agent_sensors(cfg), progress=False)
    data = SyntheticDataset(root)
    token = data.tokens("train")[0]
    path = next(p for p in (tmp_path / "d").rglob("*.pkl.gz") if token in p.name)
    path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])  # cut in the middle, as a killed copy leaves it
    with pytest.raises(ValueError, match=f"{path.name} is truncated or corrupt.*cophy synth"):
        data.records("train")


def test_incomplete_dataset_is_refused(tmp_path, world_cfg, cfg):
    root = str(tmp_path / "d")
    write_dataset(root, world_cfg, 0, {"train": 1}, agent_sensors(cfg), progress=False)
    manifest = read_json(os.path.join(root, "manifest.json"))
    manifest["complete"] = False
    json.dump(manifest, open(os.path.join(root, "manifest.json"), "w"))
    with pytest.raises(ValueError, match="incomplete"):
        SyntheticDataset(root)
    with pytest.raises(FileNotFoundError, match="cophy synth"):
        SyntheticDataset(str(tmp_path / "none"))


def test_cli_synth_cache_vocab_viz(tmp_path, capsys):
    data, cache, out = str(tmp_path / "data"), str(tmp_path / "cache"), str(tmp_path / "viz")
    assert cli_main(["synth", "--out", data, "--scenes", "24", "--seed", "1", "--camera-hw", "135x240", "--quiet"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["counts"] == {"train": 20, "val": 2, "test": 2}
    assert cli_main(["cache", "--data", data, "--cache", cache, "--split", "test", "--quiet"]) == 0
    assert json.loads(capsys.readouterr().out)["test"]["computed"] == 2
    vocab = str(tmp_path / "vocab.npy")
    assert cli_main(["vocab", "--data", data, "--num", "5", "--out", vocab]) == 0
    assert json.loads(capsys.readouterr().out)["shape"] == [5, 8, 3]
    assert cli_main(["vocab", "--cache", cache, "--num", "2", "--out", str(tmp_path / "v2.npy")]) == 0
    assert json.loads(capsys.readouterr().out)["trajectories"] == 2
    assert cli_main(["viz", "--data", data, "--split", "test", "--index", "0", "--vocab", vocab, "--out", out]) == 0
    written = capsys.readouterr().out.split()
    assert len(written) == 2 and all(os.path.getsize(p) > 10_000 for p in written)
    assert cli_main(["viz", "--data", str(tmp_path / "missing"), "--families", "--out", out]) == 2
    assert "cophy synth" in capsys.readouterr().err
    meta = load_gzip_pickle(
        os.path.join(
            data,
            "scenes",
            "test",
            read_json(os.path.join(data, "manifest.json"))["tokens"]["test"][0] + ".pkl.gz",
        )
    )
    assert meta.split == "test"


def test_the_cache_folder_names_what_changes_the_cached_arrays():
    """Configs whose features or targets differ (the world model's steps, the LiDAR sweeps, the LiDAR window, the
    BEV grid) get their own cache folders; the defaults keep ``<data>/cache``; any other builder field (a camera
    size, the map query radius) adds a hash of its value, the same for the same value."""
    from cophy_agent.training.pipeline import cache_dir_for

    names = {
        "default": CoPhyConfig(),
        "tiny": CoPhyConfig.tiny(),
        "far": CoPhyConfig.tiny(lidar_min_x=-8.0, lidar_max_x=56.0, bev_pixel_height=224, bev_map_query_radius=65.0),
        "K4": CoPhyConfig(wm_steps=4),
        "paper": CoPhyConfig.paper(),
        "not a builder field": CoPhyConfig.tiny(lr=1e-3, num_prototypes=16),
    }
    folders = {k: os.path.basename(cache_dir_for("data", c)) for k, c in names.items()}
    assert folders == {
        "default": "cache",
        "tiny": "cache_L2",
        "far": "cache_L2_X-8to56_B224x256at0.25_cea74d121",
        "K4": "cache_K4",
        "paper": "cache",
        "not a builder field": "cache_L2",
    }
    assert os.path.dirname(cache_dir_for("data", CoPhyConfig())) == "data"
    wide = os.path.basename(cache_dir_for("data", CoPhyConfig.tiny(camera_width=512)))
    assert wide.startswith("cache_L2_c") and len(wide) == len("cache_L2_c") + 8
    assert wide == os.path.basename(cache_dir_for("data", CoPhyConfig.tiny(camera_width=512)))
    others = {
        os.path.basename(cache_dir_for("data", CoPhyConfig.tiny(**kw)))
        for kw in ({"camera_width": 768}, {"camera_crop_rows": 0.0}, {"bev_map_query_radius": 65.0}, {"max_agents": 8})
    }
    assert len(others | {wide}) == 5  # each another folder
