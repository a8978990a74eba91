"""Tests of the synthetic camera / LiDAR renderers (cophy_agent.synthetic.sensors)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from cophy_agent.config import SyntheticWorldConfig
from cophy_agent.synthetic.sensors import (
    CAMERA_NAMES,
    CAMERA_YAWS_DEG,
    CLASS_COLORS,
    FACE_SHADES,
    LIDAR_INTENSITIES,
    MATERIAL_COLORS,
    TRAFFIC_LIGHT_LAMP_HEIGHT,
    VEHICLE_COLORS,
    GroundLine,
    GroundPolygon,
    SensorScene,
    camera_rig,
    render_camera,
    render_lidar,
)

HW = (135, 240)


@pytest.fixture(scope="module")
def cfg() -> SyntheticWorldConfig:
    return SyntheticWorldConfig(camera_hw=HW, lidar_azimuth_steps=256)


@pytest.fixture(scope="module")
def rig(cfg):
    return camera_rig(cfg)


def project(spec, point) -> tuple[float, float, float]:
    """Independent pinhole projection of an ego point: (u, v, depth)."""
    p_cam = spec.sensor2lidar_rotation.T @ (np.asarray(point, dtype=np.float64) - spec.sensor2lidar_translation)
    uvw = spec.intrinsics @ p_cam
    return uvw[0] / uvw[2], uvw[1] / uvw[2], p_cam[2]


def pixel(spec, point) -> tuple[int, int]:
    """(row, col) of the pixel an ego point projects into."""
    u, v, depth = project(spec, point)
    assert depth > 0
    return math.floor(v), math.floor(u)


def road(x0: float = -50.0, x1: float = 100.0, half_width: float = 5.0) -> GroundPolygon:
    return GroundPolygon(np.array([[x0, -half_width], [x1, -half_width], [x1, half_width], [x0, half_width]]), "road")


def vehicle(x: float, y: float = 0.0, length: float = 4.5, width: float = 1.9, height: float = 1.5) -> list[float]:
    return [x, y, 0.5 * height, length, width, height, 0.0]


def shaded(color, shade: float) -> tuple[int, int, int]:
    return tuple(round(c * shade) for c in color)


# ---------------------------------------------------------------------------------------------- rig


def test_rig_has_eight_orthonormal_right_handed_cameras(rig, cfg):
    assert tuple(rig) == CAMERA_NAMES
    for name, spec in rig.items():
        rot = spec.sensor2lidar_rotation
        assert rot.shape == (3, 3)
        np.testing.assert_allclose(rot.T @ rot, np.eye(3), atol=1e-12)
        assert np.linalg.det(rot) == pytest.approx(1.0)
        yaw = math.radians(CAMERA_YAWS_DEG[name])
        np.testing.assert_allclose(rot[:, 2], [math.cos(yaw), math.sin(yaw), 0.0], atol=1e-12)
        np.testing.assert_allclose(rot[:, 1], [0.0, 0.0, -1.0], atol=1e-12)  # image y points down
        assert spec.sensor2lidar_translation[2] == pytest.approx(cfg.camera_mount_height)
        assert spec.intrinsics[0, 0] == pytest.approx(cfg.camera_focal)
        assert spec.intrinsics[1, 1] == pytest.approx(cfg.camera_focal)
        np.testing.assert_allclose(spec.intrinsics[:2, 2], [HW[1] / 2, HW[0] / 2])
        np.testing.assert_array_equal(spec.distortion, np.zeros(5))
    front = rig["cam_f0"]
    np.testing.assert_allclose(front.sensor2lidar_rotation[:, 2], [1.0, 0.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(front.sensor2lidar_translation, [cfg.camera_mount_x, 0.0, cfg.camera_mount_height])
    assert rig["cam_b0"].sensor2lidar_translation[0] < cfg.camera_mount_x


def test_rig_projection_geometry(rig):
    front = rig["cam_f0"]
    cx, cy = HW[1] / 2, HW[0] / 2
    u, v, depth = project(front, [10.0, 0.0, 0.0])
    assert depth > 0
    assert u == pytest.approx(cx)
    assert v > cy + 5  # ground ahead is below the horizon
    u_left, v_left, _ = project(front, [10.0, 3.0, 0.0])
    assert u_left < cx - 5  # +y (left) is left in the image
    assert v_left == pytest.approx(v)
    # Every camera sees a point 10 m along its yaw at its image centre, and ground points below it.
    for name, spec in rig.items():
        yaw = math.radians(CAMERA_YAWS_DEG[name])
        ahead = spec.sensor2lidar_translation + 10.0 * np.array([math.cos(yaw), math.sin(yaw), 0.0])
        u_c, v_c, depth_c = project(spec, ahead)
        assert depth_c == pytest.approx(10.0)
        assert (u_c, v_c) == pytest.approx((cx, cy))
        assert project(spec, [ahead[0], ahead[1], 0.0])[1] > cy + 5


# ---------------------------------------------------------------------------------------------- camera


def test_render_camera_shape_and_background(rig, cfg):
    img = render_camera(SensorScene(), rig["cam_f0"], cfg)
    assert img.shape == (HW[0], HW[1], 3)
    assert img.dtype == np.uint8
    top, bottom = img[2, HW[1] // 2].astype(int), img[-2, HW[1] // 2].astype(int)
    assert top[2] > top[0]  # sky is blue at the top
    assert bottom[1] > bottom[2]  # terrain is green at the bottom
    assert not np.array_equal(img[0], img[HW[0] // 2 - 1])  # sky is a gradient


def test_road_polygon_under_the_car_is_clipped_and_rendered(rig, cfg):
    front = rig["cam_f0"]
    empty = render_camera(SensorScene(), front, cfg)
    img = render_camera(SensorScene(ground=[road()]), front, cfg)
    assert tuple(img[-1, HW[1] // 2]) == MATERIAL_COLORS["road"]
    assert tuple(empty[-1, HW[1] // 2]) != MATERIAL_COLORS["road"]
    # Far ahead the road's edges land where its corners project (the clipped polygon keeps its shape).
    row, _ = pixel(front, [40.0, 0.0, 0.0])
    v_row = row + 0.5
    road_cols = np.flatnonzero(np.all(img[row] == MATERIAL_COLORS["road"], axis=1))
    depth = front.intrinsics[1, 1] * front.sensor2lidar_translation[2] / (v_row - HW[0] / 2)
    x_row = front.sensor2lidar_translation[0] + depth
    u_left, _, _ = project(front, [x_row, 5.0, 0.0])
    u_right, _, _ = project(front, [x_row, -5.0, 0.0])
    assert abs(road_cols.min() - u_left) <= 1.5
    assert abs(road_cols.max() + 1 - u_right) <= 1.5
    assert len(road_cols) == road_cols.max() - road_cols.min() + 1
    # Only-behind geometry draws nothing in the front camera; the back camera sees it.
    behind = SensorScene(ground=[road(-50.0, -2.0)])
    np.testing.assert_array_equal(render_camera(behind, front, cfg), empty)
    back = render_camera(behind, rig["cam_b0"], cfg)
    assert tuple(back[-1, HW[1] // 2]) == MATERIAL_COLORS["road"]


def test_ground_polygons_paint_in_list_order(rig, cfg):
    front = rig["cam_f0"]
    walk = GroundPolygon(np.array([[5.0, -2.0], [30.0, -2.0], [30.0, 2.0], [5.0, 2.0]]), "walkway")
    row, col = pixel(front, [12.0, 0.0, 0.0])
    over = render_camera(SensorScene(ground=[road(), walk]), front, cfg)
    under = render_camera(SensorScene(ground=[walk, road()]), front, cfg)
    assert tuple(over[row, col]) == MATERIAL_COLORS["walkway"]
    assert tuple(under[row, col]) == MATERIAL_COLORS["road"]


def test_lines_shrink_with_distance_and_dash(rig, cfg):
    front = rig["cam_f0"]
    mark = MATERIAL_COLORS["lane_mark"]
    solid = SensorScene(ground=[road()], lines=[GroundLine(np.array([[-50.0, 0.0], [100.0, 0.0]]), "lane_mark", 0.3)])
    img = render_camera(solid, front, cfg)
    row_near, _ = pixel(front, [7.0, 0.0, 0.0])
    row_far, _ = pixel(front, [25.0, 0.0, 0.0])
    width_near = int(np.all(img[row_near] == mark, axis=1).sum())
    width_far = int(np.all(img[row_far] == mark, axis=1).sum())
    assert width_near > width_far >= 1
    dashed = SensorScene(
        ground=[road()], lines=[GroundLine(np.array([[-50.0, 0.0], [100.0, 0.0]]), "lane_mark", 0.3, dashed=True)]
    )
    img_d = render_camera(dashed, front, cfg)
    # Ground rows between 8 m and 23 m ahead cover 15 m: both paint and gaps must appear on the line.
    rows = range(pixel(front, [23.0, 0.0, 0.0])[0], pixel(front, [8.0, 0.0, 0.0])[0])
    painted = [bool(np.all(img_d[r, HW[1] // 2] == mark)) for r in rows]
    assert any(painted) and not all(painted)
    assert np.all(img[list(rows), HW[1] // 2] == mark)


def test_vehicle_box_visible_in_front_not_in_back(rig, cfg):
    front, back = rig["cam_f0"], rig["cam_b0"]
    base = SensorScene(ground=[road()])
    with_box = SensorScene(ground=[road()], boxes=np.array([vehicle(10.0)]), box_names=["vehicle"])
    row, col = pixel(front, [10.0, 0.0, 0.75])
    img0, img1 = render_camera(base, front, cfg), render_camera(with_box, front, cfg)
    assert not np.array_equal(img0[row, col], img1[row, col])
    allowed = {shaded(c, s) for c in VEHICLE_COLORS for s in FACE_SHADES}
    assert tuple(int(x) for x in img1[row, col]) in allowed
    # The rear face (-x, facing the camera) is what the centre ray hits.
    assert tuple(int(x) for x in img1[row, col]) in {shaded(c, FACE_SHADES[1]) for c in VEHICLE_COLORS}
    np.testing.assert_array_equal(render_camera(base, back, cfg), render_camera(with_box, back, cfg))


def test_near_box_occludes_far_box(rig, cfg):
    front = rig["cam_f0"]
    boxes = np.array([vehicle(20.0), [10.0, 0.0, 0.75, 0.6, 2.5, 1.5, 0.0]])
    scene = SensorScene(ground=[road()], boxes=boxes, box_names=["vehicle", "barrier"])
    row, col = pixel(front, [20.0 - 2.25, 0.0, 0.75])  # centre of the far box's rear face
    img = render_camera(scene, front, cfg)
    assert tuple(int(x) for x in img[row, col]) == shaded(CLASS_COLORS["barrier"], FACE_SHADES[1])
    far_only = render_camera(SensorScene(ground=[road()], boxes=boxes[:1], box_names=["vehicle"]), front, cfg)
    assert not np.array_equal(far_only[row, col], img[row, col])


def test_box_reaching_behind_camera_is_clipped(rig, cfg):
    front = rig["cam_f0"]
    # A long truck alongside the ego, from 6 m behind to 10 m ahead.
    truck = np.array([[2.0, 3.2, 1.5, 16.0, 2.5, 3.0, 0.0]])
    img = render_camera(SensorScene(ground=[road()], boxes=truck, box_names=["vehicle"]), front, cfg)
    allowed = {shaded(c, s) for c in VEHICLE_COLORS for s in FACE_SHADES}
    left_half = img[:, : HW[1] // 2].reshape(-1, 3)
    n_vehicle = sum(tuple(int(x) for x in p) in allowed for p in left_half[::7])
    assert n_vehicle > 20
    right_half = img[:, HW[1] // 2 + 20 :].reshape(-1, 3)
    assert not any(tuple(int(x) for x in p) in allowed for p in right_half[::7])


@pytest.mark.parametrize("is_red", [True, False])
def test_traffic_light_colour(rig, cfg, is_red):
    front = rig["cam_f0"]
    scene = SensorScene(ground=[road()], traffic_lights=[(20.0, -3.0, is_red)])
    img = render_camera(scene, front, cfg).astype(int)
    row, col = pixel(front, [20.0, -3.0, TRAFFIC_LIGHT_LAMP_HEIGHT])
    window = img[row - 1 : row + 2, col - 1 : col + 2].reshape(-1, 3).mean(axis=0)
    r, g, b = window
    if is_red:
        assert r > 180 and r > 3 * g and r > 3 * b
    else:
        assert g > 180 and g > 3 * r and g > 2 * b
    # The pole below the lamp is grey, not lamp-coloured.
    pole_row, pole_col = pixel(front, [20.0, -3.0, 1.5])
    pr, pg, pb = img[pole_row, pole_col]
    assert max(pr, pg, pb) - min(pr, pg, pb) < 20


# ---------------------------------------------------------------------------------------------- lidar


def test_lidar_ground_only(cfg):
    pc = render_lidar(SensorScene(ground=[road()]), cfg)
    assert pc.dtype == np.float32
    assert pc.ndim == 2 and pc.shape[0] == 6 and pc.shape[1] > 0
    assert np.all(np.abs(pc[2]) < 0.05)
    rings = pc[4]
    assert rings.min() >= 0 and rings.max() <= cfg.lidar_num_rings - 1
    np.testing.assert_array_equal(rings, np.round(rings))
    np.testing.assert_array_equal(pc[5], 0.0)
    # Independent count: a downward ring reaches the ground within max range on every azimuth.
    elevations = np.radians(np.linspace(cfg.lidar_min_elevation_deg, cfg.lidar_max_elevation_deg, cfg.lidar_num_rings))
    down = elevations < 0
    ranges = cfg.lidar_mount_height / np.sin(-elevations[down])
    expected = int((ranges <= cfg.lidar_max_range).sum()) * cfg.lidar_azimuth_steps
    assert pc.shape[1] == expected
    origin = np.array([cfg.lidar_mount_x, 0.0, cfg.lidar_mount_height])
    assert np.linalg.norm(pc[:3].T - origin, axis=1).max() <= cfg.lidar_max_range + 1e-3


def test_lidar_box_hits_and_occlusion(cfg):
    length = 4.0
    box = np.array([[10.0, 0.0, 1.0, length, 2.0, 2.0, 0.0]])
    free = render_lidar(SensorScene(ground=[road()]), cfg)
    hit = render_lidar(SensorScene(ground=[road()], boxes=box, box_names=["vehicle"]), cfg)
    face = (np.abs(hit[0] - (10.0 - length / 2)) < 0.05) & (np.abs(hit[1]) < 1.0) & (hit[2] > 0.2) & (hit[2] < 2.0)
    assert face.sum() >= 5
    assert np.all(hit[3, face] == LIDAR_INTENSITIES["vehicle"])

    def shadow_ground(pc):
        return int(((np.abs(pc[2]) < 0.05) & (pc[0] > 12.5) & (pc[0] < 40.0) & (np.abs(pc[1]) < 0.5)).sum())

    assert shadow_ground(free) > 5
    assert shadow_ground(hit) == 0
    # No point lies inside the box.
    inside = (np.abs(hit[0] - 10.0) < length / 2 - 0.05) & (np.abs(hit[1]) < 0.95) & (hit[2] < 1.95)
    assert not inside.any()


def test_lidar_rotated_box_and_pole(cfg):
    box = np.array([[0.0, 8.0, 0.75, 4.0, 2.0, 1.5, math.pi / 2]])  # beside the ego, rotated 90 deg
    scene = SensorScene(boxes=box, box_names=["vehicle"], traffic_lights=[(8.0, -4.0, True)])
    pc = render_lidar(scene, cfg)
    # Rotated 90 deg, the box spans |x| <= 1, 6 <= y <= 10: its near face is at y = 6.
    side = (np.abs(pc[1] - 6.0) < 0.05) & (np.abs(pc[0]) < 1.0) & (pc[2] > 0.2)
    assert side.sum() >= 3
    pole = (np.hypot(pc[0] - 8.0, pc[1] + 4.0) < 0.2) & (pc[2] > 0.2)
    assert pole.sum() >= 1
    assert np.all(pc[3, pole] == LIDAR_INTENSITIES["traffic_light"])


def test_lidar_lane_marks_brighter_than_road(cfg):
    line = GroundLine(np.array([[-50.0, 2.0], [100.0, 2.0]]), "lane_mark", 0.3)
    pc = render_lidar(SensorScene(ground=[road()], lines=[line]), cfg)
    ground = np.abs(pc[2]) < 0.05
    on_mark = ground & (np.abs(pc[1] - 2.0) < 0.08) & (np.abs(pc[0]) < 40)
    on_road = ground & (np.abs(pc[1]) < 1.5) & (np.abs(pc[0]) < 40)
    off_road = ground & (np.abs(pc[1]) > 6.0)
    assert on_mark.sum() >= 3 and on_road.sum() >= 10 and off_road.sum() >= 10
    assert np.all(pc[3, on_mark] == LIDAR_INTENSITIES["lane_mark"])
    assert np.all(pc[3, on_road] == LIDAR_INTENSITIES["road"])
    assert np.all(pc[3, off_road] == LIDAR_INTENSITIES["none"])
    assert LIDAR_INTENSITIES["lane_mark"] > LIDAR_INTENSITIES["road"]


def test_lidar_is_deterministic_and_noise_is_seeded(cfg):
    scene = SensorScene(
        ground=[road()],
        boxes=np.array([vehicle(10.0), vehicle(-12.0, 3.5)]),
        box_names=["vehicle", "vehicle"],
        traffic_lights=[(15.0, 5.0, False)],
    )
    a, b = render_lidar(scene, cfg), render_lidar(scene, cfg)
    np.testing.assert_array_equal(a, b)
    n1 = render_lidar(scene, cfg, rng=np.random.default_rng(3))
    n2 = render_lidar(scene, cfg, rng=np.random.default_rng(3))
    np.testing.assert_array_equal(n1, n2)
    assert n1.shape == a.shape
    assert not np.array_equal(n1[:3], a[:3])
    assert np.abs(n1[:3] - a[:3]).max() < 0.2
    np.testing.assert_array_equal(n1[4:], a[4:])
    # Noise only moves points a few cm: materials change only right at polygon edges.
    assert np.mean(n1[3] != a[3]) < 0.01


# ---------------------------------------------------------------------------------------------- validation


def test_bad_boxes_shape():
    with pytest.raises(ValueError, match=r"boxes.*\(M, 7\)"):
        SensorScene(boxes=np.zeros((2, 6)), box_names=["vehicle", "vehicle"])


def test_box_names_length_mismatch():
    with pytest.raises(ValueError, match="box_names"):
        SensorScene(boxes=np.array([vehicle(10.0)]), box_names=[])


def test_unknown_box_name():
    with pytest.raises(ValueError, match="box_names"):
        SensorScene(boxes=np.array([vehicle(10.0)]), box_names=["spaceship"])


def test_polygon_too_few_points():
    with pytest.raises(ValueError, match="polygon"):
        GroundPolygon(np.array([[0.0, 0.0], [1.0, 0.0]]), "road")


def test_unknown_material():
    with pytest.raises(ValueError, match="material"):
        GroundPolygon(np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0]]), "lava")
    with pytest.raises(ValueError, match="material"):
        GroundLine(np.array([[0.0, 0.0], [1.0, 0.0]]), "road", 0.2)


@pytest.mark.parametrize(
    ("build", "field_name"),
    [
        (lambda: GroundPolygon(np.array([[0.0, 0.0], [1.0, np.nan], [1.0, 1.0]]), "road"), "polygon"),
        (lambda: GroundLine(np.array([[0.0, 0.0], [np.nan, 0.0]]), "lane_mark", 0.2), "points"),
        (lambda: SensorScene(boxes=np.array([[10.0, 0.0, np.nan, 4, 2, 1.5, 0]]), box_names=["vehicle"]), "boxes"),
        (lambda: SensorScene(traffic_lights=[(float("nan"), 1.0, True)]), "traffic_lights"),
    ],
)
def test_nan_is_rejected_with_field_name(build, field_name):
    with pytest.raises(ValueError, match=field_name):
        build()


def test_scene_edited_after_construction_is_revalidated(rig, cfg):
    scene = SensorScene(ground=[road()])
    scene.boxes = np.zeros((1, 5))
    scene.box_names = ["vehicle"]
    with pytest.raises(ValueError, match="boxes"):
        render_camera(scene, rig["cam_f0"], cfg)
    with pytest.raises(ValueError, match="boxes"):
        render_lidar(scene, cfg)
    scene = SensorScene(ground=[road()])
    scene.ground[0].polygon[1, 0] = np.nan
    with pytest.raises(ValueError, match=r"ground\[0\]\.polygon"):
        render_lidar(scene, cfg)
