"""Road layouts of the synthetic world: straight and curved roads, a four-way intersection.

A layout is built in its own frame (the ego starts near the origin heading +x)
and lists map elements in nuPlan's vocabulary (lanes, lane connectors,
intersections, walkways, crosswalks, stop lines) plus painted lane marks for
the cameras.  ``SyntheticMap`` serves them through nuPlan's map API after the
scene's global transform.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable, Dict, List, Optional, Tuple

import numpy as np

from cophy_agent.config import SyntheticWorldConfig
from cophy_agent.geometry import wrap_angle
from cophy_agent.synthetic.paths import Path, bezier_path, integrate_path, strip_polygon

# layer names used inside the synthetic world (mapped to SemanticMapLayer by the map API)
LANE = "lane"
LANE_CONNECTOR = "lane_connector"
INTERSECTION = "intersection"
WALKWAY = "walkway"
CROSSWALK = "crosswalk"
STOP_LINE = "stop_line"
LAYERS = (LANE, LANE_CONNECTOR, INTERSECTION, WALKWAY, CROSSWALK, STOP_LINE)


@dataclass
class MapElement:
    """One map object: polygon (P, 2) and, for lanes and connectors, a centreline (Q, 2)."""

    id: str
    layer: str
    polygon: np.ndarray
    centerline: Optional[np.ndarray] = None


@dataclass
class LaneMark:
    """A painted line (P, 2) on the road; dashed between lanes of one direction."""

    points: np.ndarray
    dashed: bool = False


@dataclass
class RoadLayout:
    """Map elements, lane marks and named lane paths (in the layout frame)."""

    elements: List[MapElement] = field(default_factory=list)
    marks: List[LaneMark] = field(default_factory=list)
    paths: Dict[str, Path] = field(default_factory=dict)  # lane name -> centreline path
    path_ids: Dict[str, List[str]] = field(default_factory=dict)  # lane name -> map element ids
    anchors: Dict[str, np.ndarray] = field(default_factory=dict)  # named points (stop lines, lights, ...)
    scenery: List[Tuple[str, np.ndarray]] = field(default_factory=list)  # unannotated (name, box (7,)) for sensors
    _next_id: int = 1000

    def add(self, layer: str, polygon: np.ndarray, centerline: Optional[np.ndarray] = None) -> str:
        element_id = str(self._next_id)
        self._next_id += 1
        self.elements.append(MapElement(element_id, layer, np.asarray(polygon), centerline))
        return element_id

    def add_lane(self, name: str, path: Path, width: float, segment_length: float, layer: str = LANE) -> None:
        """Register a lane path and split it into map objects of ``segment_length``."""
        self.paths[name] = path
        ids = []
        n_seg = max(1, int(np.ceil(path.length / segment_length)))
        edges = np.linspace(0.0, path.length, n_seg + 1)
        for s0, s1 in zip(edges[:-1], edges[1:]):
            piece = path.sub(s0, s1, step=1.0)
            ids.append(self.add(layer, strip_polygon(piece, width / 2, -width / 2), piece.points))
        self.path_ids[name] = ids


def straight_or_curved(
    cfg: SyntheticWorldConfig,
    n_same: int,
    n_opposite: int,
    curvature: Optional[Callable[[np.ndarray], np.ndarray]] = None,
    crosswalk_at: Optional[float] = None,
) -> RoadLayout:
    """A road along a reference path starting at x = -road_length_behind.

    Lanes ``same_i`` (i = 0 rightmost) run with the ego, ``opp_j`` against it.
    The reference path passes through the origin heading +x.  ``curvature``
    is kappa(s) over arc length from the path start; ``crosswalk_at`` adds a
    mid-block crosswalk at that arc length from the origin.
    """
    w = cfg.lane_width
    total = cfg.road_length_behind + cfg.road_length_ahead
    ref = integrate_path(-cfg.road_length_behind, 0.0, 0.0, total, curvature, step=0.5)
    layout = RoadLayout()
    for i in range(n_same):
        layout.add_lane(f"same_{i}", ref.offset(i * w), w, cfg.lane_segment_length)
    for j in range(n_opposite):
        layout.add_lane(f"opp_{j}", ref.offset((n_same + j) * w).reversed(), w, cfg.lane_segment_length)
    n_lanes = n_same + n_opposite
    right_edge, left_edge = -w / 2, (n_lanes - 0.5) * w
    for lo, hi in ((right_edge - cfg.walkway_width, right_edge), (left_edge, left_edge + cfg.walkway_width)):
        layout.add(WALKWAY, strip_polygon(ref, hi, lo, step=2.0))
    layout.marks.append(LaneMark(ref.offset(right_edge, 2.0).points))
    layout.marks.append(LaneMark(ref.offset(left_edge, 2.0).points))
    for k in range(1, n_lanes):
        dashed = k != n_same
        layout.marks.append(LaneMark(ref.offset((k - 0.5) * w, 2.0).points, dashed=dashed))
    layout.paths["reference"] = ref
    if crosswalk_at is not None:
        s0 = cfg.road_length_behind + crosswalk_at
        piece = ref.sub(s0, s0 + 4.0, step=0.5)
        layout.add(CROSSWALK, strip_polygon(piece, left_edge, right_edge, step=0.5))
        layout.anchors["crosswalk_start"] = ref.position(s0)
        layout.anchors["crosswalk_end"] = ref.position(s0 + 4.0)
        layout.anchors["crosswalk_lateral"] = np.array([right_edge, left_edge])
    return layout


ARM_DIRECTIONS = {"E": 0.0, "N": np.pi / 2, "W": np.pi, "S": -np.pi / 2}


def _unit(angle: float) -> np.ndarray:
    return np.array([np.cos(angle), np.sin(angle)])


def turn_kind(from_arm: str, to_arm: str) -> str:
    """'left', 'straight' or 'right' for a route entering from ``from_arm`` and leaving by ``to_arm``."""
    heading_in = ARM_DIRECTIONS[from_arm] + np.pi
    delta = float(wrap_angle(ARM_DIRECTIONS[to_arm] - heading_in))
    if abs(delta) < 0.3:
        return "straight"
    return "left" if delta > 0 else "right"


def intersection(cfg: SyntheticWorldConfig) -> RoadLayout:
    """A four-way intersection centred at the origin with one lane each way per arm.

    Arms are named by compass direction (the ego arrives from ``W`` heading +x).
    Lanes ``in_A`` lead into the junction from arm A, ``out_A`` lead away into
    arm A; connectors ``A>B`` join ``in_A`` to ``out_B`` across the junction.
    Anchors: ``stop_A`` (arc length on ``in_A`` of the stop line), ``light_A``
    (pole position), ``crosswalk_A`` (centre point).
    """
    w, h, arm_len = cfg.lane_width, cfg.intersection_half_size, cfg.road_length_ahead
    layout = RoadLayout()
    half = np.array([[-h, -h], [h, -h], [h, h], [-h, h]], dtype=np.float64)
    layout.add(INTERSECTION, half)
    for arm, phi in ARM_DIRECTIONS.items():
        u, n = _unit(phi), _unit(phi + np.pi / 2)
        r_far = arm_len if arm != "W" else cfg.road_length_behind + cfg.road_length_ahead * 0.25
        r = np.linspace(r_far, h, 2)
        inbound = Path(r[:, None] * u + (w / 2) * n)
        outbound = Path(r[::-1, None] * u - (w / 2) * n)
        layout.add_lane(f"in_{arm}", inbound, w, cfg.lane_segment_length)
        layout.add_lane(f"out_{arm}", outbound, w, cfg.lane_segment_length)
        for lo, hi in ((w, w + cfg.walkway_width), (-w - cfg.walkway_width, -w)):
            quad = np.array([h * u + lo * n, r_far * u + lo * n, r_far * u + hi * n, h * u + hi * n])
            layout.add(WALKWAY, quad)
        layout.marks.append(LaneMark(np.array([h * u, r_far * u])))  # centre line
        for side in (w, -w):
            layout.marks.append(LaneMark(np.array([h * u + side * n, r_far * u + side * n])))
        c0, c1 = h + 0.5, h + 4.0
        layout.add(CROSSWALK, np.array([c0 * u - w * n, c1 * u - w * n, c1 * u + w * n, c0 * u + w * n]))
        stop_r = h + 4.5
        layout.add(
            STOP_LINE, np.array([stop_r * u, (stop_r + 0.5) * u, (stop_r + 0.5) * u + w * n, stop_r * u + w * n])
        )
        layout.marks.append(LaneMark(np.array([stop_r * u, stop_r * u + w * n])))
        layout.anchors[f"stop_{arm}"] = np.array([inbound.project(stop_r * u + (w / 2) * n)])
        layout.anchors[f"crosswalk_{arm}"] = 0.5 * (c0 + c1) * u
        layout.anchors[f"light_{arm}"] = (stop_r + 0.5) * u + (w + 0.8) * n
    for a in ARM_DIRECTIONS:
        for b in ARM_DIRECTIONS:
            if a == b:
                continue
            p_in, p_out = layout.paths[f"in_{a}"], layout.paths[f"out_{b}"]
            connector = bezier_path(
                p_in.points[-1], float(p_in.heading(p_in.length)), p_out.points[0], float(p_out.heading(0.0)), step=0.5
            )
            layout.add_lane(f"{a}>{b}", connector, w, segment_length=1e6, layer=LANE_CONNECTOR)
    return layout


def route_through(layout: RoadLayout, from_arm: str, to_arm: str) -> Tuple[Path, float, float]:
    """The ego route in_A + connector A>B + out_B; returns (path, s at junction entry, s at junction exit)."""
    p_in = layout.paths[f"in_{from_arm}"]
    p_c = layout.paths[f"{from_arm}>{to_arm}"]
    p_out = layout.paths[f"out_{to_arm}"]
    path = Path.concatenate(p_in.sub(0.0, p_in.length, 1.0), p_c, p_out.sub(0.0, p_out.length, 1.0))
    return path, p_in.length, p_in.length + p_c.length


def add_roadside_scenery(
    layout: RoadLayout,
    path: Path,
    offset: float,
    side: float,
    rng: np.random.Generator,
    s_range: Optional[Tuple[float, float]] = None,
) -> None:
    """Buildings and trees along ``path``, starting ``offset`` metres to the ``side`` (+1 left, -1 right).

    They are not annotated agents: the sensors see them, the BEV targets do not.
    """
    s0, s1 = s_range if s_range is not None else (0.0, path.length)
    s = s0 + float(rng.uniform(0.0, 8.0))
    while s < s1:
        if rng.random() < 0.6:
            length, width, height = float(rng.uniform(10, 22)), float(rng.uniform(6, 12)), float(rng.uniform(5, 16))
            name = "building"
        else:
            length = width = float(rng.uniform(1.0, 2.0))
            height, name = float(rng.uniform(4.0, 8.0)), "tree"
        centre = s + length / 2
        if centre > s1:
            break
        p = path.position(centre) + path.normal(centre) * side * (offset + width / 2 + float(rng.uniform(0.5, 3.0)))
        heading = float(path.heading(centre))
        layout.scenery.append((name, np.array([p[0], p[1], height / 2, length, width, height, heading])))
        s += length + float(rng.uniform(2.0, 10.0))
