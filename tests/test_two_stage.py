"""The second-stage scenes of NAVSIM v2's two-stage split of the synthetic world (cophy_agent.synthetic.two_stage).

Without NAVSIM: the variant runs (history kept, offsets reached, no jumps), the admissibility check, the packaged
split configs as plain YAML, and (with geopandas, the ``navsim-export`` extra) the files an export writes, in the
layout NAVSIM main's ``SceneLoader`` / ``Scene.load_from_disk`` read.  NAVSIM's own scripts on them:
``tests/test_navsim_scripts.py`` (``run_metric_caching.py``, ``run_pdm_score.py``, the submission pickle).
"""

from __future__ import annotations

import dataclasses
import math
import pickle
from pathlib import Path

import numpy as np
import pytest
import yaml
from shapely.geometry import LineString, Point

from cophy_agent.config import CoPhyConfig, SyntheticWorldConfig
from cophy_agent.synthetic import openscene_export as ox
from cophy_agent.synthetic import two_stage as ts
from cophy_agent.synthetic.paths import Path as Path2D
from cophy_agent.synthetic.world import generate_record

CONFIGS = Path(__file__).resolve().parents[1] / "cophy_agent" / "navsim_configs" / "train_test_split"
WORLD = SyntheticWorldConfig(camera_hw=(90, 160), lidar_azimuth_steps=128)
LONG = WORLD.replace(num_future_frames=ts.FUTURE_FRAMES_NEEDED)


def _moving_record(family: str = "lane_follow_straight"):
    record = generate_record(LONG, 0, "test", 3, family=family)
    assert record.ego_velocity[4:13, 0].min() > 2.0, "the test needs an ego that moves through the first stage"
    return record


def _signed_offset(record, pose) -> float:
    """Metres left of the route (negative: right) of a pose (3,)."""
    route = Path2D(record.route)
    base = route.pose(LineString(route.points).project(Point(pose[:2])))
    normal = np.array([-math.sin(base[2]), math.cos(base[2])])
    return float((pose[:2] - base[:2]) @ normal)


def test_variant_runs_keep_the_history_and_reach_their_offsets():
    record = _moving_record()
    _, now = ts.first_stage_frames(record)
    follow_now, follow_prev = ts.follow_up_frames(record)
    assert (follow_now, follow_prev) == (now + ts.STAGE_FRAMES, now - 1 + ts.STAGE_FRAMES)
    line = LineString(record.route)
    seen = set()
    for variant in ts.VARIANTS:
        run = ts.variant_record(record, variant, now)
        assert all(len(t) == ts.SYNTHETIC_TOKEN_LENGTH for t in run.frame_tokens)
        assert not seen & set(run.frame_tokens)  # no two variants share a token
        seen |= set(run.frame_tokens)
        # up to the `now` frame the run is the log
        np.testing.assert_array_equal(run.ego_poses[: now + 1], record.ego_poses[: now + 1])
        np.testing.assert_array_equal(run.ego_velocity[: now + 1], record.ego_velocity[: now + 1])
        end = run.ego_poses[follow_now]
        assert _signed_offset(record, end) == pytest.approx(variant.lateral, abs=1e-3), variant
        gap = line.project(Point(record.ego_poses[follow_now, :2])) - line.project(Point(end[:2]))
        assert gap == pytest.approx(variant.behind, abs=1e-3), variant
        # smooth: the speed never goes negative and changes by less than 1 m/s between frames (0.5 s)
        assert run.ego_velocity[:, 0].min() >= 0.0
        assert np.abs(np.diff(run.ego_velocity[now:, 0])).max() < 1.0 + np.abs(np.diff(record.ego_velocity[:, 0])).max()
        heading_step = np.abs((np.diff(run.ego_poses[now:, 2]) + np.pi) % (2 * np.pi) - np.pi)
        assert heading_step.max() < 0.1
    # the lateral offset is given back over the second stage: the run ends on the route again
    run = ts.variant_record(record, ts.Variant("left", lateral=0.5), now)
    assert line.distance(Point(run.ego_poses[now + 2 * ts.STAGE_FRAMES, :2])) < 1e-3


def test_the_expert_variant_is_the_log_and_a_stopped_ego_does_not_roll_back():
    record = _moving_record()
    run = ts.variant_record(record, ts.VARIANTS[0], 4)
    np.testing.assert_array_equal(run.ego_poses, record.ego_poses)
    np.testing.assert_array_equal(run.ego_acceleration, record.ego_acceleration)
    stopped = dataclasses.replace(
        record,
        ego_poses=np.repeat(record.ego_poses[4:5], record.num_frames, axis=0),
        ego_velocity=np.zeros_like(record.ego_velocity),
        ego_acceleration=np.zeros_like(record.ego_acceleration),
    )
    for variant in (ts.Variant("behind", behind=3.0), ts.Variant("left", lateral=0.5)):
        run = ts.variant_record(stopped, variant, 4)
        np.testing.assert_allclose(run.ego_poses[:, :2], stopped.ego_poses[:, :2], atol=1e-6)  # no room: no offset
        assert run.ego_velocity[:, 0].min() >= 0.0


def test_a_run_meeting_an_agent_or_leaving_the_road_is_inadmissible():
    record = _moving_record()
    _, now = ts.first_stage_frames(record)
    frames = range(now, now + 2 * ts.STAGE_FRAMES + 1)
    assert ts.inadmissible_reason(ts.variant_record(record, ts.VARIANTS[0], now), frames, WORLD) is None
    far = record.ego_poses.copy()  # the ego 30 m to the left of its run from the `now` frame on
    far[now:, :2] += 30.0 * np.stack([-np.sin(far[now:, 2]), np.cos(far[now:, 2])], axis=-1)
    reason = ts.inadmissible_reason(dataclasses.replace(record, ego_poses=far), frames, WORLD)
    assert reason is not None and "drivable area" in reason
    blocked = dataclasses.replace(
        record,
        actor_names=["vehicle"],
        actor_sizes=np.array([[4.5, 1.9, 1.5]]),
        actor_tracks=["blocker-track"],
        actor_poses=record.ego_poses[None].copy(),  # a car exactly where the ego is
        actor_speeds=np.zeros((1, record.num_frames)),
    )
    reason = ts.inadmissible_reason(blocked, frames, WORLD)
    assert reason is not None and "meets vehicle" in reason


def test_packaged_two_stage_split_configs():
    split = yaml.safe_load((CONFIGS / f"{ts.TWO_STAGE_SPLIT}.yaml").read_text())
    assert split["data_split"] == ox.TEST_SPLIT
    assert {"scene_filter": ts.TWO_STAGE_SPLIT} in split["defaults"]
    assert {f"{ts.TOKENS_GROUP}@_here_": ts.TOKENS_OPTION} in split["defaults"]
    scene_filter = yaml.safe_load((CONFIGS / "scene_filter" / f"{ts.TWO_STAGE_SPLIT}.yaml").read_text())
    assert scene_filter["num_future_frames"] == ts.STAGE_FRAMES and scene_filter["frame_interval"] == 1
    assert scene_filter["include_synthetic_scenes"] is True
    # the export's tokens file fills these
    assert scene_filter["tokens"] is None and scene_filter["reactive_synthetic_initial_tokens"] is None


@pytest.fixture(scope="module")
def two_stage_export(tmp_path_factory):
    pytest.importorskip("geopandas", reason="the export needs geopandas (the navsim-export extra)")
    from cophy_agent.data.features import CoPhyFeatureBuilder

    out = tmp_path_factory.mktemp("two_stage_export")
    sensor_config = CoPhyFeatureBuilder(CoPhyConfig.tiny()).sensor_config()
    summary = ox.export_openscene(str(out), WORLD, 0, {"train": 1, "test": 2}, sensor_config, progress=False)
    return out, summary, sensor_config


def test_export_writes_follow_ups_in_navsims_layout(two_stage_export):
    out, summary, sensor_config = two_stage_export
    info = summary["two_stage"]
    assert info["split"] == ts.TWO_STAGE_SPLIT
    assert info["first_stage_tokens"] and set(info["first_stage_tokens"]) == set(summary["tokens"]["test"])
    scenes_dir = out / ts.SYNTHETIC_ROOT / ts.SCENES_FOLDER
    assert sorted(p.stem for p in scenes_dir.glob("*.pkl")) == sorted(info["synthetic_tokens"])
    kept = sum(len(ts.VARIANTS) - len(info["dropped_variants"].get(t, {})) for t in summary["tokens"]["test"][::2])
    assert len(info["synthetic_tokens"]) == 2 * kept
    logs = {}
    for name in summary["test_logs"]:
        frames = pickle.load(open(out / "navsim_logs" / ox.TEST_SPLIT / f"{name}.pkl", "rb"))
        logs[name] = {frame["timestamp"]: frame["token"] for frame in frames}
    tokens_file = yaml.safe_load(Path(info["tokens_file"]).read_text())
    assert tokens_file["scene_filter"]["tokens"] == info["first_stage_tokens"]
    assert tokens_file["scene_filter"]["reactive_synthetic_initial_tokens"] == info["synthetic_tokens"]
    for now_token, prev_token, pairs in tokens_file["reactive_all_mapping"]:
        for follow_now, follow_prev in pairs:
            now, prev = (ts.load_scene(scenes_dir / f"{t}.pkl") for t in (follow_now, follow_prev))
            assert now["scene_metadata"]["corresponding_original_initial_token"] == now_token
            assert prev["scene_metadata"]["corresponding_original_initial_token"] == prev_token
            # NAVSIM's two-frame comfort needs the pair 0.5 s apart (0 < dt < 0.55 s)
            current = [scene["frames"][3]["timestamp"] for scene in (now, prev)]
            assert current[0] - current[1] == 500_000
            for scene, token in ((now, follow_now), (prev, follow_prev)):
                meta = scene["scene_metadata"]
                assert meta["scene_token"] == meta["initial_token"] == token == scene["frames"][3]["token"]
                assert len(token) == ts.SYNTHETIC_TOKEN_LENGTH
                assert (meta["num_history_frames"], meta["num_future_frames"]) == (4, ts.STAGE_FRAMES)
                assert len(scene["frames"]) == 4 + ts.STAGE_FRAMES
                # the log frame at the same time as the follow-up's current frame, 4 s after its first-stage scene
                log = logs[meta["log_name"]]
                assert log[scene["frames"][3]["timestamp"]] == meta["corresponding_original_scene"]
                stamps = [frame["timestamp"] for frame in scene["frames"]]
                assert np.all(np.diff(stamps) == 500_000)
                assert scene["extended_traffic_light_data"] is None and scene["extended_detections_tracks"] is None
                for i, frame in enumerate(scene["frames"]):
                    assert set(frame) == {"token", "timestamp", "roadblock_ids", "traffic_lights", "annotations",
                                          "ego_status", "lidar_path", "camera_dict"}  # fmt: skip
                    assert frame["ego_status"]["in_global_frame"] is True and frame["roadblock_ids"]
                    assert set(frame["camera_dict"]) == {"cam_f0", "cam_l0", "cam_l1", "cam_l2", "cam_r0",
                                                         "cam_r1", "cam_r2", "cam_b0"}  # fmt: skip
                    wanted = sensor_config.get_sensors_at_iteration(i)
                    for name, camera in frame["camera_dict"].items():
                        assert bool(camera) == (name in wanted)
                        if camera:
                            assert (out / ts.SYNTHETIC_ROOT / ts.BLOBS_FOLDER / camera["data_path"]).is_file()
                    assert (frame["lidar_path"] is not None) == ("lidar_pc" in wanted)
                    if frame["lidar_path"]:
                        blob = out / ts.SYNTHETIC_ROOT / ts.BLOBS_FOLDER / frame["lidar_path"]
                        assert ox.decode_pcd(blob.read_bytes()).shape[0] == 6
    rows = (out / ts.SYNTHETIC_ROOT / ts.ATTRIBUTES_FILE).read_text().splitlines()
    assert rows[0].split(",") == list(ts.ATTRIBUTE_COLUMNS) and len(rows) == 1 + len(info["synthetic_tokens"])


def test_export_refuses_foreign_follow_ups_and_writes_none_when_asked(two_stage_export, tmp_path):
    out, summary, sensor_config = two_stage_export
    folder = tmp_path / ts.SYNTHETIC_ROOT / ts.SCENES_FOLDER
    folder.mkdir(parents=True)
    (folder / "0123456789abcdef0.pkl").write_bytes(pickle.dumps({}))
    with pytest.raises(ValueError, match="0123456789abcdef0.pkl"):
        ox.export_openscene(str(tmp_path), WORLD, 0, {"train": 1, "test": 2}, sensor_config, progress=False)
    plain = tmp_path / "plain"
    counts = {"train": 1, "test": 2}
    plain_summary = ox.export_openscene(str(plain), WORLD, 0, counts, None, progress=False, two_stage=False)
    assert "two_stage" not in plain_summary and not (plain / ts.SYNTHETIC_ROOT).exists()
    assert not (plain / ts.HYDRA_CONFIG_FOLDER).exists()
    # the logs are the same with or without the second stage (its longer simulation does not change them)
    for name in summary["test_logs"]:
        ours = pickle.load(open(out / "navsim_logs" / ox.TEST_SPLIT / f"{name}.pkl", "rb"))
        theirs = pickle.load(open(plain / "navsim_logs" / ox.TEST_SPLIT / f"{name}.pkl", "rb"))
        assert [f["token"] for f in ours] == [f["token"] for f in theirs]
        for a, b in zip(ours, theirs):
            np.testing.assert_array_equal(a["ego2global_translation"], b["ego2global_translation"])
            np.testing.assert_array_equal(a["anns"]["gt_boxes"], b["anns"]["gt_boxes"])
            assert a["roadblock_ids"] == b["roadblock_ids"]
