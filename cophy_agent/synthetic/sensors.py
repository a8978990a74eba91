"""Camera and LiDAR rendering of the synthetic driving world (NAVSIM / OpenScene shapes).

Everything here lives in the CURRENT EGO FRAME: x forward, y left, z up, origin at
the rear axle on the road surface (z = 0).  The LiDAR frame is this ego frame, so
NAVSIM's ``sensor2lidar_*`` extrinsics are sensor-to-ego transforms.

* :func:`camera_rig` builds the eight OpenScene cameras (pinhole, horizontal optical
  axes, intrinsics from :class:`~cophy_agent.config.SyntheticWorldConfig`).
* :func:`render_camera` paints a :class:`SensorScene` into one camera with a
  painter's algorithm (sky / ground background, ground polygons, lane markings,
  3D cuboids and traffic lights, far to near), all with plain ``cv2`` fills.
* :func:`render_lidar` ray-casts a spinning multi-ring LiDAR against the ground
  plane, every box and the traffic-light poles, and returns a nuPlan-style
  ``(6, n)`` point cloud ``x, y, z, intensity, ring, lidar_id``.

Pixel convention: pixel ``(row r, column c)`` covers image coordinates
``u in [c, c + 1)``, ``v in [r, r + 1)``; the principal point is ``(W / 2, H / 2)``,
so the horizon of a level camera is the line between rows ``H / 2 - 1`` and ``H / 2``.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field

import cv2
import numpy as np

from cophy_agent.config import NAVSIM_CAMERAS, SyntheticWorldConfig

# ----------------------------------------------------------------------------------------------
# Public constants
# ----------------------------------------------------------------------------------------------

CAMERA_NAMES: tuple[str, ...] = NAVSIM_CAMERAS
"""The eight OpenScene cameras, in NAVSIM order."""

CAMERA_YAWS_DEG: dict[str, float] = {
    "cam_f0": 0.0,
    "cam_l0": 55.0,
    "cam_l1": 110.0,
    "cam_l2": 150.0,
    "cam_r0": -55.0,
    "cam_r1": -110.0,
    "cam_r2": -150.0,
    "cam_b0": 180.0,
}
"""Yaw of each camera's optical axis in the ego frame, degrees, positive to the left."""

GROUND_MATERIALS: tuple[str, ...] = ("road", "walkway", "crosswalk", "intersection", "stop_line", "grass")
"""Materials a :class:`GroundPolygon` may have."""

LINE_MATERIALS: tuple[str, ...] = ("lane_mark", "stop_line")
"""Materials a :class:`GroundLine` may have."""

BOX_NAMES: tuple[str, ...] = (
    "vehicle",
    "pedestrian",
    "bicycle",
    "traffic_cone",
    "barrier",
    "czone_sign",
    "generic_object",
    "building",
    "tree",
)
"""Names accepted in :attr:`SensorScene.box_names`: nuPlan tracked-object names plus unannotated scenery."""

# Tunables of this module (geometry not covered by SyntheticWorldConfig).
CAMERA_RIG_RADIUS = 0.5  # m: non-front cameras sit on a circle of this radius whose front point is cam_f0
DASH_ON = 3.0  # m of paint per dash of a dashed line
DASH_OFF = 6.0  # m of gap between dashes
TRAFFIC_LIGHT_LAMP_HEIGHT = 3.5  # m: centre height of the signal housing and its lamp
TRAFFIC_LIGHT_HOUSING_SIZE = (0.4, 0.4, 1.0)  # m: length, width, height of the dark housing
TRAFFIC_LIGHT_LAMP_SIZE = (0.5, 0.5, 0.35)  # m: lamp box, wider than the housing so it shows from every side
TRAFFIC_LIGHT_POLE_WIDTH = 0.15  # m: square pole from the ground to the housing
LIDAR_RANGE_NOISE_STD = 0.02  # m: std of the range noise added when render_lidar gets an rng
LIDAR_MATERIAL_RESOLUTION = 0.1  # m per cell of the raster that looks up ground materials for LiDAR intensity

# Colours (RGB).
SKY_TOP_COLOR = (92, 142, 212)
SKY_HORIZON_COLOR = (198, 216, 236)
BACKGROUND_GROUND_COLOR = (78, 116, 58)  # terrain where no ground polygon is drawn
MATERIAL_COLORS: dict[str, tuple[int, int, int]] = {
    "road": (84, 84, 88),
    "walkway": (166, 160, 150),
    "crosswalk": (206, 206, 200),
    "intersection": (94, 94, 98),
    "stop_line": (242, 242, 242),
    "grass": (72, 124, 52),
    "lane_mark": (236, 236, 230),
}
"""Fill colour of every ground / line material."""

VEHICLE_COLORS: tuple[tuple[int, int, int], ...] = (
    (178, 34, 34),
    (36, 72, 170),
    (224, 224, 218),
    (34, 34, 38),
    (210, 176, 40),
    (58, 140, 76),
    (128, 128, 138),
    (110, 60, 140),
)
"""Vehicle body colours, picked per box by a hash of the box index."""

PEDESTRIAN_COLORS: tuple[tuple[int, int, int], ...] = ((244, 140, 28), (40, 84, 204))
"""Pedestrian colours, picked per box by the box index."""

CLASS_COLORS: dict[str, tuple[int, int, int]] = {
    "bicycle": (28, 168, 168),
    "traffic_cone": (255, 118, 0),
    "barrier": (186, 186, 180),
    "czone_sign": (250, 196, 0),
    "generic_object": (138, 98, 60),
    "building": (176, 150, 128),
    "tree": (46, 96, 40),
}
"""Colours of the remaining box classes."""

TRAFFIC_LIGHT_COLORS: dict[str, tuple[int, int, int]] = {
    "pole": (120, 120, 124),
    "housing": (28, 28, 30),
    "red": (255, 24, 16),
    "green": (20, 235, 60),
}
"""Colours of the traffic-light parts; the lamp is drawn unshaded (emissive)."""

FACE_SHADES: tuple[float, ...] = (0.85, 0.85, 0.7, 0.7, 1.0, 0.5)
"""Brightness factor of box faces +x, -x, +y, -y, +z (top), -z (bottom), in the box frame."""

LIDAR_INTENSITIES: dict[str, float] = {
    "none": 6.0,  # bare terrain where no ground polygon lies
    "road": 10.0,
    "walkway": 18.0,
    "crosswalk": 60.0,
    "intersection": 10.0,
    "stop_line": 70.0,
    "grass": 5.0,
    "lane_mark": 70.0,
    "vehicle": 35.0,
    "pedestrian": 20.0,
    "bicycle": 30.0,
    "traffic_cone": 90.0,
    "barrier": 60.0,
    "czone_sign": 120.0,
    "building": 25.0,
    "tree": 12.0,
    "generic_object": 25.0,
    "traffic_light": 40.0,
}
"""LiDAR return intensity (0-255 scale) per material / box class."""

_NEAR = 0.1  # m: camera near plane
_CLIP_MARGIN = 4.0  # side clip planes lie this many half-images outside the image (keeps ints small)
_SHIFT = 4  # fractional bits of cv2 fill coordinates
_SCALE = float(1 << _SHIFT)

# Box corner signs (8, 3) and faces (6, 4) as corner loops, with their local normals (6, 3).
_CORNER_SIGNS = np.array(
    [[-1, -1, -1], [1, -1, -1], [1, 1, -1], [-1, 1, -1], [-1, -1, 1], [1, -1, 1], [1, 1, 1], [-1, 1, 1]],
    dtype=np.float64,
)
_FACES = np.array([[1, 2, 6, 5], [0, 4, 7, 3], [2, 3, 7, 6], [0, 1, 5, 4], [4, 5, 6, 7], [0, 3, 2, 1]])
_FACE_NORMALS = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]], dtype=np.float64)

_LIDAR_MATERIALS: tuple[str, ...] = ("none",) + GROUND_MATERIALS + ("lane_mark",)
_LIDAR_MATERIAL_ID = {name: i for i, name in enumerate(_LIDAR_MATERIALS)}


# ----------------------------------------------------------------------------------------------
# Scene description
# ----------------------------------------------------------------------------------------------


def _check_finite(name: str, values: np.ndarray) -> None:
    if not np.all(np.isfinite(values)):
        raise ValueError(f"{name} contains NaN or inf values")


def _as_points(name: str, values, min_points: int) -> np.ndarray:
    arr = np.asarray(values, dtype=np.float64)
    if arr.ndim != 2 or arr.shape[1] != 2:
        raise ValueError(f"{name} must have shape (P, 2) (x, y in the ego frame), got {arr.shape}")
    if arr.shape[0] < min_points:
        raise ValueError(f"{name} needs at least {min_points} points, got {arr.shape[0]}")
    _check_finite(name, arr)
    return arr


@dataclass
class GroundPolygon:
    """A flat area on the road surface (z = 0), e.g. a lane, walkway or crosswalk.

    ``polygon`` is a simple (possibly non-convex) ring of ground points; the last point
    connects back to the first.
    """

    polygon: np.ndarray  # (P, 2) x, y in the ego frame, P >= 3
    material: str  # one of GROUND_MATERIALS

    def __post_init__(self) -> None:
        self.polygon = _as_points("GroundPolygon.polygon", self.polygon, 3)
        if self.material not in GROUND_MATERIALS:
            raise ValueError(f"GroundPolygon.material {self.material!r} unknown; known: {list(GROUND_MATERIALS)}")


@dataclass
class GroundLine:
    """A painted line on the road surface: a polyline of ``width`` metres, solid or dashed.

    Dashed lines are drawn as ``DASH_ON`` m dashes separated by ``DASH_OFF`` m gaps,
    measured along the polyline from its first point.
    """

    points: np.ndarray  # (P, 2) x, y in the ego frame, P >= 2
    material: str  # one of LINE_MATERIALS
    width: float  # metres
    dashed: bool = False

    def __post_init__(self) -> None:
        self.points = _as_points("GroundLine.points", self.points, 2)
        if self.material not in LINE_MATERIALS:
            raise ValueError(f"GroundLine.material {self.material!r} unknown; known: {list(LINE_MATERIALS)}")
        if not (math.isfinite(self.width) and self.width > 0):
            raise ValueError(f"GroundLine.width must be a positive finite number of metres, got {self.width}")


@dataclass
class SensorScene:
    """Everything the sensors see, in the current ego frame.

    ``ground`` polygons are painted in list order (later over earlier), then ``lines``;
    ``boxes`` and ``traffic_lights`` are solid objects that occlude and reflect.
    An empty ``boxes`` array of any shape with no elements is accepted as ``(0, 7)``.
    """

    ground: list[GroundPolygon] = field(default_factory=list)
    lines: list[GroundLine] = field(default_factory=list)
    boxes: np.ndarray = field(default_factory=lambda: np.zeros((0, 7)))  # (M, 7) x, y, z_center, l, w, h, heading
    box_names: list[str] = field(default_factory=list)  # (M,) names from BOX_NAMES
    traffic_lights: list[tuple[float, float, bool]] = field(default_factory=list)  # (x, y, is_red)

    def __post_init__(self) -> None:
        boxes = np.asarray(self.boxes, dtype=np.float64)
        if boxes.size == 0:
            boxes = np.zeros((0, 7), dtype=np.float64)
        self.boxes = boxes
        self.box_names = list(self.box_names)
        self.ground = list(self.ground)
        self.lines = list(self.lines)
        self.traffic_lights = [tuple(light) for light in self.traffic_lights]
        validate_scene(self)


def validate_scene(scene: SensorScene) -> None:
    """Check a scene's shapes, names and values; raise ``ValueError`` naming the bad field.

    Called by the renderers, so a scene edited after construction is checked again.
    """
    boxes = np.asarray(scene.boxes)
    if boxes.ndim != 2 or boxes.shape[1] != 7:
        raise ValueError(
            f"boxes must have shape (M, 7) (x, y, z_center, length, width, height, heading), got {boxes.shape}"
        )
    _check_finite("boxes", boxes)
    if np.any(boxes[:, 3:6] <= 0):
        raise ValueError("boxes must have positive length, width and height (columns 3-5)")
    if len(scene.box_names) != boxes.shape[0]:
        raise ValueError(f"box_names has {len(scene.box_names)} entries but boxes has {boxes.shape[0]} rows")
    for i, name in enumerate(scene.box_names):
        if name not in BOX_NAMES:
            raise ValueError(f"box_names[{i}] = {name!r} is not a known box name; known: {list(BOX_NAMES)}")
    for i, poly in enumerate(scene.ground):
        if not isinstance(poly, GroundPolygon):
            raise TypeError(f"ground[{i}] must be a GroundPolygon, got {type(poly).__name__}")
        _as_points(f"ground[{i}].polygon", poly.polygon, 3)
        if poly.material not in GROUND_MATERIALS:
            raise ValueError(f"ground[{i}].material {poly.material!r} unknown; known: {list(GROUND_MATERIALS)}")
    for i, line in enumerate(scene.lines):
        if not isinstance(line, GroundLine):
            raise TypeError(f"lines[{i}] must be a GroundLine, got {type(line).__name__}")
        _as_points(f"lines[{i}].points", line.points, 2)
        if line.material not in LINE_MATERIALS:
            raise ValueError(f"lines[{i}].material {line.material!r} unknown; known: {list(LINE_MATERIALS)}")
        if not (math.isfinite(line.width) and line.width > 0):
            raise ValueError(f"lines[{i}].width must be a positive finite number of metres, got {line.width}")
    for i, light in enumerate(scene.traffic_lights):
        if len(light) != 3:
            raise ValueError(f"traffic_lights[{i}] must be (x, y, is_red), got {light!r}")
        if not (math.isfinite(float(light[0])) and math.isfinite(float(light[1]))):
            raise ValueError(f"traffic_lights[{i}] has a NaN or inf position: {light!r}")


# ----------------------------------------------------------------------------------------------
# Shared geometry
# ----------------------------------------------------------------------------------------------


@dataclass
class _Solids:
    """Scene boxes plus traffic-light parts, as one list of oriented boxes."""

    boxes: np.ndarray  # (K, 7)
    colors: np.ndarray  # (K, 3) base colour
    emissive: np.ndarray  # (K,) bool: drawn without face shading
    intensity: np.ndarray  # (K,) LiDAR intensity
    group: np.ndarray  # (K,) objects drawn together (a traffic light's parts)
    order: np.ndarray  # (K,) draw order inside a group


def _solids(scene: SensorScene) -> _Solids:
    boxes = [np.asarray(scene.boxes, dtype=np.float64).reshape(-1, 7)]
    colors: list[tuple[int, int, int]] = []
    intens: list[float] = []
    for i, name in enumerate(scene.box_names):
        if name == "vehicle":
            colors.append(VEHICLE_COLORS[(i * 2654435761 >> 7) % len(VEHICLE_COLORS)])
        elif name == "pedestrian":
            colors.append(PEDESTRIAN_COLORS[i % len(PEDESTRIAN_COLORS)])
        else:
            colors.append(CLASS_COLORS[name])
        intens.append(LIDAR_INTENSITIES[name])
    m = len(colors)
    emissive = [False] * m
    group = list(range(m))
    order = [0] * m
    if scene.traffic_lights:
        hl, hw, hh = TRAFFIC_LIGHT_HOUSING_SIZE
        ll, lw, lh = TRAFFIC_LIGHT_LAMP_SIZE
        pole_h = TRAFFIC_LIGHT_LAMP_HEIGHT - 0.5 * hh
        pw = TRAFFIC_LIGHT_POLE_WIDTH
        parts = []
        for j, (x, y, is_red) in enumerate(scene.traffic_lights):
            x, y = float(x), float(y)
            parts.append([x, y, 0.5 * pole_h, pw, pw, pole_h, 0.0])
            parts.append([x, y, TRAFFIC_LIGHT_LAMP_HEIGHT, hl, hw, hh, 0.0])
            parts.append([x, y, TRAFFIC_LIGHT_LAMP_HEIGHT, ll, lw, lh, 0.0])
            lamp = TRAFFIC_LIGHT_COLORS["red" if is_red else "green"]
            colors += [TRAFFIC_LIGHT_COLORS["pole"], TRAFFIC_LIGHT_COLORS["housing"], lamp]
            intens += [LIDAR_INTENSITIES["traffic_light"]] * 3
            emissive += [False, False, True]
            group += [m + j] * 3
            order += [0, 1, 2]
        boxes.append(np.asarray(parts, dtype=np.float64))
    return _Solids(
        boxes=np.concatenate(boxes, axis=0),
        colors=np.asarray(colors, dtype=np.float64).reshape(-1, 3),
        emissive=np.asarray(emissive, dtype=bool),
        intensity=np.asarray(intens, dtype=np.float64),
        group=np.asarray(group, dtype=np.int64),
        order=np.asarray(order, dtype=np.int64),
    )


def _box_corners(boxes: np.ndarray) -> np.ndarray:
    """Corners (K, 8, 3) of oriented boxes (K, 7) in the ego frame."""
    half = 0.5 * boxes[:, None, 3:6] * _CORNER_SIGNS[None]  # (K, 8, 3)
    c, s = np.cos(boxes[:, 6])[:, None], np.sin(boxes[:, 6])[:, None]
    x = c * half[..., 0] - s * half[..., 1] + boxes[:, None, 0]
    y = s * half[..., 0] + c * half[..., 1] + boxes[:, None, 1]
    z = half[..., 2] + boxes[:, None, 2]
    return np.stack([x, y, z], axis=-1)


def _line_quads(lines: list[GroundLine]) -> tuple[np.ndarray, np.ndarray]:
    """Painted pieces of all lines as ground quads (N, 4, 2), with the index (N,) of each quad's line.

    Solid lines give one quad per polyline segment; dashed lines one quad per overlap of a
    segment with a dash ``[k (DASH_ON + DASH_OFF), k (DASH_ON + DASH_OFF) + DASH_ON]`` of arc length.
    """
    empty = (np.zeros((0, 4, 2)), np.zeros(0, dtype=np.int64))
    if not lines:
        return empty
    counts = np.array([len(line.points) for line in lines])
    pts = np.concatenate([np.asarray(line.points, dtype=np.float64) for line in lines], axis=0)
    line_of_point = np.repeat(np.arange(len(lines)), counts)
    widths = np.array([float(line.width) for line in lines])
    dashed = np.array([bool(line.dashed) for line in lines])

    same = line_of_point[1:] == line_of_point[:-1]
    a, b, seg_line = pts[:-1][same], pts[1:][same], line_of_point[:-1][same]
    length = np.hypot(b[:, 0] - a[:, 0], b[:, 1] - a[:, 1])
    ok = length > 1e-9
    a, b, seg_line, length = a[ok], b[ok], seg_line[ok], length[ok]
    if len(a) == 0:
        return empty

    solid = ~dashed[seg_line]
    p0, p1, piece_line = [a[solid]], [b[solid]], [seg_line[solid]]
    if not solid.all():
        da, db, dl, dlen = a[~solid], b[~solid], seg_line[~solid], length[~solid]
        # Arc length at each dashed segment's start, restarting at 0 on every line.
        cum = np.cumsum(dlen)
        first = np.concatenate([[True], dl[1:] != dl[:-1]])
        line_start = np.maximum.accumulate(np.where(first, np.arange(len(dl)), 0))
        s0 = cum - dlen - (cum[line_start] - dlen[line_start])
        s1 = s0 + dlen
        period = DASH_ON + DASH_OFF
        k0 = np.floor(s0 / period).astype(np.int64)
        n_k = np.floor(s1 / period).astype(np.int64) - k0 + 1
        seg = np.repeat(np.arange(len(dl)), n_k)
        k = np.repeat(k0, n_k) + np.arange(len(seg)) - np.repeat(np.cumsum(n_k) - n_k, n_k)
        lo = np.maximum(s0[seg], k * period)
        hi = np.minimum(s1[seg], k * period + DASH_ON)
        on = hi > lo + 1e-9
        seg, lo, hi = seg[on], lo[on], hi[on]
        direction = (db - da)[seg] / dlen[seg, None]
        p0.append(da[seg] + (lo - s0[seg])[:, None] * direction)
        p1.append(da[seg] + (hi - s0[seg])[:, None] * direction)
        piece_line.append(dl[seg])
    q0, q1, ql = np.concatenate(p0), np.concatenate(p1), np.concatenate(piece_line)
    d = q1 - q0
    norm = np.hypot(d[:, 0], d[:, 1])
    keep = norm > 1e-9
    q0, q1, ql, d, norm = q0[keep], q1[keep], ql[keep], d[keep], norm[keep]
    n = np.stack([-d[:, 1], d[:, 0]], axis=1) * (0.5 * widths[ql] / norm)[:, None]
    return np.stack([q0 + n, q1 + n, q1 - n, q0 - n], axis=1), ql


# ----------------------------------------------------------------------------------------------
# Cameras
# ----------------------------------------------------------------------------------------------


@dataclass
class CameraSpec:
    """One pinhole camera: intrinsics and camera-to-ego extrinsics (``p_ego = R @ p_cam + t``).

    Camera axes follow OpenCV: x right, y down, z forward (optical axis).
    """

    intrinsics: np.ndarray  # (3, 3) [[fx, 0, cx], [0, fy, cy], [0, 0, 1]]
    sensor2lidar_rotation: np.ndarray  # (3, 3) columns: camera x, y, z axes in the ego frame
    sensor2lidar_translation: np.ndarray  # (3,) camera centre in the ego frame
    distortion: np.ndarray  # (5,) zeros (no lens distortion)


def camera_rig(cfg: SyntheticWorldConfig) -> dict[str, CameraSpec]:
    """The eight cameras of :data:`CAMERA_NAMES`, keyed by name.

    All share ``fx = fy = cfg.camera_focal`` with the principal point at the image
    centre, and look horizontally along :data:`CAMERA_YAWS_DEG`.  ``cam_f0`` sits at
    ``(camera_mount_x, 0, camera_mount_height)``; the others sit on a circle of radius
    :data:`CAMERA_RIG_RADIUS` through it, pushed out along their viewing direction.
    """
    h, w = cfg.camera_hw
    f = cfg.camera_focal
    intrinsics = np.array([[f, 0.0, 0.5 * w], [0.0, f, 0.5 * h], [0.0, 0.0, 1.0]], dtype=np.float64)
    rig: dict[str, CameraSpec] = {}
    for name in CAMERA_NAMES:
        yaw = math.radians(CAMERA_YAWS_DEG[name])
        c, s = math.cos(yaw), math.sin(yaw)
        forward = np.array([c, s, 0.0])
        right = np.array([s, -c, 0.0])
        down = np.array([0.0, 0.0, -1.0])
        rotation = np.stack([right, down, forward], axis=1)
        translation = np.array(
            [cfg.camera_mount_x + CAMERA_RIG_RADIUS * (c - 1.0), CAMERA_RIG_RADIUS * s, cfg.camera_mount_height]
        )
        rig[name] = CameraSpec(
            intrinsics=intrinsics.copy(),
            sensor2lidar_rotation=rotation,
            sensor2lidar_translation=translation,
            distortion=np.zeros(5, dtype=np.float64),
        )
    return rig


@functools.lru_cache(maxsize=8)
def _background(h: int, w: int, horizon: float) -> np.ndarray:
    """Sky gradient above the horizon row, flat terrain below; (H, W, 3) uint8, read-only."""
    rows = np.arange(h, dtype=np.float64) + 0.5
    a = np.clip(rows / max(horizon, 1.0), 0.0, 1.0)[:, None]
    sky = (1.0 - a) * np.asarray(SKY_TOP_COLOR, dtype=np.float64) + a * np.asarray(SKY_HORIZON_COLOR)
    col = np.where((rows < horizon)[:, None], sky, np.asarray(BACKGROUND_GROUND_COLOR, dtype=np.float64))
    img = np.ascontiguousarray(np.broadcast_to(np.round(col).astype(np.uint8)[:, None, :], (h, w, 3)))
    img.flags.writeable = False
    return img


class _View:
    """Ego-to-camera transform, projection and frustum clipping of one camera."""

    def __init__(self, spec: CameraSpec, hw: tuple[int, int]) -> None:
        k = np.asarray(spec.intrinsics, dtype=np.float64)
        self.rot = np.asarray(spec.sensor2lidar_rotation, dtype=np.float64)
        self.pos = np.asarray(spec.sensor2lidar_translation, dtype=np.float64)
        self.fx, self.fy, self.cx, self.cy = k[0, 0], k[1, 1], k[0, 2], k[1, 2]
        h, w = hw
        kx = _CLIP_MARGIN * max(self.cx, w - self.cx, 1.0) / self.fx
        ky = _CLIP_MARGIN * max(self.cy, h - self.cy, 1.0) / self.fy
        # Half-spaces a . p + b >= 0 in camera coordinates: near, left, right, top, bottom.
        self.plane_a = np.array([[0, 0, 1], [1, 0, kx], [-1, 0, kx], [0, 1, ky], [0, -1, ky]], dtype=np.float64)
        self.plane_b = np.array([-_NEAR, 0, 0, 0, 0], dtype=np.float64)

    def to_cam(self, pts: np.ndarray) -> np.ndarray:
        """Ego points (..., 3) -> camera coordinates (..., 3)."""
        return (pts - self.pos) @ self.rot

    def dist(self, pts: np.ndarray) -> np.ndarray:
        """Signed distances (..., 5) of camera points (..., 3) to the clip planes (>= 0 inside)."""
        return pts @ self.plane_a.T + self.plane_b

    def fixed(self, pts: np.ndarray) -> np.ndarray:
        """Camera points (..., 3) in front of the camera -> cv2 fixed-point pixel coordinates (..., 2)."""
        z = pts[..., 2]
        u = self.fx * pts[..., 0] / z + self.cx - 0.5
        v = self.fy * pts[..., 1] / z + self.cy - 0.5
        return np.round(np.stack([u, v], axis=-1) * _SCALE).astype(np.int32)

    def clip(self, pts: np.ndarray, dist: np.ndarray) -> np.ndarray | None:
        """Clip a convex or simple polygon (P, 3) in camera coordinates to the frustum (Sutherland-Hodgman).

        ``dist`` (P, 5) are the plane distances of ``pts``; returns (Q, 3) or None when nothing is left.
        """
        for k in range(5):
            d = dist[:, k] if k == 0 else pts @ self.plane_a[k] + self.plane_b[k]
            inside = d >= 0
            if inside.all():
                continue
            if not inside.any():
                return None
            n = len(pts)
            nxt = np.arange(1, n + 1)
            nxt[-1] = 0
            denom = d - d[nxt]
            denom[denom == 0] = 1.0
            out = np.empty((n, 2, 3))
            out[:, 0] = pts
            out[:, 1] = pts + (d / denom)[:, None] * (pts[nxt] - pts)
            keep = np.empty((n, 2), dtype=bool)
            keep[:, 0] = inside
            keep[:, 1] = inside != inside[nxt]
            pts = out[keep]
            if len(pts) < 3:
                return None
        return pts

    def polygon(self, pts_cam: np.ndarray) -> np.ndarray | None:
        """Camera-frame polygon (P, 3) -> clipped fixed-point pixel polygon (Q, 2) or None."""
        dist = self.dist(pts_cam)
        if (dist >= 0).all():
            return self.fixed(pts_cam)
        if (dist < 0).all(axis=0).any():
            return None
        clipped = self.clip(pts_cam, dist)
        return None if clipped is None else self.fixed(clipped)


def _draw_quads(img: np.ndarray, view: _View, quads_cam: np.ndarray, colors: list[tuple[int, int, int]]) -> None:
    """Fill convex quads (N, 4, 3) given in camera coordinates, in order."""
    if len(quads_cam) == 0:
        return
    dist = view.dist(quads_cam)  # (N, 4, 5)
    inside = (dist >= 0).all(axis=(1, 2))
    culled = (dist < 0).all(axis=1).any(axis=1)
    fixed = np.zeros((len(quads_cam), 4, 2), dtype=np.int32)
    if inside.any():
        fixed[inside] = view.fixed(quads_cam[inside])
    for i in range(len(quads_cam)):
        if culled[i]:
            continue
        if inside[i]:
            cv2.fillConvexPoly(img, fixed[i], colors[i], shift=_SHIFT)
            continue
        clipped = view.clip(quads_cam[i], dist[i])
        if clipped is not None:
            cv2.fillConvexPoly(img, view.fixed(clipped), colors[i], shift=_SHIFT)


def render_camera(scene: SensorScene, spec: CameraSpec, cfg: SyntheticWorldConfig) -> np.ndarray:
    """Render one camera image of ``scene``; returns (H, W, 3) uint8 RGB with ``(H, W) = cfg.camera_hw``.

    Painter's algorithm: sky/terrain background, ground polygons in list order, lines
    (as ground quads that shrink with distance), then boxes and traffic lights sorted far
    to near with back faces culled.  Every primitive is clipped against the near plane
    (z = 0.1 m in camera coordinates) before projection, so geometry reaching behind the
    camera renders correctly.  Projection uses ``spec.intrinsics``.
    """
    validate_scene(scene)
    h, w = cfg.camera_hw
    view = _View(spec, (h, w))
    img = _background(h, w, float(view.cy)).copy()

    for poly in scene.ground:
        pts = np.zeros((len(poly.polygon), 3))
        pts[:, :2] = poly.polygon
        fixed = view.polygon(view.to_cam(pts))
        if fixed is not None:
            cv2.fillPoly(img, [fixed], MATERIAL_COLORS[poly.material], shift=_SHIFT)

    quads, quad_line = _line_quads(scene.lines)
    if len(quads):
        quads3 = np.zeros(quads.shape[:2] + (3,))
        quads3[..., :2] = quads
        line_colors = [MATERIAL_COLORS[line.material] for line in scene.lines]
        _draw_quads(img, view, view.to_cam(quads3), [line_colors[i] for i in quad_line])

    solids = _solids(scene)
    if len(solids.boxes):
        _draw_solids(img, view, solids)
    return img


def _draw_solids(img: np.ndarray, view: _View, solids: _Solids) -> None:
    boxes = solids.boxes
    corners = _box_corners(boxes)  # (K, 8, 3) ego
    corners_cam = view.to_cam(corners)
    dist = view.dist(corners_cam)  # (K, 8, 5)
    inside = (dist >= 0).all(axis=(1, 2))
    culled = (dist < 0).all(axis=1).any(axis=1)
    fixed = np.zeros(corners.shape[:2] + (2,), dtype=np.int32)
    if inside.any():
        fixed[inside] = view.fixed(corners_cam[inside])

    # Face visibility: the camera is on the outer side of the face plane.
    c, s = np.cos(boxes[:, 6]), np.sin(boxes[:, 6])
    rot = np.zeros((len(boxes), 3, 3))
    rot[:, 0, 0], rot[:, 0, 1], rot[:, 1, 0], rot[:, 1, 1], rot[:, 2, 2] = c, -s, s, c, 1.0
    normals = np.einsum("kij,fj->kfi", rot, _FACE_NORMALS)  # (K, 6, 3)
    face_centres = boxes[:, None, :3] + np.einsum("kij,fj->kfi", rot, _FACE_NORMALS * 0.5) * boxes[:, None, 3:6]
    visible = np.einsum("kfi,kfi->kf", view.pos - face_centres, normals) > 1e-9

    # Far to near by group (a traffic light's parts stay together), then by part order.
    group_dist = np.full(int(solids.group.max()) + 1, -np.inf)
    np.maximum.at(group_dist, solids.group, np.linalg.norm(boxes[:, :3] - view.pos, axis=1))
    draw_order = np.lexsort((solids.order, -group_dist[solids.group]))
    shades = np.where(solids.emissive[:, None], 1.0, np.asarray(FACE_SHADES)[None, :])  # (K, 6)
    face_colors = np.clip(np.round(solids.colors[:, None, :] * shades[..., None]), 0, 255).astype(int).tolist()
    for k in draw_order:
        if culled[k]:
            continue
        for f in np.flatnonzero(visible[k]):
            color = face_colors[k][f]
            idx = _FACES[f]
            if inside[k]:
                cv2.fillConvexPoly(img, fixed[k, idx], color, shift=_SHIFT)
                continue
            face = corners_cam[k, idx]
            face_dist = dist[k, idx]
            if (face_dist < 0).all(axis=0).any():
                continue
            clipped = view.clip(face, face_dist)
            if clipped is not None:
                cv2.fillConvexPoly(img, view.fixed(clipped), color, shift=_SHIFT)


# ----------------------------------------------------------------------------------------------
# LiDAR
# ----------------------------------------------------------------------------------------------


@functools.lru_cache(maxsize=8)
def _lidar_dirs(rings: int, min_el: float, max_el: float, steps: int) -> np.ndarray:
    """Unit ray directions (rings * steps, 3), ring-major, azimuth j at ``2 pi j / steps``."""
    el = np.radians(np.linspace(min_el, max_el, rings)) if rings > 1 else np.radians([min_el])
    az = 2.0 * np.pi * np.arange(steps) / steps
    ce, se = np.cos(el)[:, None], np.sin(el)[:, None]
    dirs = np.stack(
        [ce * np.cos(az)[None, :], ce * np.sin(az)[None, :], np.broadcast_to(se, (rings, steps))], axis=-1
    ).reshape(-1, 3)
    dirs.flags.writeable = False
    return dirs


def _box_hits(
    solids: _Solids, origin: np.ndarray, dirs: np.ndarray, rings: int, steps: int, max_range: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Nearest box hit per ray: (ray index (H,), distance (H,), solid index (H,))."""
    empty = (np.zeros(0, dtype=np.int64), np.zeros(0), np.zeros(0, dtype=np.int64))
    boxes = solids.boxes
    if len(boxes) == 0:
        return empty
    # Azimuth window of each box, seen from the sensor.
    rel = boxes[:, :2] - origin[:2]
    centre_dist = np.hypot(rel[:, 0], rel[:, 1])
    half_diag = 0.5 * np.hypot(boxes[:, 3], boxes[:, 4])
    near = np.maximum(centre_dist - half_diag, 0.0)
    keep = near <= max_range
    corners = _box_corners(boxes)[:, 4:, :2] - origin[:2]  # (K, 4, 2) footprint
    centre_az = np.arctan2(rel[:, 1], rel[:, 0])
    dev = np.arctan2(corners[..., 1], corners[..., 0]) - centre_az[:, None]
    dev = np.abs((dev + np.pi) % (2.0 * np.pi) - np.pi).max(axis=1)
    step = 2.0 * np.pi / steps
    j0 = np.floor((centre_az - dev) / step).astype(np.int64) - 1
    j1 = np.ceil((centre_az + dev) / step).astype(np.int64) + 1
    n_cols = np.minimum(j1 - j0 + 1, steps)
    around = centre_dist <= half_diag + 1e-6  # sensor above / inside the footprint: every azimuth
    j0 = np.where(around, 0, j0)
    n_cols = np.where(around, steps, n_cols)
    sel = np.flatnonzero(keep)
    if len(sel) == 0:
        return empty
    n_sel = n_cols[sel]
    total = int(n_sel.sum())
    box_col = np.repeat(sel, n_sel)
    offs = np.arange(total) - np.repeat(np.cumsum(n_sel) - n_sel, n_sel)
    cols = (np.repeat(j0[sel], n_sel) + offs) % steps
    ray = (np.arange(rings)[None, :] * steps + cols[:, None]).ravel()
    box = np.repeat(box_col, rings)

    # Slab test in each box frame.
    c, s = np.cos(boxes[:, 6]), np.sin(boxes[:, 6])
    diff = origin - boxes[:, :3]
    o_loc = np.stack([c * diff[:, 0] + s * diff[:, 1], -s * diff[:, 0] + c * diff[:, 1], diff[:, 2]], axis=1)
    d = dirs[ray]
    cb, sb = c[box], s[box]
    d_loc = np.stack([cb * d[:, 0] + sb * d[:, 1], -sb * d[:, 0] + cb * d[:, 1], d[:, 2]], axis=1)
    d_loc = np.where(np.abs(d_loc) < 1e-12, 1e-12, d_loc)
    inv = 1.0 / d_loc
    half = 0.5 * boxes[box, 3:6]
    o = o_loc[box]
    t1 = (-half - o) * inv
    t2 = (half - o) * inv
    t_near = np.minimum(t1, t2).max(axis=1)
    t_far = np.maximum(t1, t2).min(axis=1)
    hit = (t_far >= t_near) & (t_near > 1e-6) & (t_near <= max_range)
    ray, t, box = ray[hit], t_near[hit], box[hit]
    if len(ray) == 0:
        return empty
    order = np.lexsort((t, ray))
    ray, t, box = ray[order], t[order], box[order]
    first = np.concatenate([[True], ray[1:] != ray[:-1]])
    return ray[first], t[first], box[first]


def _ground_material_ids(scene: SensorScene, xy: np.ndarray) -> np.ndarray:
    """Material id (see ``_LIDAR_MATERIALS``) of ground points (N, 2), via a raster of the scene's ground."""
    ids = np.zeros(len(xy), dtype=np.int64)
    if len(xy) == 0 or not (scene.ground or scene.lines):
        return ids
    res = LIDAR_MATERIAL_RESOLUTION
    lo = xy.min(axis=0) - res
    size = np.ceil((xy.max(axis=0) + res - lo) / res).astype(np.int64) + 1
    raster = np.zeros((int(size[1]), int(size[0])), dtype=np.uint8)  # rows: y, cols: x

    def to_fixed(pts: np.ndarray) -> np.ndarray:
        return np.round((pts - lo) / res * _SCALE).astype(np.int32)

    for poly in scene.ground:
        cv2.fillPoly(raster, [to_fixed(poly.polygon)], int(_LIDAR_MATERIAL_ID[poly.material]), shift=_SHIFT)
    quads, quad_line = _line_quads(scene.lines)
    if len(quads):
        line_ids = [int(_LIDAR_MATERIAL_ID[line.material]) for line in scene.lines]
        for q, i in zip(to_fixed(quads), quad_line):
            cv2.fillConvexPoly(raster, q, line_ids[i], shift=_SHIFT)
    cell = np.round((xy - lo) / res).astype(np.int64)
    cell[:, 0] = np.clip(cell[:, 0], 0, raster.shape[1] - 1)
    cell[:, 1] = np.clip(cell[:, 1], 0, raster.shape[0] - 1)
    return raster[cell[:, 1], cell[:, 0]].astype(np.int64)


def render_lidar(scene: SensorScene, cfg: SyntheticWorldConfig, rng: np.random.Generator | None = None) -> np.ndarray:
    """Ray-cast a spinning LiDAR at ``(lidar_mount_x, 0, lidar_mount_height)`` through ``scene``.

    ``cfg.lidar_num_rings`` elevations evenly from ``lidar_min_elevation_deg`` to
    ``lidar_max_elevation_deg`` (ring 0 = lowest) times ``cfg.lidar_azimuth_steps``
    azimuths over 360 degrees; each ray stops at the nearest of the ground plane z = 0,
    the boxes and the traffic-light poles / housings / lamps.  Rays with no hit within
    ``cfg.lidar_max_range`` (from the sensor) are dropped.  Intensity comes from the
    material hit (ground material by point-in-polygon lookup, painted lines brighter
    than road; boxes per class, see :data:`LIDAR_INTENSITIES`).  With ``rng`` a small
    Gaussian range noise (:data:`LIDAR_RANGE_NOISE_STD`) is added; without it the output
    is fully deterministic.

    Returns (6, n) float32 rows ``x, y, z, intensity, ring, lidar_id`` (ego frame,
    ``lidar_id`` = 0), points ordered ring-major then by azimuth.
    """
    validate_scene(scene)
    rings, steps = int(cfg.lidar_num_rings), int(cfg.lidar_azimuth_steps)
    if rings <= 0 or steps <= 0:
        raise ValueError(f"lidar_num_rings and lidar_azimuth_steps must be positive, got {rings}, {steps}")
    dirs = _lidar_dirs(rings, float(cfg.lidar_min_elevation_deg), float(cfg.lidar_max_elevation_deg), steps)
    origin = np.array([cfg.lidar_mount_x, 0.0, cfg.lidar_mount_height], dtype=np.float64)
    max_range = float(cfg.lidar_max_range)
    n_rays = len(dirs)

    # Ground plane.
    t = np.full(n_rays, np.inf)
    down = dirs[:, 2] < -1e-12
    t[down] = -origin[2] / dirs[down, 2]
    source = np.full(n_rays, -1, dtype=np.int64)  # -1: ground, k >= 0: solid k

    solids = _solids(scene)
    ray, t_box, box = _box_hits(solids, origin, dirs, rings, steps, max_range)
    closer = t_box < t[ray]
    t[ray[closer]] = t_box[closer]
    source[ray[closer]] = box[closer]

    valid = np.flatnonzero(t <= max_range)
    t, source = t[valid], source[valid]
    if rng is not None:
        t = np.maximum(t + rng.normal(0.0, LIDAR_RANGE_NOISE_STD, size=len(t)), 0.0)
    pts = origin + t[:, None] * dirs[valid]

    intensity = np.empty(len(valid))
    on_box = source >= 0
    intensity[on_box] = solids.intensity[source[on_box]]
    ground_ids = _ground_material_ids(scene, pts[~on_box, :2])
    table = np.array([LIDAR_INTENSITIES[m] for m in _LIDAR_MATERIALS])
    intensity[~on_box] = table[ground_ids]

    out = np.empty((6, len(valid)), dtype=np.float32)
    out[0:3] = pts.T
    out[3] = intensity
    out[4] = valid // steps
    out[5] = 0.0
    return out
