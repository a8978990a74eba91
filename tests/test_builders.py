"""Feature and target builders: shapes, dtypes, pixel placement, future maps, errors."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
import torch

from cophy_agent import navsim_api as nav
from cophy_agent.config import SCENARIO_FAMILIES, CoPhyConfig
from cophy_agent.data.bev import BEVRasterizer
from cophy_agent.data.features import CoPhyFeatureBuilder
from cophy_agent.data.targets import CoPhyTargetBuilder
from cophy_agent.geometry import local_to_global
from cophy_agent.synthetic.world import record_to_scene

from .conftest import agent_sensors, empty_cameras, lane_element, make_scene, square

EGO = np.array([100.0, 50.0, np.pi / 2])  # global pose of the current frame: facing global +y


def _poses(step=5.0, n=14, current=3):
    """Global ego poses driving straight along EGO's heading, ``step`` metres per frame."""
    local = np.array([[(f - current) * step, 0.0, 0.0] for f in range(n)])
    return local_to_global(local, EGO)


DEFAULT = CoPhyConfig()


def _rc(x, y, cfg=DEFAULT):
    """BEV (row, col) of ego-frame point (x, y)."""
    return int(x / cfg.bev_pixel_size), int(y / cfg.bev_pixel_size + cfg.bev_pixel_width / 2)


def test_builders_give_documented_shapes_for_every_family(world_cfg, family_records, cfg):
    fb, tb = CoPhyFeatureBuilder(cfg), CoPhyTargetBuilder(cfg)
    for family in SCENARIO_FAMILIES:
        scene = record_to_scene(family_records[family], world_cfg, agent_sensors(cfg))
        f = fb.compute_features(scene.get_agent_input())
        assert f["camera_feature"].shape == (3, 256, 1024) and f["camera_feature"].dtype == torch.float32
        assert 0.0 <= float(f["camera_feature"].min()) and float(f["camera_feature"].max()) <= 1.0
        assert f["lidar_feature"].shape == (1, 256, 256) and f["lidar_feature"].dtype == torch.float32
        assert float(f["lidar_feature"].max()) <= 1.0 and float(f["lidar_feature"].sum()) > 0
        assert f["status_feature"].shape == (8,) and f["status_feature"].dtype == torch.float32
        t = tb.compute_targets(scene)
        assert t["trajectory"].shape == (8, 3) and t["trajectory"].dtype == torch.float32
        assert t["bev_semantic_map"].shape == (128, 256) and t["bev_semantic_map"].dtype == torch.uint8
        assert t["future_bev_semantic_maps"].shape == (2, 128, 256)
        assert t["agent_states"].shape == (30, 5) and t["agent_labels"].dtype == torch.bool
        assert t["future_agent_states"].shape == (2, 30, 5)
        assert int(t["bev_semantic_map"].max()) <= 7 and t["token"] == scene.scene_metadata.initial_token
        assert (t["bev_semantic_map"] == 1).any() and (t["bev_semantic_map"] == 7).any(), family
        assert not (t["future_bev_semantic_maps"] == 7).any()  # the ego box is drawn per candidate later


def test_box_lands_on_the_right_pixels_and_heading_rotates_it(cfg):
    tb = CoPhyTargetBuilder(cfg)
    poses = _poses()
    no_boxes = [np.zeros((0, 7))] * 14

    def bev(heading):
        boxes = list(no_boxes)
        boxes[3] = np.array([[10.0, -4.0, 0.8, 4.0, 2.0, 1.6, heading]])
        names = [[]] * 14
        names = [n if f != 3 else ["vehicle"] for f, n in enumerate(names)]
        return tb.compute_targets(make_scene(poses, boxes, names))["bev_semantic_map"].numpy()

    along_x, along_y = bev(0.0), bev(np.pi / 2)
    vehicle = cfg.bev_class_ids["vehicle"]
    assert along_x[_rc(10.0, -4.0)] == vehicle and along_y[_rc(10.0, -4.0)] == vehicle
    assert along_x[_rc(8.3, -4.0)] == vehicle and along_y[_rc(8.3, -4.0)] != vehicle  # 1.7 m behind the centre
    assert along_y[_rc(10.0, -5.7)] == vehicle and along_x[_rc(10.0, -5.7)] != vehicle  # 1.7 m to the right
    assert along_x[_rc(10.0, 0.0)] != vehicle
    # the footprint covers length x width / pixel area, up to rasterisation at the border
    assert abs((along_x == vehicle).sum() - 4.0 * 2.0 / 0.25**2) < 40


def test_map_polygon_and_centerline_land_in_the_ego_frame(cfg):
    # local (x=20, y=10) of EGO is global (90, 70): x_g = 100 - y_l, y_g = 50 + x_l
    lane = lane_element("1", square(90.0, 70.0, 2.0), centerline=[[90.0, 60.0], [90.0, 80.0]])
    names = [[]] * 14
    scene = make_scene(_poses(), [np.zeros((0, 7))] * 14, names, elements=[lane])
    t = CoPhyTargetBuilder(cfg).compute_targets(scene)
    sem = t["bev_semantic_map"].numpy()
    ids = cfg.bev_class_ids
    assert sem[_rc(20.0, 9.0)] == ids["road"]  # inside the square, off the centreline
    assert sem[_rc(20.0, 10.0)] == ids["centerline"]  # local y=10 is the centreline x_g = 90
    assert sem[_rc(20.0, 13.0)] == ids["background"]
    assert sem[_rc(20.0, -9.0)] == ids["background"]  # a sign error in y would put the lane here
    assert (t["future_bev_semantic_maps"][0].numpy()[sem == ids["road"]] == ids["road"]).all()  # static map unchanged


def test_future_maps_move_agents_as_their_annotations_say(cfg):
    poses = _poses(step=2.5)  # the ego moves 2.5 m per frame: +10 m at 2 s, +20 m at 4 s
    boxes = [np.zeros((0, 7))] * 14
    names = [[] for _ in range(14)]
    for f in range(14):
        boxes[f] = np.array([[5.0, 3.0, 0.5, 0.6, 0.6, 1.7, 0.0]])  # a pedestrian 5 m ahead of each frame's ego
        names[f] = ["pedestrian"]
    t = CoPhyTargetBuilder(cfg).compute_targets(make_scene(poses, boxes, names))
    ped = cfg.bev_class_ids["pedestrian"]
    now, fut = t["bev_semantic_map"].numpy(), t["future_bev_semantic_maps"].numpy()
    assert now[_rc(5.0, 3.0)] == ped and fut[0][_rc(5.0, 3.0)] != ped
    assert fut[0][_rc(15.0, 3.0)] == ped and fut[1][_rc(25.0, 3.0)] == ped
    np.testing.assert_allclose(t["future_agent_states"][1, 0, :2].numpy(), [25.0, 3.0], atol=1e-4)
    assert t["future_agent_labels"][:, 0].all()


def test_camera_feature_matches_transfuser_pixel_crops_at_openscene_size(cfg):
    rng = np.random.default_rng(0)
    images = {n: rng.integers(0, 256, (1080, 1920, 3), dtype=np.uint8) for n in ("cam_l0", "cam_f0", "cam_r0")}
    cams = empty_cameras()
    for n, img in images.items():
        setattr(cams, n, nav.Camera(image=img))
    ours = CoPhyFeatureBuilder(cfg).camera_feature(cams)
    stitched = np.concatenate(
        [images["cam_l0"][28:-28, 416:-416], images["cam_f0"][28:-28], images["cam_r0"][28:-28, 416:-416]], axis=1
    )
    expected = cv2.resize(stitched, (1024, 256)).transpose(2, 0, 1) / 255.0
    np.testing.assert_allclose(ours.numpy(), expected, atol=1e-6)


def test_lidar_histogram_bins_points_like_transfuser(cfg):
    pc = np.zeros((6, 4), np.float32)
    pc[:3, 0] = [10.1, -5.1, 1.0]
    pc[:3, 1] = [10.1, -5.1, 1.5]
    pc[:3, 2] = [10.1, -5.1, 0.1]  # ground: below the split height
    pc[:3, 3] = [50.0, 0.0, 1.0]  # outside +-32 m
    hist = CoPhyFeatureBuilder(cfg).lidar_feature(nav.Lidar(pc)).numpy()[0]
    row, col = int((10.1 + 32) * 4), int((-5.1 + 32) * 4)
    assert hist[row, col] == pytest.approx(2 / 5)
    assert hist.sum() == pytest.approx(2 / 5)


def _agent_input(cams=None, lidar=None, status=None):
    status = status or nav.EgoStatus(np.zeros(3), np.array([3.0, 0.0]), np.zeros(2), np.array([0, 1, 0, 0]))
    return nav.AgentInput([status] * 4, [cams or empty_cameras()] * 4, [lidar or nav.Lidar()] * 4)


def test_bad_inputs_raise_clear_errors(cfg):
    fb = CoPhyFeatureBuilder(cfg)
    with pytest.raises(ValueError, match="cam_l0 .*no image.*use_camera=False"):
        fb.compute_features(_agent_input())
    lidar_only = CoPhyFeatureBuilder(cfg.replace(use_camera=False))
    with pytest.raises(ValueError, match="lidar_pc .*not loaded"):
        lidar_only.compute_features(_agent_input())
    bad = np.zeros((6, 10), np.float32)
    bad[0, 3] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        lidar_only.compute_features(_agent_input(lidar=nav.Lidar(bad)))
    with pytest.raises(ValueError, match=r"\(6, n\)"):
        lidar_only.compute_features(_agent_input(lidar=nav.Lidar(np.zeros((3, 10), np.float32))))
    with pytest.raises(ValueError, match="empty"):
        lidar_only.compute_features(_agent_input(lidar=nav.Lidar(np.zeros((6, 0), np.float32))))
    cams = empty_cameras()
    for n in cfg.stitched_cameras:
        setattr(cams, n, nav.Camera(image=np.zeros((100, 200), np.uint8)))
    with pytest.raises(ValueError, match=r"\(H, W, 3\) uint8"):
        CoPhyFeatureBuilder(cfg.replace(use_lidar=False)).compute_features(_agent_input(cams=cams))
    status = nav.EgoStatus(np.zeros(3), np.array([3.0]), np.zeros(2), np.array([0, 1, 0, 0]))
    with pytest.raises(ValueError, match="ego_velocity must have 2 values"):
        lidar_only.status_feature(status)
    short = make_scene(_poses(n=8), [np.zeros((0, 7))] * 8, [[]] * 8)
    with pytest.raises(ValueError, match="frames"):
        CoPhyTargetBuilder(cfg).compute_targets(short)
    with pytest.raises(ValueError, match="at least one modality"):
        CoPhyConfig(use_camera=False, use_lidar=False)
    with pytest.raises(ValueError, match="wm_steps"):
        CoPhyConfig(wm_steps=3)


def test_a_modality_switched_off_is_not_built_nor_loaded(cfg):
    no_cam = cfg.replace(use_camera=False)
    pc = np.zeros((6, 5), np.float32)
    pc[2] = 1.0
    f = CoPhyFeatureBuilder(no_cam).compute_features(_agent_input(lidar=nav.Lidar(pc)))
    assert set(f) == {"status_feature", "lidar_feature"}
    sc = CoPhyFeatureBuilder(no_cam).sensor_config()
    assert sc.get_sensors_at_iteration(3) == ["lidar_pc"]
    assert CoPhyFeatureBuilder(cfg).sensor_config().get_sensors_at_iteration(3) == [
        "cam_f0",
        "cam_l0",
        "cam_r0",
        "lidar_pc",
    ]
    assert CoPhyFeatureBuilder(cfg).sensor_config().get_sensors_at_iteration(2) == []


def test_rasterizer_ego_box_sits_ahead_of_the_rear_axle(cfg):
    r = BEVRasterizer(cfg)
    sem = r.draw_ego(np.zeros((128, 256), np.uint8), np.zeros(3))
    rows = np.where((sem == cfg.bev_class_ids["ego"]).any(axis=1))[0]
    front = cfg.ego_rear_axle_to_center + cfg.ego_length / 2
    assert rows.min() == 0 and abs(rows.max() * cfg.bev_pixel_size - front) <= cfg.bev_pixel_size


def test_an_older_lidar_sweep_is_moved_into_the_current_ego_frame(cfg):
    """A wall point seen 0.5 s ago from 5 m back and turned by 0.1 rad lands where the current sweep sees it."""
    two = cfg.replace(use_camera=False, lidar_history_frames=2)
    wall = np.array([20.1, 3.1])  # the current ego frame (inside a pixel, off its edges)
    prev_pose = np.array([-5.0, 0.4, 0.1])  # the previous frame's ego pose, in the current frame (NAVSIM's local)
    c, s = np.cos(prev_pose[2]), np.sin(prev_pose[2])
    d = wall - prev_pose[:2]
    seen_before = np.array([c * d[0] + s * d[1], -s * d[0] + c * d[1]])  # the wall in the previous ego frame

    def sweep(xy):
        pc = np.zeros((6, 1), np.float32)
        pc[:3, 0] = [xy[0], xy[1], 1.0]
        return nav.Lidar(pc)

    def status(pose):
        return nav.EgoStatus(np.asarray(pose, float), np.array([10.0, 0.0]), np.zeros(2), np.array([0, 1, 0, 0]))

    poses = [prev_pose - [5, 0, 0], prev_pose - [2.5, 0, 0], prev_pose, np.zeros(3)]
    lidars = [nav.Lidar(), nav.Lidar(), sweep(seen_before), sweep(wall)]
    f = CoPhyFeatureBuilder(two).compute_features(nav.AgentInput([status(p) for p in poses], [None] * 4, lidars))
    hist = f["lidar_feature"].numpy()
    assert hist.shape == (2, 256, 256)
    row, col = int((wall[0] + 32) * 4), int((wall[1] + 32) * 4)
    assert hist[0, row, col] > 0 and hist[1, row, col] > 0 and hist.sum() == pytest.approx(2 / 5)
    # the same poses taken as global ones with the current frame elsewhere give the same histogram
    origin = np.array([100.0, -40.0, 0.7])
    shifted = [status(local_to_global(p, origin)) for p in poses]
    g = CoPhyFeatureBuilder(two).compute_features(nav.AgentInput(shifted, [None] * 4, lidars))
    np.testing.assert_array_equal(g["lidar_feature"].numpy(), hist)
    # it loads both sweeps, and a missing one is named
    assert CoPhyFeatureBuilder(two).sensor_config().get_sensors_at_iteration(2) == ["lidar_pc"]
    with pytest.raises(ValueError, match="1 back"):
        CoPhyFeatureBuilder(two).compute_features(
            nav.AgentInput([status(p) for p in poses], [None] * 4, [nav.Lidar()] * 3 + [sweep(wall)])
        )
    with pytest.raises(ValueError, match="lidar_history_frames must be 1..num_history_frames"):
        cfg.replace(lidar_history_frames=5)


def test_feature_name_carries_the_lidar_sweeps():
    """NAVSIM keys its feature cache by the builder's name: one-sweep features must not be read as two-sweep ones."""
    one = CoPhyFeatureBuilder(CoPhyConfig()).get_unique_name()
    two = CoPhyFeatureBuilder(CoPhyConfig(lidar_history_frames=2)).get_unique_name()
    assert one == "cophy_feature" and two == "cophy_feature_L2"
