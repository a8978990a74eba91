"""Open-loop metrics on hand-built geometry; `cophy train` / `cophy eval` end to end, resume included."""

from __future__ import annotations

import functools
import json
import os
import shutil

import numpy as np
import pytest
import pytorch_lightning as pl
import torch

from cophy_agent.cli import main as cli_main
from cophy_agent.config import SCENARIO_FAMILIES, CoPhyConfig
from cophy_agent.eval.metrics import SceneGeometry, trajectory_metrics
from cophy_agent.geometry import local_to_global
from cophy_agent.io_utils import read_json
from cophy_agent.training.pipeline import load_trained_agent

from .conftest import lane_element, make_scene

EGO = np.array([10.0, 20.0, 0.3])


def _straight_scene(box_at=None):
    """Ego drives +x in its frame at 5 m per 0.5 s; a straight 3.5 m wide lane along it; optionally a box."""
    local = np.array([[(f - 3) * 2.5, 0.0, 0.0] for f in range(14)])
    poses = local_to_global(local, EGO)
    lane_local = np.array([[-20.0, -1.75], [80.0, -1.75], [80.0, 1.75], [-20.0, 1.75]])
    lane = lane_element("1", local_to_global(np.c_[lane_local, np.zeros(4)], EGO)[:, :2])
    boxes = [np.zeros((0, 7)) for _ in range(14)]
    names = [[] for _ in range(14)]
    if box_at is not None:  # a parked vehicle at this position of the current frame, seen from each frame
        for f in range(14):
            rel = box_at[0] - local[f, 0]
            boxes[f] = np.array([[rel, box_at[1], 0.8, 4.5, 2.0, 1.6, 0.0]])
            names[f] = ["vehicle"]
    return make_scene(poses, boxes, names, elements=[lane])


def test_metrics_detect_collisions_and_leaving_the_road():
    cfg = CoPhyConfig()
    clear = SceneGeometry(_straight_scene(), cfg)
    expert = clear.expert
    m = trajectory_metrics(expert, clear, cfg)
    assert m["l2_3s"] == 0.0 and m["collision"] == 0.0 and m["off_road"] == 0.0
    shifted = expert.copy()
    shifted[:, 1] += 3.0  # 3 m to the left: off the single lane
    m = trajectory_metrics(shifted, clear, cfg)
    assert m["off_road"] == 1.0 and m["l2_1s"] == pytest.approx(3.0)
    blocked = SceneGeometry(_straight_scene(box_at=(12.0, 0.0)), cfg)
    assert trajectory_metrics(expert, blocked, cfg)["collision"] == 1.0
    stop = np.zeros_like(expert)  # standing still never reaches the box
    assert trajectory_metrics(stop, blocked, cfg)["collision"] == 0.0


def test_train_resume_and_eval_from_the_command_line(tmp_path, capsys, monkeypatch):
    data, run = str(tmp_path / "data"), str(tmp_path / "run")
    assert cli_main(["synth", "--out", data, "--scenes", "30", "--seed", "2", "--camera-hw", "135x240", "--quiet"]) == 0
    capsys.readouterr()
    small = [
        "--set",
        "num_prototypes=8",
        "--set",
        "d_model=32",
        "--set",
        "num_heads=2",
        "--set",
        "ffn_dim=64",
        "--set",
        "co_num_negatives=3",
        "--set",
        "image_downsample=8",
        "--set",
        "image_token_grid=[1, 4]",
        "--set",
        "bev_grid=4",
        "--set",
        "decoder_channels=[8, 8, 8, 8, 8, 8]",
        "--set",
        "score_channels=16",
    ]
    args = [
        "train",
        "--data",
        data,
        "--out",
        run,
        "--preset",
        "tiny",
        "--epochs",
        "1",
        "--batch-size",
        "4",
        "--quiet",
    ] + small
    assert cli_main(args) == 0
    first = json.loads(capsys.readouterr().out)
    assert first["epochs"] == 1 and first["resumed_from"] is None and os.path.isfile(first["last_checkpoint"])
    assert "train/loss_wm" in first["metrics"] and "val/loss" in first["metrics"]
    assert os.path.isfile(os.path.join(data, "priors", "minilm", "index.json"))
    assert os.path.isfile(os.path.join(data, "vocab_N8.npy"))
    assert os.listdir(os.path.join(run, "tensorboard"))
    first_weights = torch.load(first["last_checkpoint"], map_location="cpu", weights_only=False)["state_dict"]
    # a second run with more epochs resumes from last.ckpt
    assert cli_main(args[:8] + ["2"] + args[9:]) == 0
    second = json.loads(capsys.readouterr().out)
    assert second["resumed_from"].endswith("last.ckpt") and second["global_step"] > first["global_step"]
    # and resumes exactly: a 2-epoch run interrupted after its first epoch (its epoch000.ckpt as the last) and
    # resumed draws what it would have drawn (batches, the shortlist's random candidates, L_coll's candidates)
    straight, interrupted = str(tmp_path / "straight"), str(tmp_path / "interrupted")
    with monkeypatch.context() as patch:  # keep every epoch's checkpoint, not only the last
        patch.setattr(pl.callbacks, "ModelCheckpoint", functools.partial(pl.callbacks.ModelCheckpoint, save_top_k=-1))
        assert cli_main(args[:4] + [straight] + args[5:8] + ["2"] + args[9:]) == 0
    whole = json.loads(capsys.readouterr().out)
    os.makedirs(os.path.join(interrupted, "checkpoints"))
    shutil.copy(
        os.path.join(straight, "checkpoints", "epoch000.ckpt"), os.path.join(interrupted, "checkpoints", "last.ckpt")
    )
    assert cli_main(args[:4] + [interrupted] + args[5:8] + ["2"] + args[9:]) == 0
    resumed = json.loads(capsys.readouterr().out)
    assert resumed["resumed_from"].endswith("last.ckpt") and resumed["global_step"] == whole["global_step"]
    expected = torch.load(whole["last_checkpoint"], map_location="cpu", weights_only=False)["state_dict"]
    got = torch.load(resumed["last_checkpoint"], map_location="cpu", weights_only=False)["state_dict"]
    assert [k for k in expected if not torch.equal(expected[k], got[k])] == []
    # resuming with another model setting is refused, naming the field (it would mix two models)
    stamp = os.path.getmtime(second["last_checkpoint"])
    assert cli_main(args[:8] + ["3"] + args[9:] + ["--set", "phy_sigma=0.7"]) == 2
    assert "phy_sigma: 0.5 -> 0.7" in capsys.readouterr().err
    assert os.path.getmtime(second["last_checkpoint"]) == stamp  # nothing written
    agent = load_trained_agent(second["last_checkpoint"])
    assert agent.name() == "cophy" and agent.config.num_prototypes == 8
    assert not torch.equal(agent.model.prototypes, torch.zeros_like(agent.model.prototypes))
    assert (
        cli_main(
            [
                "eval",
                "--data",
                data,
                "--checkpoint",
                second["last_checkpoint"],
                "--agent",
                "constant_velocity",
                "--expert",
                "--proxy",
                "--json",
                "--quiet",
            ]
        )
        == 0
    )
    results = json.loads(capsys.readouterr().out)
    # --proxy: the agents' proxy comes from the same planning pass, with its per-family breakdown
    proxy = results["cophy"]["proxy"]
    assert proxy["scenes"] == 3 and set(proxy["per_family"]) == set(results["cophy"]["per_family"])
    assert set(results) == {"cophy", "constant_velocity", "expert"}
    assert results["expert"]["l2_3s"] == 0.0 and results["cophy"]["scenes"] == 3
    assert set(results["cophy"]["per_family"]) <= set(SCENARIO_FAMILIES)
    # --no-resume starts over: last.ckpt is the new run's (not Lightning's last-v1.ckpt beside the old one), and
    # the seed fixes the initial weights and the batches, so the first run's weights come back bit for bit
    torch.rand(7)  # another random state than the first run's start
    assert cli_main(args + ["--no-resume"]) == 0
    again = json.loads(capsys.readouterr().out)
    assert again["resumed_from"] is None and again["global_step"] == first["global_step"]
    assert sorted(os.listdir(os.path.join(run, "checkpoints"))) == ["epoch000.ckpt", "last.ckpt"]
    weights = torch.load(again["last_checkpoint"], map_location="cpu", weights_only=False)["state_dict"]
    assert weights.keys() == first_weights.keys()
    assert all(torch.equal(weights[k], first_weights[k]) for k in weights)


def test_a_resumed_run_reports_its_whole_training_time(tmp_path):
    from cophy_agent.training.pipeline import record_train_seconds

    run = str(tmp_path)
    assert record_train_seconds(run, 1.5) == 1.5
    assert record_train_seconds(run, 2.0) == 3.5  # the resumed call adds to the first one
    assert read_json(os.path.join(run, "train_seconds.json"))["seconds"] == 3.5


@pytest.mark.parametrize("torch_has_mmap", [True, False])
def test_resume_check_reads_the_stored_config_with_or_without_mmap(tmp_path, monkeypatch, torch_has_mmap):
    import dataclasses

    from cophy_agent.training.train import check_resume_config

    config = CoPhyConfig.tiny()
    ckpt = str(tmp_path / "run" / "checkpoints" / "last.ckpt")
    os.makedirs(os.path.dirname(ckpt))
    torch.save({"state_dict": {"w": torch.zeros(3)}, "cophy_config": dataclasses.asdict(config)}, ckpt)
    if not torch_has_mmap:  # torch < 2.1 (NAVSIM's pin) has no mmap argument: the check falls back to a plain load
        real_load = torch.load

        def load_without_mmap(*args, **kwargs):
            if "mmap" in kwargs:
                raise TypeError("load() got an unexpected keyword argument 'mmap'")
            return real_load(*args, **kwargs)

        monkeypatch.setattr(torch, "load", load_without_mmap)
    check_resume_config(ckpt, dataclasses.replace(config, max_epochs=config.max_epochs + 5))  # resumable
    with pytest.raises(ValueError, match=r"phy_sigma: 0\.5 -> 0\.7"):
        check_resume_config(ckpt, dataclasses.replace(config, phy_sigma=0.7))
