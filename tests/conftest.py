"""Shared fixtures: a small synthetic world (small cameras, few LiDAR beams) and hand-built scenes."""

from __future__ import annotations

import os
from pathlib import Path

os.environ.setdefault("HF_HUB_OFFLINE", "1")

import numpy as np  # noqa: E402
import pytest  # noqa: E402
import torch  # noqa: E402

from cophy_agent import navsim_api as nav  # noqa: E402
from cophy_agent.cognition.text_encoder import build_text_encoder  # noqa: E402
from cophy_agent.config import SCENARIO_FAMILIES, CoPhyConfig, SyntheticWorldConfig  # noqa: E402
from cophy_agent.data.features import CoPhyFeatureBuilder  # noqa: E402
from cophy_agent.data.targets import CoPhyTargetBuilder  # noqa: E402
from cophy_agent.data.vocabulary import build_vocabulary, save_vocabulary  # noqa: E402
from cophy_agent.synthetic import roads  # noqa: E402
from cophy_agent.synthetic.map_api import SyntheticMap  # noqa: E402
from cophy_agent.synthetic.world import generate_record, record_to_scene  # noqa: E402


def _share_the_cores_between_workers() -> None:
    """Under pytest-xdist (``make test`` runs 2 workers) each worker's torch takes its share of the threads torch
    would use alone: with every worker on all of them, 2 workers on 2 cores had not finished ``make test`` after
    10 minutes, where one process takes 6."""
    workers = int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "1"))
    if workers > 1:
        torch.set_num_threads(max(1, torch.get_num_threads() // workers))


_share_the_cores_between_workers()


@pytest.fixture(scope="session")
def world_cfg() -> SyntheticWorldConfig:
    return SyntheticWorldConfig(camera_hw=(135, 240), lidar_azimuth_steps=256)


@pytest.fixture(scope="session")
def cfg() -> CoPhyConfig:
    return CoPhyConfig()


@pytest.fixture(scope="session")
def family_records(world_cfg):
    """One record per scenario family (seed 0, train split, index 7)."""
    from cophy_agent.synthetic.world import generate_record

    return {f: generate_record(world_cfg, 0, "train", 7, family=f) for f in SCENARIO_FAMILIES}


def agent_sensors(cfg: CoPhyConfig):
    from cophy_agent.data.features import CoPhyFeatureBuilder

    return CoPhyFeatureBuilder(cfg).sensor_config()


def empty_cameras():
    return nav.Cameras(
        **{n: nav.Camera() for n in ("cam_f0", "cam_l0", "cam_l1", "cam_l2", "cam_r0", "cam_r1", "cam_r2", "cam_b0")}
    )


def make_scene(ego_poses, boxes_per_frame, names_per_frame, elements=(), num_history=4):
    """A hand-built NAVSIM Scene: global ego poses (F, 3), boxes (N, 7) per frame in that frame's ego frame."""
    frames = []
    for f, pose in enumerate(ego_poses):
        boxes = np.asarray(boxes_per_frame[f], dtype=np.float64).reshape(-1, 7)
        names = list(names_per_frame[f])
        ann = nav.Annotations(
            boxes=boxes,
            names=names,
            velocity_3d=np.zeros((len(boxes), 3)),
            instance_tokens=[f"i{f}_{k}" for k in range(len(boxes))],
            track_tokens=[f"t{k}" for k in range(len(boxes))],
        )
        status = nav.EgoStatus(
            ego_pose=np.asarray(pose, dtype=np.float64),
            ego_velocity=np.array([5.0, 0.0]),
            ego_acceleration=np.zeros(2),
            driving_command=np.array([0, 1, 0, 0]),
            in_global_frame=True,
        )
        frames.append(
            nav.Frame(
                token=f"tok{f}",
                timestamp=f * 500_000,
                roadblock_ids=[],
                traffic_lights=[],
                annotations=ann,
                ego_status=status,
                lidar=nav.Lidar(),
                cameras=empty_cameras(),
            )
        )
    meta = nav.SceneMetadata(
        log_name="log",
        scene_token="scene",
        map_name="us-ma-boston",
        initial_token=f"tok{num_history - 1}",
        num_history_frames=num_history,
        num_future_frames=len(ego_poses) - num_history,
    )
    return nav.Scene(scene_metadata=meta, map_api=SyntheticMap("us-ma-boston", list(elements)), frames=frames)


def square(cx, cy, half):
    return np.array([[cx - half, cy - half], [cx + half, cy - half], [cx + half, cy + half], [cx - half, cy + half]])


def lane_element(element_id, polygon, centerline=None):
    return roads.MapElement(
        element_id,
        roads.LANE,
        np.asarray(polygon, dtype=np.float64),
        None if centerline is None else np.asarray(centerline, dtype=np.float64),
    )


# ----------------------------------------------------------------------------- a small CoPhy and its batch
N = 16


def navsim_devkit_root() -> Path:
    """The NAVSIM checkout of the installed ``navsim`` package (NAVSIM_DEVKIT_ROOT for its scripts)."""
    import navsim

    return Path(navsim.__file__).resolve().parents[1]


def navsim_environ(data, exp_root, devkit_root, **extra) -> dict:
    """The environment NAVSIM's scripts run under on an export at ``data`` (maps in ``data/maps``)."""
    return dict(
        os.environ,
        HF_HUB_OFFLINE="1",
        OPENSCENE_DATA_ROOT=str(data),
        NUPLAN_MAPS_ROOT=str(data / "maps"),
        NAVSIM_EXP_ROOT=str(exp_root),
        NAVSIM_DEVKIT_ROOT=str(devkit_root),
        **extra,
    )


def small_config(**kw) -> CoPhyConfig:
    values = dict(
        num_prototypes=N,
        d_model=32,
        num_heads=2,
        ffn_dim=64,
        bev_grid=4,
        decoder_channels=(8, 8, 8, 8, 8, 8),
        score_channels=16,
        cognitive_proj_dim=32,
        image_downsample=8,
        image_token_grid=(1, 4),
        lr=3e-3,
        co_num_negatives=3,
    )
    values.update(kw)
    # the paper's planner at a test size (tiny's CPU additions off): tests that need one of them set it
    return CoPhyConfig.tiny(method="paper", **values)


@pytest.fixture(scope="session")
def batch(world_cfg, tmp_path_factory):
    """Features, targets (with the embedded-teacher prior) of 8 turn / red-light scenes, and a vocabulary."""
    cfg = small_config()
    fb, tb = CoPhyFeatureBuilder(cfg), CoPhyTargetBuilder(cfg)
    encoder = build_text_encoder("minilm")
    feats, targs, records, inputs = [], [], [], []
    for i in range(8):
        record = generate_record(world_cfg, 11, "train", i, family="turn" if i % 2 else "red_light")
        scene = record_to_scene(record, world_cfg, agent_sensors(cfg))
        inputs.append(scene.get_agent_input())
        feats.append(fb.compute_features(inputs[-1]))
        t = tb.compute_targets(scene)
        t["cognitive_prior"] = torch.from_numpy(encoder.encode([record.description])[0])
        targs.append(t)
        records.append(record)
    features = torch.utils.data.default_collate(feats)
    targets = torch.utils.data.default_collate(targs)
    trajs = np.stack([r for r in targets["trajectory"].numpy()])
    noise = np.random.default_rng(0).normal(0, 0.3, (40, 8, 3)) * np.array([3.0, 1.0, 0.1])
    pool = np.concatenate([trajs, trajs[np.arange(40) % 8] + noise])
    vocab = str(tmp_path_factory.mktemp("vocab") / "v.npy")
    save_vocabulary(vocab, build_vocabulary(pool, N, seed=0), {"source": "test"})
    return {"features": features, "targets": targets, "records": records, "vocab": vocab, "inputs": inputs}


def plans_under(agent, features, command: str, configs: dict, **patches) -> dict:
    """The agent's plans under ``command`` (no gradients) with each config of ``configs`` (key -> CoPhyConfig) on its
    model, the model's attributes ``patches`` (name -> replacement) set meanwhile; everything restored after."""
    model = agent.model
    saved = {name: getattr(model, name) for name in patches}
    out = {}
    try:
        for name, value in patches.items():
            setattr(model, name, value)
        for key, cfg in configs.items():
            model.cfg = cfg
            with torch.no_grad():
                out[key] = agent(features, command=command)
    finally:
        for name, value in saved.items():
            setattr(model, name, value)
        model.cfg = agent.config
    return out
