"""The synthetic world: determinism, splits, NAVSIM shapes, map API and the rule-based expert."""

from __future__ import annotations

import pickle

import numpy as np
import pytest
from shapely.geometry import Polygon

from cophy_agent import navsim_api as nav
from cophy_agent.config import SCENARIO_FAMILIES, SyntheticWorldConfig
from cophy_agent.geometry import box_corners, global_to_local
from cophy_agent.synthetic.paths import Path
from cophy_agent.synthetic.scenarios import MAX_YAW_RATE, build_scenario
from cophy_agent.synthetic.world import (
    SyntheticSceneLoader,
    generate_record,
    record_to_scene,
    scene_rng,
    scene_token_of,
)

from .conftest import agent_sensors


def test_identical_seeds_give_identical_scenes(world_cfg):
    a = generate_record(world_cfg, 3, "val", 11)
    b = generate_record(world_cfg, 3, "val", 11)
    assert pickle.dumps(a) == pickle.dumps(b)
    c = generate_record(world_cfg, 4, "val", 11)
    assert a.token != c.token and not np.allclose(a.ego_poses, c.ego_poses)


def test_splits_never_share_scenes(world_cfg):
    tokens = {s: {generate_record(world_cfg, 0, s, i).token for i in range(5)} for s in ("train", "val", "test")}
    assert not (tokens["train"] & tokens["val"]) and not (tokens["train"] & tokens["test"])
    assert scene_token_of(world_cfg, 0, "test", 2) == generate_record(world_cfg, 0, "test", 2).token
    with pytest.raises(ValueError, match="unknown split"):
        generate_record(world_cfg, 0, "holdout", 0)


def test_scene_has_navsim_shapes(world_cfg, family_records, cfg):
    record = family_records["green_light"]
    scene = record_to_scene(record, world_cfg, agent_sensors(cfg))
    assert len(scene.frames) == 14 and scene.scene_metadata.num_history_frames == 4
    assert scene.scene_metadata.initial_token == scene.frames[3].token == record.token
    assert scene.get_future_trajectory(8).poses.shape == (8, 3)
    agent_input = scene.get_agent_input()
    assert len(agent_input.ego_statuses) == 4
    np.testing.assert_allclose(agent_input.ego_statuses[-1].ego_pose, 0.0, atol=1e-5)
    assert agent_input.ego_statuses[0].ego_pose[0] < 0  # history lies behind the ego
    cam = scene.frames[3].cameras.cam_f0
    assert cam.image.shape == (135, 240, 3) and cam.image.dtype == np.uint8
    assert cam.intrinsics.shape == (3, 3) and cam.sensor2lidar_rotation.shape == (3, 3)
    assert scene.frames[3].cameras.cam_b0.image is None  # not asked for: not rendered
    assert scene.frames[2].cameras.cam_f0.image is None  # only the current frame was asked for
    pc = scene.frames[3].lidar.lidar_pc
    assert pc.shape[0] == 6 and pc.shape[1] > 1000
    ann = scene.frames[3].annotations
    assert ann.boxes.shape[1] == 7 and len(ann.names) == len(ann.boxes)
    assert set(ann.names) <= {"vehicle", "pedestrian", "traffic_cone", "barrier", "generic_object"}
    lights = scene.frames[3].traffic_lights
    assert lights and all(isinstance(cid, str) and isinstance(red, bool) for cid, red in lights)


def test_map_api_answers_like_nuplan(world_cfg, family_records):
    record = family_records["turn"]
    scene = record_to_scene(record, world_cfg)
    ego = scene.frames[3].ego_status.ego_pose
    L = nav.SemanticMapLayer
    layers = [L.LANE, L.LANE_CONNECTOR, L.INTERSECTION, L.WALKWAYS, L.CROSSWALK, L.STOP_LINE, L.CARPARK_AREA]
    objs = scene.map_api.get_proximal_map_objects(nav.Point2D(ego[0], ego[1]), 60.0, layers)
    assert set(objs) == set(layers)
    for layer in (L.LANE, L.LANE_CONNECTOR, L.INTERSECTION, L.WALKWAYS, L.CROSSWALK, L.STOP_LINE):
        assert objs[layer], layer
    assert objs[L.CARPARK_AREA] == []
    connector = objs[L.LANE_CONNECTOR][0]
    assert connector.baseline_path.linestring.length > 5.0 and connector.polygon.area > 10.0
    assert scene.map_api.get_map_object(connector.id, L.LANE_CONNECTOR) is connector
    # the traffic lights name real lane connectors
    cid = scene.frames[3].traffic_lights[0][0]
    assert scene.map_api.get_map_object(cid, L.LANE_CONNECTOR) is not None
    far = scene.map_api.get_proximal_map_objects(nav.Point2D(ego[0] + 1e5, ego[1]), 10.0, [L.LANE])
    assert far[L.LANE] == []
    with pytest.raises(ValueError, match="DRIVABLE_AREA"):
        scene.map_api.get_proximal_map_objects(nav.Point2D(ego[0], ego[1]), 10.0, [L.DRIVABLE_AREA])


def _future(world_cfg, record):
    return record_to_scene(record, world_cfg).get_future_trajectory(8).poses


def test_expert_stops_before_the_line_on_red(world_cfg):
    stopped = 0
    for i in range(8):
        record = generate_record(world_cfg, 1, "train", i, family="red_light")
        route = Path(record.route)
        heading = record.ego_poses[:, 2]
        front = record.ego_poses[:, :2] + world_cfg.ego_front * np.stack([np.cos(heading), np.sin(heading)], -1)
        s_front = np.array([route.project(p) for p in front])
        gap = record.facts["stop_s"] - s_front  # (F,) metres from the front bumper to the stop line
        assert np.all(gap > -0.05), f"scene {i}: the ego crosses the stop line on red (gap {gap.min():.2f} m)"
        assert np.all(np.diff(s_front) >= -1e-6)  # never reverses
        final_speed = record.ego_velocity[-1, 0]
        needed = final_speed**2 / (2.0 * max(gap[-1], 1e-3))  # deceleration still needed to stop at the line
        assert needed <= world_cfg.comfort_decel, f"scene {i}: {final_speed:.2f} m/s {gap[-1]:.2f} m before the line"
        stopped += final_speed < 0.5
    assert stopped >= 4  # most scenes reach a standstill at the line within 5 s


def test_expert_goes_on_green_and_follows_the_command(world_cfg):
    record = generate_record(world_cfg, 2, "train", 0, family="green_light")
    assert record.ego_velocity[record.current_index + 8, 0] > 3.0
    seen = set()
    for i in range(30):
        record = generate_record(world_cfg, 2, "train", i, family="turn")
        end = _future(world_cfg, record)[-1]
        one_hot = record.driving_command
        assert one_hot.sum() == 1.0
        # the turn is under way 4 s ahead (taken within max_lateral_accel and MAX_YAW_RATE, a tight right turn at
        # 2 to 3 m/s may still be in the junction; its heading has turned by then)
        if record.command == "left":
            assert end[1] > 1.0 and end[2] > 0.3, end
        elif record.command == "right":
            assert end[1] < -1.0 and end[2] < -0.3, end
        else:
            assert abs(end[1]) < 1.5 and abs(end[2]) < 0.2, end
        seen.add(record.command)
    assert seen == {"left", "straight", "right"}


def test_expert_keeps_its_curve_limits_and_stops_within_nuplans_comfort_bound(world_cfg):
    """Curves and turns within ``max_lateral_accel`` and ``MAX_YAW_RATE``; stops at crosswalks and red lights (no
    vehicle waiting at the line) braking no harder than nuPlan's comfort bound, 4.05 m/s^2.  IDM alone took junction
    turns at twice ``max_lateral_accel`` (NAVSIM's tracker then left the road with the logged human) and braked
    at up to 4.4 m/s^2 when it first met an occupied crosswalk (NAVSIM's history comfort failed the human)."""
    for seed in range(3):
        for index in range(6):
            for family in ("lane_follow_curve", "static_obstacle", "turn", "pedestrian_crossing", "red_light"):
                sc = build_scenario(family, world_cfg, scene_rng(seed, "test", index))
                kappa = np.abs(sc.route.curvature(sc.ego_s, ds=2.0))  # (T,) as the expert's speed limits see it
                where = f"{family}, seed {seed}, scene {index}"
                assert np.max(sc.ego_v**2 * kappa) <= 1.1 * world_cfg.max_lateral_accel, where
                assert np.max(sc.ego_v * kappa) <= 1.1 * MAX_YAW_RATE, where
                if family in ("pedestrian_crossing", "red_light") and not sc.facts.get("waiting_lead"):
                    assert np.min(sc.ego_a) > -4.05, where


def test_expert_yields_brakes_and_changes_lanes(world_cfg):
    ped = generate_record(world_cfg, 5, "train", 1, family="pedestrian_crossing")
    if ped.facts["occupied_t0"]:
        assert ped.ego_velocity[-1, 0] < ped.ego_velocity[ped.current_index, 0]
    brake = generate_record(world_cfg, 5, "train", 2, family="car_follow_braking")
    assert brake.ego_velocity[-1, 0] < brake.ego_velocity[0, 0] - 1.0
    for i in range(4):
        lane = generate_record(world_cfg, 5, "train", i, family="static_obstacle")
        obstacles = [k for k, n in enumerate(lane.actor_names) if n in ("traffic_cone", "barrier", "generic_object")]
        assert obstacles
        ego_boxes = [
            _footprint(p, world_cfg.ego_rear_axle_to_center, world_cfg.ego_length, world_cfg.ego_width)
            for p in lane.ego_poses
        ]
        for k in obstacles:
            length, width, _ = lane.actor_sizes[k]
            obstacle = _footprint(lane.actor_poses[k, 0], 0.0, length, width)
            assert not any(box.intersects(obstacle) for box in ego_boxes), f"scene {i} hits obstacle {k}"
            # at the end the ego is beside the obstacle, to its left, by about a lane
            side = global_to_local(lane.ego_poses[-1][None], lane.actor_poses[k, 0])[0]
            assert side[1] > width / 2 + world_cfg.ego_width / 2, f"scene {i}: not left of obstacle {k}"


def _footprint(pose, forward_offset, length, width):
    c, s = np.cos(pose[2]), np.sin(pose[2])
    corners = box_corners(pose[0] + c * forward_offset, pose[1] + s * forward_offset, pose[2], length, width)[0]
    return Polygon(corners)


def test_descriptions_say_what_happens(family_records):
    assert "red" in family_records["red_light"].description
    assert "green" in family_records["green_light"].description
    assert "crossing" in family_records["pedestrian_crossing"].description
    assert "change lanes to the left" in family_records["static_obstacle"].description
    assert "braking" in family_records["car_follow_braking"].description
    turn = family_records["turn"]
    assert {"left": "turn left", "right": "turn right", "straight": "go straight"}[turn.command] in turn.description
    assert {r.family for r in family_records.values()} == set(SCENARIO_FAMILIES)


def test_loader_offers_navsim_scene_loader_interface(world_cfg, cfg):
    loader = SyntheticSceneLoader(world_cfg, 0, "test", 3, agent_sensors(cfg))
    assert len(loader) == 3 and len(loader.tokens) == 3
    token = loader.tokens[1]
    assert loader.get_scene_from_token(token).scene_metadata.initial_token == token
    assert len(loader.get_agent_input_from_token(token).ego_statuses) == 4
    assert sum(len(v) for v in loader.get_tokens_list_per_log().values()) == 3
    with pytest.raises(KeyError, match="not in this loader"):
        loader.get_scene_from_token("nope")


def test_world_config_rejects_bad_values():
    with pytest.raises(ValueError, match="camera_hw"):
        SyntheticWorldConfig(camera_hw=(0, 10))
    with pytest.raises(ValueError, match="unknown scenario families"):
        SyntheticWorldConfig(family_weights={"drift": 1.0})
