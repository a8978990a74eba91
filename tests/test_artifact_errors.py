"""Every on-disk artifact, written by the project's own writer and then damaged (deleted, cut in half, of another
version or shape), is refused with an error that names the file and the command that rebuilds it (issue 18).

Kinds: synthetic scene files (records, sensors, manifest), feature / target cache entries, the prior store, the
trajectory vocabulary, checkpoints, caption files and the run's selection.json / train_seconds.json."""

from __future__ import annotations

import gzip
import json
import os
import pickle
import re
import shutil

import numpy as np
import pytest
import torch

from cophy_agent import navsim_api as nav
from cophy_agent.agent import load_agent_state
from cophy_agent.baseline_agents import EgoStatusMLPAgent
from cophy_agent.cli import main as cli_main
from cophy_agent.cognition.captions import (
    SyntheticTeacher,
    build_store_from_captions,
    caption_file,
    generate_captions,
    read_captions,
    synthetic_source,
)
from cophy_agent.cognition.prior_store import PriorStore, write_prior_store
from cophy_agent.config import NAVSIM_CAMERAS, CoPhyConfig, SyntheticWorldConfig
from cophy_agent.data.cache import builder_file, cache_scenes
from cophy_agent.data.dataset import CachedFeatureTargetDataset
from cophy_agent.data.features import CoPhyFeatureBuilder
from cophy_agent.data.targets import CoPhyTargetBuilder
from cophy_agent.data.vocabulary import load_vocabulary, save_vocabulary, trajectories_from_cache
from cophy_agent.io_utils import dump_gzip_pickle, load_gzip_pickle
from cophy_agent.synthetic.storage import SyntheticDataset, write_dataset
from cophy_agent.training.calibrate import save_selection
from cophy_agent.training.lightning_module import AgentLightningModule
from cophy_agent.training.pipeline import load_trained_agent, record_train_seconds
from cophy_agent.training.train import check_resume_config


def halve(path) -> None:
    """Cut a file in the middle, as a killed copy or a full disk leaves it."""
    data = open(path, "rb").read()
    open(path, "wb").write(data[: len(data) // 2])


def raises(kind, path, *phrases):
    """``pytest.raises(kind)`` whose message names ``path`` and holds every one of ``phrases`` (the failure, the
    fix), in any order."""
    return pytest.raises(kind, match="(?s)^" + "".join(f"(?=.*{re.escape(str(p))})" for p in (path, *phrases)))


# ----------------------------------------------------------------------------- synthetic scene files
COUNTS = {"train": 2, "val": 1}


def front_and_lidar():
    """The current frame's front camera and LiDAR."""
    return nav.SensorConfig(**dict({name: False for name in NAVSIM_CAMERAS}, cam_f0=[3]), lidar_pc=[3])


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    """Two train scenes and one val scene with the current frame's LiDAR and front camera on disk."""
    root = str(tmp_path_factory.mktemp("artifact_world") / "data")
    write_dataset(
        root, SyntheticWorldConfig(camera_hw=(56, 96), lidar_azimuth_steps=64), 3, COUNTS, front_and_lidar(), False
    )
    return root


@pytest.fixture
def data_copy(world, tmp_path):
    """A private copy of the world to damage."""
    root = str(tmp_path / "data")
    shutil.copytree(world, root)
    return root


def scene_file(root, split="train", index=0):
    token = SyntheticDataset(root).tokens(split)[index]
    return os.path.join(root, "scenes", split, token + ".pkl.gz"), token


def test_scene_file_missing(data_copy):
    path, _ = scene_file(data_copy)
    os.remove(path)
    with raises(FileNotFoundError, path, "does not exist", f"cophy synth --out {data_copy}"):
        SyntheticDataset(data_copy).records("train")


def test_scene_file_truncated(data_copy):
    path, _ = scene_file(data_copy)
    halve(path)
    with raises(ValueError, path, "truncated or corrupt", f"cophy synth --out {data_copy}"):
        SyntheticDataset(data_copy).records("train")
    with raises(ValueError, path, "truncated or corrupt", "cophy synth"):  # a resumed cophy synth reads it too
        data = SyntheticDataset(data_copy)
        write_dataset(data_copy, data.world_config, data.seed, COUNTS, front_and_lidar(), False)


def test_scene_file_of_another_version(data_copy):
    path, _ = scene_file(data_copy)
    record = load_gzip_pickle(path)
    del record.__dict__["facts"]  # a record written before SceneRecord had this field
    dump_gzip_pickle(path, record)
    with raises(ValueError, path, "another version", "['facts']", "cophy synth --out NEW_DIR"):
        SyntheticDataset(data_copy).records("train")
    dump_gzip_pickle(path, {"token": "not a record"})
    with raises(ValueError, path, "holds a dict, not a SceneRecord", "cophy synth"):
        SyntheticDataset(data_copy).records("train")


def test_scene_file_of_a_class_that_moved(data_copy):
    """A pickle naming a class this version does not have (renamed or moved since it was written)."""
    path, _ = scene_file(data_copy)
    blob = pickle.dumps(load_gzip_pickle(path), protocol=pickle.HIGHEST_PROTOCOL)
    blob = blob.replace(b"SceneRecord", b"SceneRecorX")  # same length: the pickle stays well formed
    open(path, "wb").write(gzip.compress(blob, 1))
    with raises(ValueError, path, "written by another version", "cophy synth"):
        SyntheticDataset(data_copy).records("train")


def test_sensor_files_truncated(data_copy):
    data = SyntheticDataset(data_copy)
    token = data.tokens("val")[0]
    folder = os.path.join(data_copy, "sensors", token, "3")
    lidar, camera = os.path.join(folder, "lidar_pc.npy"), os.path.join(folder, "cam_f0.png")
    wanted = front_and_lidar()
    halve(lidar)
    with raises(ValueError, lidar, "truncated or not a .npy array", f"cophy synth --out {data_copy}"):
        data.scene("val", token, wanted)
    os.remove(lidar)  # a missing sensor is rendered again; the camera is next
    halve(camera)
    with raises(ValueError, camera, "not a readable PNG", f"cophy synth --out {data_copy}"):
        data.scene("val", token, wanted)


def test_manifest_truncated_or_of_another_version(data_copy):
    path = os.path.join(data_copy, "manifest.json")
    original = open(path).read()
    halve(path)
    with raises(ValueError, path, "truncated or not JSON", f"cophy synth --out {data_copy}"):
        SyntheticDataset(data_copy)
    manifest = json.loads(original)
    open(path, "w").write(json.dumps(dict(manifest, format="cophy-synthetic-v0")))
    with raises(ValueError, path, "cophy-synthetic-v0", f"cophy synth --out {data_copy}"):
        SyntheticDataset(data_copy)
    open(path, "w").write(json.dumps({k: v for k, v in manifest.items() if k != "tokens"}))
    with raises(ValueError, path, "lacks ['tokens']", "cophy synth"):
        SyntheticDataset(data_copy)
    open(path, "w").write(json.dumps(dict(manifest, world_config=dict(manifest["world_config"], old_knob=1))))
    with raises(ValueError, path, "old_knob", "cophy synth"):
        SyntheticDataset(data_copy)


# ----------------------------------------------------------------------------- cache entries
@pytest.fixture(scope="module")
def cache(world, tmp_path_factory):
    """The feature / target cache of the world's train split (default config)."""
    cfg = CoPhyConfig()
    feature = CoPhyFeatureBuilder(cfg)
    root = str(tmp_path_factory.mktemp("artifact_cache") / "cache")
    data = SyntheticDataset(world)
    cache_scenes(
        data.loader("train", feature.sensor_config()), [feature], [CoPhyTargetBuilder(cfg)], root, False, False
    )
    return {"root": root, "tokens": data.tokens("train"), "cfg": cfg}


@pytest.fixture
def cache_copy(cache, tmp_path):
    root = str(tmp_path / "cache")
    shutil.copytree(cache["root"], root)
    return dict(cache, root=root)


def _cached_dataset(c):
    cfg = c["cfg"]
    return CachedFeatureTargetDataset(c["root"], [CoPhyFeatureBuilder(cfg)], [CoPhyTargetBuilder(cfg)])


def _entry(c, index, name):
    for folder in sorted(os.listdir(c["root"])):
        path = builder_file(c["root"], folder, c["tokens"][index], name)
        if os.path.isfile(path):
            return path
    raise AssertionError(f"no {name} entry for token {index}")


def test_cache_entry_missing_after_listing(cache_copy):
    dataset = _cached_dataset(cache_copy)
    path = _entry(cache_copy, 0, "cophy_feature")
    os.remove(path)  # e.g. a second process cleaning the cache between listing and reading
    with raises(FileNotFoundError, path, "does not exist", f"cophy cache --data DATA --cache {cache_copy['root']}"):
        dataset[dataset.tokens.index(cache_copy["tokens"][0])]


def test_cache_entry_truncated(cache_copy):
    path = _entry(cache_copy, 1, "cophy_target")
    halve(path)
    dataset = _cached_dataset(cache_copy)
    with raises(ValueError, path, "truncated or corrupt", f"cophy cache --data DATA --cache {cache_copy['root']}"):
        dataset[dataset.tokens.index(cache_copy["tokens"][1])]
    with raises(ValueError, path, "truncated or corrupt", "cophy cache"):  # cophy vocab --cache reads it too
        trajectories_from_cache(cache_copy["root"])


def test_cache_entry_of_another_format_or_shape(cache_copy):
    path = _entry(cache_copy, 1, "cophy_feature")
    features = load_gzip_pickle(path)
    dump_gzip_pickle(path, list(features.values()))  # not a builder's dict
    dataset = _cached_dataset(cache_copy)
    index = dataset.tokens.index(cache_copy["tokens"][1])
    with raises(ValueError, path, "holds a list", "cophy cache"):
        dataset[index]
    features["lidar_feature"] = torch.zeros(2, 256, 256)  # an entry of a two-sweep config
    dump_gzip_pickle(path, features)
    dataset = _cached_dataset(cache_copy)
    dataset[1 - index]  # the first entry read sets the shapes
    folder = os.path.dirname(path)
    with raises(ValueError, folder, "lidar_feature: (2, 256, 256)", "mixes entries", "cophy cache"):
        dataset[index]


# ----------------------------------------------------------------------------- prior store
def _store(folder, dim=8):
    tokens = ["t1", "t2", "t3"]
    emb = np.random.default_rng(0).normal(size=(3, dim)).astype(np.float32)
    write_prior_store(str(folder), tokens, ["a", "b", "c"], emb, "hash:test")
    return str(folder)


def test_prior_store_missing_files(tmp_path):
    folder = _store(tmp_path / "store")
    os.remove(os.path.join(folder, "embeddings.npy"))
    path = os.path.join(folder, "embeddings.npy")
    with raises(FileNotFoundError, path, "does not exist", f"cophy priors --out {folder}"):
        PriorStore(folder)
    os.remove(os.path.join(folder, "index.json"))
    with raises(FileNotFoundError, folder, "index.json missing", "cophy priors"):
        PriorStore(folder)


@pytest.mark.parametrize("name, what", [("index.json", "truncated or not JSON"), ("embeddings.npy", "truncated")])
def test_prior_store_truncated(tmp_path, name, what):
    folder = _store(tmp_path / "store")
    path = os.path.join(folder, name)
    halve(path)
    with raises(ValueError, path, what, f"cophy priors --out {folder}"):
        PriorStore(folder)


def test_prior_store_of_another_version_or_shape(tmp_path):
    folder = _store(tmp_path / "store")
    index_path = os.path.join(folder, "index.json")
    index = json.load(open(index_path))
    open(index_path, "w").write(json.dumps({k: v for k, v in index.items() if k != "texts"}))
    with raises(ValueError, index_path, "lacks ['texts']", f"cophy priors --out {folder}"):
        PriorStore(folder)
    _store(folder, dim=4)  # embeddings of another encoder's size under the first index
    open(index_path, "w").write(json.dumps(index))
    with raises(ValueError, folder, "(3, 4) do not match the index", f"cophy priors --out {folder}"):
        PriorStore(folder)


# ----------------------------------------------------------------------------- vocabulary
def _vocabulary(path, n=6, poses=8):
    vocab = np.cumsum(np.random.default_rng(1).uniform(0.5, 1.5, (n, poses, 3)), axis=1).astype(np.float32)
    save_vocabulary(str(path), vocab, {"source": "test", "seed": 0, "count": n})
    return str(path)


def test_vocabulary_missing(tmp_path):
    path = str(tmp_path / "v.npy")
    with raises(FileNotFoundError, path, "does not exist", f"cophy vocab --out {path}"):
        load_vocabulary(path)


def test_vocabulary_truncated(tmp_path):
    path = _vocabulary(tmp_path / "v.npy")
    halve(path)
    with raises(ValueError, path, "truncated or not a .npy array", f"cophy vocab --out {path}"):
        load_vocabulary(path)
    meta = _vocabulary(tmp_path / "w.npy")[: -len(".npy")] + ".json"
    halve(meta)
    with raises(ValueError, meta, "truncated or not JSON", "cophy vocab --out"):
        load_vocabulary(str(tmp_path / "w.npy"))


def test_vocabulary_of_another_shape(tmp_path):
    path = str(tmp_path / "v.npy")
    save_vocabulary(path, np.zeros((6, 8, 2), np.float32), {"source": "test"})
    with raises(ValueError, path, "must have shape (N, T, 3)", f"cophy vocab --out {path}"):
        load_vocabulary(path)
    _vocabulary(path)
    with raises(ValueError, path, "has 8 poses per prototype but num_poses=6", f"cophy vocab --out {path}"):
        load_vocabulary(path, num_poses=6)
    with raises(ValueError, path, "N=6 prototypes but num_prototypes=4", "cophy vocab --num 4"):
        load_vocabulary(path, num_prototypes=4)
    np.save(path, np.zeros((5, 8, 3), np.float32))  # the array replaced, its provenance file not
    with raises(ValueError, path, "[5, 8, 3]", "says [6, 8, 3]", f"cophy vocab --out {path}"):
        load_vocabulary(path)
    save_vocabulary(path, np.full((6, 8, 3), np.nan, np.float32), {"source": "test"})
    with raises(ValueError, path, "NaN", f"cophy vocab --out {path}"):
        load_vocabulary(path)


# ----------------------------------------------------------------------------- checkpoints, selection.json
@pytest.fixture
def checkpoint(tmp_path):
    """A checkpoint as `cophy train` writes it (Lightning's layout, our module's config entries) of the small
    ego-status baseline."""
    agent = EgoStatusMLPAgent(CoPhyConfig())
    module = AgentLightningModule(agent)
    ckpt = {"epoch": 0, "global_step": 1, "state_dict": module.state_dict()}
    module.on_save_checkpoint(ckpt)
    path = tmp_path / "run" / "checkpoints" / "last.ckpt"
    path.parent.mkdir(parents=True)
    torch.save(ckpt, str(path))
    load_trained_agent(str(path))  # intact, it loads
    return str(path)


def test_checkpoint_missing(tmp_path):
    path = str(tmp_path / "run" / "checkpoints" / "last.ckpt")
    with raises(FileNotFoundError, path, "does not exist", "cophy train"):
        load_trained_agent(path)
    with raises(FileNotFoundError, path, "does not exist", "cophy train"):
        load_agent_state(EgoStatusMLPAgent(CoPhyConfig()), path)


def test_checkpoint_truncated(checkpoint):
    halve(checkpoint)
    with raises(ValueError, checkpoint, "truncated or not a torch checkpoint", "cophy train"):
        load_trained_agent(checkpoint)
    with raises(ValueError, checkpoint, "truncated or not a torch checkpoint", "cophy train"):
        load_agent_state(EgoStatusMLPAgent(CoPhyConfig()), checkpoint)
    with raises(ValueError, checkpoint, "truncated or not a torch checkpoint", "--no-resume"):  # cophy train's resume
        check_resume_config(checkpoint, CoPhyConfig())


def test_checkpoint_of_another_version_or_shape(checkpoint):
    ckpt = torch.load(checkpoint, map_location="cpu", weights_only=True)
    old = dict(ckpt, cophy_config=dict(ckpt["cophy_config"], a_removed_switch=True))
    torch.save(old, checkpoint)
    with raises(ValueError, checkpoint, "another version", "a_removed_switch", "cophy train"):
        load_trained_agent(checkpoint)
    state = {k: torch.zeros(*v.shape, 2) if v.ndim == 2 else v for k, v in ckpt["state_dict"].items()}
    torch.save(dict(ckpt, state_dict=state), checkpoint)
    with raises(ValueError, checkpoint, "does not match", "other shapes"):
        load_trained_agent(checkpoint)
    torch.save([1, 2, 3], checkpoint)
    with raises(ValueError, checkpoint, "holds a list", "cophy train"):
        load_trained_agent(checkpoint)


def test_selection_and_train_seconds_files(tmp_path):
    from cophy_agent.training.pipeline import read_selection

    run = str(tmp_path / "run")
    os.makedirs(run)
    path = save_selection(run, {"selection_threshold": 0.5, "samples": 3})
    assert read_selection(path) == 0.5
    halve(path)
    with raises(ValueError, path, "truncated or not JSON", f"cophy train --out {run}"):
        read_selection(path)
    open(path, "w").write(json.dumps({"psi": 0.5}))
    with raises(ValueError, path, "lacks ['selection_threshold']", "cophy train"):
        read_selection(path)
    open(path, "w").write(json.dumps({"selection_threshold": "0.5"}))
    with raises(ValueError, path, "not a number", "cophy train"):
        read_selection(path)
    record_train_seconds(run, 1.0)
    seconds = os.path.join(run, "train_seconds.json")
    open(seconds, "w").write('{"seco')
    with raises(ValueError, seconds, "truncated or not JSON", "delete it"):
        record_train_seconds(run, 1.0)


# ----------------------------------------------------------------------------- caption files
def _captions(world, tmp_path):
    data = SyntheticDataset(world)
    source = synthetic_source(data, data.splits)
    folder = str(tmp_path / "captions")
    generate_captions(source, SyntheticTeacher(), folder, progress=False)
    return source, folder


def test_caption_file_missing(world, tmp_path):
    source, folder = _captions(world, tmp_path)
    os.remove(caption_file(folder, (0, 1)))
    with raises(ValueError, folder, "have no caption", "cophy priors"):
        build_store_from_captions(folder, source.tokens, _Encoder(), str(tmp_path / "store"))


def test_caption_file_truncated(world, tmp_path):
    source, folder = _captions(world, tmp_path)
    path = caption_file(folder, (0, 1))
    halve(path)
    kept = read_captions(folder)  # the torn line is dropped: a rerun of cophy priors captions its token again
    assert 0 < len(kept) < len(source.tokens)
    with raises(ValueError, folder, "have no caption", "cophy priors"):
        build_store_from_captions(folder, source.tokens, _Encoder(), str(tmp_path / "store"))


def test_caption_file_of_another_version(world, tmp_path):
    source, folder = _captions(world, tmp_path)
    path = caption_file(folder, (0, 1))
    lines = open(path, encoding="utf-8").read().splitlines()
    old = json.loads(lines[1])
    lines[1] = json.dumps({"token": old["token"], "caption": old["text"]})  # another record layout
    open(path, "w", encoding="utf-8").write("\n".join(lines) + "\n")
    with raises(ValueError, f"{path}:2", "not a caption record", "cophy priors"):
        read_captions(folder)
    lines[1] = json.dumps(old, ensure_ascii=False).replace(old["text"], "piéton")  # another tool's text encoding
    open(path, "wb").write(("\n".join(lines) + "\n").encode("latin-1"))
    with raises(ValueError, path, "not UTF-8 text", "cophy priors"):
        read_captions(folder)


class _Encoder:
    encoder_id, dim = "hash:test", 4

    def encode(self, texts):
        return np.ones((len(texts), self.dim), np.float32)


# ----------------------------------------------------------------------------- the CLI: exit 2 with the message
def test_cli_reports_a_truncated_checkpoint_with_exit_2(world, checkpoint, capsys):
    halve(checkpoint)
    assert cli_main(["eval", "--data", world, "--checkpoint", checkpoint, "--json"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("cophy eval: error: ") and checkpoint in err and "truncated" in err and "cophy train" in err
