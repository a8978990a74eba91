"""Export the synthetic world in the official OpenScene / nuPlan formats, so NAVSIM's own scripts run on it.

``export_openscene(out, ...)`` writes, for the same scenes as :func:`cophy_agent.synthetic.world.generate_record`::

    navsim_logs/<data split>/<log>.pkl       one log per scene: a list of 15 OpenScene frame dicts
    sensor_blobs/<data split>/<log>/CAM_*/<frame token>.jpg
    sensor_blobs/<data split>/<log>/MergedPointCloud/<frame token>.pcd   (PCD v0.7, binary)
    maps/nuplan-maps-v1.0.json               a version for each of the four nuPlan map locations
    maps/<location>/<version>/map.gpkg       nuPlan's vector layers (lanes, lane graph, roadblocks, ...)
    navhard_two_stage/synthetic_scene_pickles/<token>.pkl, navhard_two_stage/sensor_blobs/...
    cophy_navsim_configs/train_test_split/synthetic_two_stage_tokens/export.yaml
                                             the second-stage scenes of the test logs and the two-stage split's
                                             tokens (``two_stage=False`` skips them; :mod:`.two_stage`)
    cophy_splits.json                        data splits, train / val / test logs and tokens

Point ``OPENSCENE_DATA_ROOT`` at ``out`` and ``NUPLAN_MAPS_ROOT`` at ``out/maps``; the data splits are
``synthetic_trainval`` (train + val scenes) and ``synthetic_test``, with the packaged
``train_test_split=synthetic_trainval`` / ``synthetic_test`` configs, and NAVSIM v2's two-stage split of the test
logs is ``train_test_split=synthetic_two_stage`` (NAVSIM main's ``run_pdm_score.py``).

Global placement: scenes that share a map location are moved (a pure translation) onto a grid,
so that their roads never overlap in the shared map; ids of map objects are renumbered so they are
unique per map.  :func:`exported_records` returns the records exactly as exported (same coordinates and
ids), for comparing NAVSIM's loaded scenes with in-memory ones.

Lane graph: consecutive lane pieces of the synthetic world become one nuPlan lane (nuPlan joins lanes only
through lane connectors); parallel lanes of one direction form one lane group (roadblock); every lane
connector has its own lane-group connector.  As in nuPlan, a lane into a junction ends at its stop line and its
connectors begin there (the piece in between joins the exported intersection, so it stays drivable area); the
slivers that lanes sampled along their own centrelines leave between each other on curves are closed.  Lanes and
connectors carry the scene's cruise speed as their speed limit.  The frames' ``roadblock_ids`` are the roadblocks
along the expert's route.  geopandas (the ``navsim-export`` extra) writes the GPKG files.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import pickle
import sys
from typing import Dict, List, Optional, Sequence, Tuple

import numpy as np
from shapely.geometry import LineString, Point, Polygon
from shapely.ops import unary_union

from cophy_agent.config import SyntheticWorldConfig
from cophy_agent.io_utils import atomic_write_bytes, atomic_write_text, read_json
from cophy_agent.synthetic import roads, sensors
from cophy_agent.synthetic.blobs import (  # noqa: F401 (JPEG_QUALITY, decode_pcd: re-exported)
    JPEG_QUALITY,
    LIDAR_FOLDER,
    camera_folder,
    decode_pcd,
    encode_jpeg,
    encode_pcd,
)
from cophy_agent.synthetic.world import (
    MAP_LOCATIONS,
    SceneRecord,
    frame_annotations,
    generate_record,
    render_frame_sensors,
)

MAP_VERSION = "nuplan-maps-v1.0"  # fixed in NAVSIM (Scene._build_map_api)
LOCATION_MAP_VERSION = "synthetic-1.0"
# UTM zones of the real nuPlan cities; the layers are written in this CRS, so reading them is the identity.
LOCATION_CRS = {
    "sg-one-north": "EPSG:32648",
    "us-ma-boston": "EPSG:32619",
    "us-nv-las-vegas-strip": "EPSG:32611",
    "us-pa-pittsburgh-hazelwood": "EPSG:32617",
}
TRAINVAL_SPLIT = "synthetic_trainval"
TEST_SPLIT = "synthetic_test"
DATA_SPLIT_OF = {"train": TRAINVAL_SPLIT, "val": TRAINVAL_SPLIT, "test": TEST_SPLIT}
SPLITS_FILE = "cophy_splits.json"
FORMAT = "cophy-openscene-export-v1"
SLOT_SPACING = 2000.0  # metres between the current ego positions of scenes sharing a map
SPEED_LIMIT_MPS = 15.0  # lanes of records that do not say their expert's cruise speed (see speed_limit_of)
# Every log holds one simulated scene plus EXTRA_FRAMES more future frames, so a test log yields two scenes
# 0.5 s apart (frame_interval 1): NAVSIM v2's one-stage scoring pairs adjacent scenes for its two-frame comfort.
EXTRA_FRAMES = 1
_JOIN_TOL = 1e-3  # metres: lane pieces / connectors whose end and start points meet
_ROUTE_TOL = 1.0  # metres: a lane is on the route when enough route points are this close to its centreline
_GAP_TOL = 0.1  # metres: slivers between lane polygons up to twice this wide are closed (see _close_lane_gaps)

GEOPANDAS_HINT = (
    "the nuPlan map export needs geopandas: pip install 'cophy-agent[navsim-export]' "
    "(NAVSIM's environments already have it)"
)


def _require_geopandas():
    try:
        import geopandas
        import pandas
    except ImportError as error:
        raise ImportError(f"{GEOPANDAS_HINT} ({error})") from error
    return geopandas, pandas


# ----------------------------------------------------------------------------- placement and ids
def relocate_record(record: SceneRecord, offset: np.ndarray, id_map: Dict[str, str], log_name: str) -> SceneRecord:
    """The record translated by ``offset`` (2,), with map-object ids renamed by ``id_map`` and a new log name."""
    offset = np.asarray(offset, dtype=np.float64)

    def shift(points: np.ndarray) -> np.ndarray:
        out = np.array(points, dtype=np.float64, copy=True)
        out[..., :2] += offset
        return out

    elements = [
        roads.MapElement(id_map[e.id], e.layer, shift(e.polygon), None if e.centerline is None else shift(e.centerline))
        for e in record.map_elements
    ]
    return dataclasses.replace(
        record,
        log_name=log_name,
        ego_poses=shift(record.ego_poses),
        actor_poses=shift(record.actor_poses),
        map_elements=elements,
        lane_marks=[roads.LaneMark(shift(m.points), m.dashed) for m in record.lane_marks],
        light_states={id_map[k]: v for k, v in record.light_states.items()},
        light_poles=[(shift(np.asarray(p)), red) for p, red in record.light_poles],
        route=shift(record.route),
        scenery_boxes=shift(record.scenery_boxes),
    )


def log_name_of(record: SceneRecord) -> str:
    """One log per scene: ``synthetic-<split>-seed<seed>-<index>``."""
    return f"synthetic-{record.split}-seed{record.seed}-{record.index:05d}"


class _FidCounter:
    def __init__(self, start: int = 1):
        self.value = start

    def __call__(self) -> int:
        self.value += 1
        return self.value


def _next_fids(records: Sequence[SceneRecord]) -> Dict[str, int]:
    """The first fid not used by the placed records, per map."""
    out: Dict[str, int] = {}
    for record in records:
        used = max((int(e.id) for e in record.map_elements), default=1)
        out[record.map_name] = max(out.get(record.map_name, 2), used + 1)
    return out


def place_records(records: Sequence[SceneRecord]) -> Tuple[List[SceneRecord], Dict[str, int]]:
    """Records moved onto a per-map grid with ids unique per map; returns them and the next free fid per map."""
    slots: Dict[str, int] = {}
    counters: Dict[str, _FidCounter] = {}
    placed = []
    for record in records:
        slot = slots.get(record.map_name, 0)
        slots[record.map_name] = slot + 1
        counter = counters.setdefault(record.map_name, _FidCounter())
        current = record.ego_poses[record.current_index, :2]
        offset = np.array([slot * SLOT_SPACING, 0.0]) - current
        id_map = {e.id: str(counter()) for e in record.map_elements}
        placed.append(relocate_record(record, offset, id_map, log_name_of(record)))
    return placed, {name: c.value + 1 for name, c in counters.items()}


# ----------------------------------------------------------------------------- lane graph
@dataclasses.dataclass
class _Lane:
    """A nuPlan lane (merged lane pieces) or lane connector."""

    fid: int
    centerline: np.ndarray  # (P, 2)
    polygon: Polygon
    is_connector: bool
    piece_ids: List[str]
    group: int = -1  # lane_group_fid or lane_group_connector_fid
    lane_index: int = 0
    exit_lane: int = -1  # connectors: the lane it leaves
    entry_lane: int = -1  # connectors: the lane it enters
    junction_stub: Optional[Polygon] = None  # lanes cut at a stop line: the piece their connectors took over

    @property
    def width(self) -> float:
        length = LineString(self.centerline).length
        return float(self.polygon.area / max(length, 1e-6))


def _heading(points: np.ndarray, at_end: bool) -> float:
    d = points[-1] - points[-2] if at_end else points[1] - points[0]
    return math.atan2(d[1], d[0])


def _as_polygon(geometry) -> Polygon:
    geometry = geometry.buffer(0)
    if geometry.geom_type == "MultiPolygon":
        geometry = max(geometry.geoms, key=lambda g: g.area)
    return geometry


def build_lane_graph(record: SceneRecord, next_fid: _FidCounter) -> List[_Lane]:
    """nuPlan lanes (consecutive pieces merged) and connectors of one record, linked end to start."""
    pieces = [e for e in record.map_elements if e.layer == roads.LANE and e.centerline is not None]
    following: Dict[str, roads.MapElement] = {}
    has_previous = set()
    for a in pieces:
        for b in pieces:
            if a is not b and np.linalg.norm(a.centerline[-1] - b.centerline[0]) < _JOIN_TOL:
                following[a.id] = b
                has_previous.add(b.id)
    lanes: List[_Lane] = []
    for start in pieces:
        if start.id in has_previous:
            continue
        chain = [start]
        while chain[-1].id in following:
            chain.append(following[chain[-1].id])
        points = np.concatenate([chain[0].centerline] + [p.centerline[1:] for p in chain[1:]])
        polygon = _as_polygon(unary_union([Polygon(p.polygon).buffer(0) for p in chain]))
        lanes.append(_Lane(next_fid(), points, polygon, False, [p.id for p in chain]))
    _close_lane_gaps(lanes)
    connectors = []
    for element in record.map_elements:
        if element.layer != roads.LANE_CONNECTOR or element.centerline is None:
            continue
        lane = _Lane(int(element.id), element.centerline, _as_polygon(Polygon(element.polygon)), True, [element.id])
        for other in lanes:
            if np.linalg.norm(other.centerline[-1] - element.centerline[0]) < _JOIN_TOL:
                lane.exit_lane = other.fid
            if np.linalg.norm(other.centerline[0] - element.centerline[-1]) < _JOIN_TOL:
                lane.entry_lane = other.fid
        if lane.exit_lane < 0 or lane.entry_lane < 0:
            raise ValueError(f"lane connector {element.id} of scene {record.token} does not join two lanes")
        connectors.append(lane)
    _start_connectors_at_stop_lines(record, lanes, connectors)
    _group_parallel_lanes(lanes, next_fid)
    for connector in connectors:
        connector.group = next_fid()
    return lanes + connectors


def _start_connectors_at_stop_lines(record: SceneRecord, lanes: List[_Lane], connectors: List[_Lane]) -> None:
    """Cut each lane that leads into a junction at its stop line; its connectors begin there (as in nuPlan).

    The world's lanes end at the junction's edge, past the crosswalk, and its stop lines lie before the crosswalk;
    NAVSIM stops at the start of a red lane connector, so PDM-Closed (which normalises ego progress) stopped on the
    crosswalk, 5 m past the line where the world's drivers stop.  The piece between the stop line and the junction
    moves from the lane to every connector leaving it, and is kept as ``junction_stub`` (drivable area: the
    exported intersection covers it, as nuPlan's intersections reach the stop lines).
    """
    stop_lines = [Polygon(e.polygon) for e in record.map_elements if e.layer == roads.STOP_LINE]
    for lane in lanes:
        leaving = [c for c in connectors if c.exit_lane == lane.fid]
        if not leaving:
            continue
        line = LineString(lane.centerline)
        crossing = [stop for stop in stop_lines if stop.intersects(line)]
        if not crossing:
            continue
        s_cut = min(line.project(Point(v)) for stop in crossing for v in np.asarray(stop.exterior.coords))
        if not 0.5 < s_cut < line.length - 0.5:
            continue
        s_points = np.array([line.project(Point(v)) for v in lane.centerline])  # (P,)
        cut = np.array(line.interpolate(s_cut).coords[0])  # (2,)
        ahead = lane.centerline[min(int(np.searchsorted(s_points, s_cut + 1e-6)), len(lane.centerline) - 1)]
        direction = (ahead - cut) / max(float(np.linalg.norm(ahead - cut)), 1e-9)
        normal = np.array([-direction[1], direction[0]])
        far = 1e4
        behind = Polygon(
            [cut + far * normal, cut - far * normal, cut - far * (normal + direction), cut + far * (normal - direction)]
        )
        stub_line = np.concatenate([cut[None], lane.centerline[s_points > s_cut + 1e-6]])  # (Q, 2)
        stub = lane.polygon.difference(behind).intersection(LineString(stub_line).buffer(2.0 * lane.width))
        lane.centerline = np.concatenate([lane.centerline[s_points < s_cut - 1e-6], cut[None]])
        lane.polygon = _as_polygon(lane.polygon.intersection(behind))
        lane.junction_stub = _as_polygon(stub)
        for connector in leaving:
            connector.centerline = np.concatenate([stub_line[:-1], connector.centerline])
            connector.polygon = _as_polygon(unary_union([lane.junction_stub, connector.polygon]))


def _close_lane_gaps(lanes: List[_Lane], tol: float = _GAP_TOL) -> None:
    """Give the slivers between adjacent lane polygons to the nearest lane, so that the road has no holes.

    Each lane's polygon is sampled along its own centreline, so on curves neighbouring lanes' edges are different
    polylines with slivers (centimetres) between them; NAVSIM's drivable-area check needs every corner of the ego box
    inside a roadblock or intersection, and a corner in a sliver counted as leaving the road (DAC 0 for the logged
    human on curved roads).  The road's outline is kept: the slivers are what a closing by ``tol`` adds.
    """
    if len(lanes) < 2:
        return
    union = unary_union([lane.polygon for lane in lanes])
    closed = union.buffer(tol, join_style=2).buffer(-tol, join_style=2)  # join_style 2: mitre, keeps corners
    gaps = closed.difference(union)
    pieces = [g for g in getattr(gaps, "geoms", [gaps]) if g.geom_type == "Polygon" and g.area > 1e-6]
    for piece in pieces:
        nearest = min(lanes, key=lambda lane: lane.polygon.distance(piece))
        # a millimetre more, so that the sliver overlaps both lanes it lies between (it only touches them)
        nearest.polygon = _as_polygon(unary_union([nearest.polygon, piece.buffer(1e-3, join_style=2)]))


def _group_parallel_lanes(lanes: List[_Lane], next_fid: _FidCounter) -> None:
    """Lanes starting side by side with the same heading share a lane group; lane_index 0 is the leftmost."""
    remaining = list(lanes)
    while remaining:
        seed = remaining.pop(0)
        h = _heading(seed.centerline, at_end=False)
        forward, left = np.array([math.cos(h), math.sin(h)]), np.array([-math.sin(h), math.cos(h)])
        members = [seed]
        for other in list(remaining):
            d = other.centerline[0] - seed.centerline[0]
            dh = abs((_heading(other.centerline, at_end=False) - h + math.pi) % (2 * math.pi) - math.pi)
            if dh < 0.2 and abs(float(d @ forward)) < 1.0 and abs(float(d @ left)) < 20.0:
                members.append(other)
                remaining.remove(other)
        group = next_fid()
        members.sort(key=lambda lane: -float((lane.centerline[0] - seed.centerline[0]) @ left))
        for index, lane in enumerate(members):
            lane.group, lane.lane_index = group, index


def route_roadblocks(record: SceneRecord, lanes: Sequence[_Lane]) -> List[str]:
    """Roadblock (lane group) ids along the expert's route, in driving order."""
    route = np.asarray(record.route, dtype=np.float64)
    if len(route) < 2:
        return []
    route_line = LineString(route)
    hits = []
    for lane in lanes:
        line = LineString(lane.centerline)
        close = [
            i
            for i, p in enumerate(route)
            if line.distance(Point(p)) < _ROUTE_TOL
            and i + 1 < len(route)
            and _aligned(lane.centerline, route[i], route[i + 1] - route[i])
        ]
        if len(close) >= 2 or (close and line.length < 3.0):
            hits.append((route_line.project(Point(route[close[0]])), lane))
    hits.sort(key=lambda hit: hit[0])
    # a connector near the route's points is on it only where it joins route lanes at both ends: its siblings
    # (the other turns from the same lane, or the other arms into the same lane) share one end with the route and
    # are near it there, and listing them broke the route for NAVSIM (PDM's route correction stops at the first
    # two roadblocks that do not connect, so the exit lane of a turn counted as oncoming traffic, DDC < 1)
    group_of = {lane.fid: lane.group for lane in lanes}
    plain = [s for s, lane in hits if not lane.is_connector]  # sorted: the route's lanes, in driving order
    on_route = {lane.group for _, lane in hits if not lane.is_connector}
    ordered = []
    for position, lane in hits:
        if lane.is_connector:
            before, after = bool(plain) and plain[0] < position, bool(plain) and plain[-1] > position
            if (before and group_of.get(lane.exit_lane) not in on_route) or (
                after and group_of.get(lane.entry_lane) not in on_route
            ):
                continue
        if str(lane.group) not in ordered:
            ordered.append(str(lane.group))
    return ordered


def _aligned(centerline: np.ndarray, point: np.ndarray, direction: np.ndarray) -> bool:
    i = int(np.argmin(np.linalg.norm(centerline - point, axis=1)))
    j = min(i + 1, len(centerline) - 1)
    seg = centerline[j] - centerline[max(j - 1, 0)]
    norm = np.linalg.norm(seg) * np.linalg.norm(direction)
    return norm > 0 and float(seg @ direction) / norm > 0.5


# ----------------------------------------------------------------------------- map writing
def _boundaries(lane: _Lane, next_fid: _FidCounter) -> List[Tuple[int, LineString]]:
    line = LineString(lane.centerline)
    half = lane.width / 2.0
    out = []
    for side in (half, -half):  # left (positive offset), then right
        curve = line.offset_curve(side)
        if curve.is_empty or curve.geom_type != "LineString":
            curve = LineString(lane.centerline + side * 0.0)
        out.append((next_fid(), curve))
    return out


# the nuPlan vector layers written to map.gpkg, in order
MAP_LAYERS = (
    "lanes_polygons",
    "lane_groups_polygons",
    "lane_connectors",
    "gen_lane_connectors_scaled_width_polygons",
    "lane_group_connectors",
    "baseline_paths",
    "boundaries",
    "intersections",
    "stop_polygons",
    "crosswalks",
    "walkways",
    "carpark_areas",
    "generic_drivable_areas",
    "road_segments",
)
# the map elements written as polygon layers: element layer -> nuPlan layer
_ELEMENT_LAYERS = {
    roads.INTERSECTION: "intersections",
    roads.CROSSWALK: "crosswalks",
    roads.WALKWAY: "walkways",
    roads.STOP_LINE: "stop_polygons",
}


def speed_limit_of(record: SceneRecord) -> float:
    """The speed limit (m/s) of a scene's lanes: the cruise speed its expert holds on a free road.

    PDM-Closed, which NAVSIM's ego progress is normalised by, drives at the lane's speed limit; one limit for every
    scene (15 m/s) had it outpace the world's drivers (cruising at 6 to 15 m/s by scene) on free roads, and the
    logged human lost ego progress for keeping to the speed of its own world.
    """
    cruise = record.facts.get("cruise")
    return float(cruise) if isinstance(cruise, (int, float)) and cruise > 0 else SPEED_LIMIT_MPS


def map_tables(records: Sequence[SceneRecord], first_fid: int) -> Tuple[Dict[str, List[dict]], Dict[str, List[str]]]:
    """Rows of every nuPlan vector layer for the records of one map, and the route roadblocks per scene token."""
    next_fid = _FidCounter(first_fid)
    t: Dict[str, List[dict]] = {name: [] for name in MAP_LAYERS}
    routes: Dict[str, List[str]] = {}
    for record in records:
        lanes = build_lane_graph(record, next_fid)
        groups: Dict[int, List[_Lane]] = {}
        for lane in lanes:
            groups.setdefault(lane.group, []).append(lane)
            _add_lane_rows(t, lane, next_fid, speed_limit_of(record))
        intersections = [e for e in record.map_elements if e.layer == roads.INTERSECTION]
        intersection_fid = int(intersections[0].id) if intersections else -1
        _add_group_rows(t, groups, {lane.fid: lane for lane in lanes}, intersection_fid, next_fid)
        _add_element_rows(t, record, [lane.junction_stub for lane in lanes if lane.junction_stub is not None])
        routes[record.token] = route_roadblocks(record, [lane for lane in lanes])
    return t, routes


def _add_lane_rows(t: Dict[str, List[dict]], lane: _Lane, next_fid: _FidCounter, speed_limit: float) -> None:
    """The rows of one lane or lane connector: its two boundaries, its baseline path, and its lane polygon or its
    connector line and scaled-width polygon (fids drawn in that order); ``speed_limit`` in m/s."""
    (left_fid, left), (right_fid, right) = _boundaries(lane, next_fid)
    t["boundaries"] += [{"fid": left_fid, "geometry": left}, {"fid": right_fid, "geometry": right}]
    t["baseline_paths"].append(
        {
            "fid": next_fid(),
            "lane_fid": -1 if lane.is_connector else lane.fid,
            "lane_connector_fid": lane.fid if lane.is_connector else -1,
            "geometry": LineString(lane.centerline),
        }
    )
    common = {"speed_limit_mps": float(speed_limit)}
    if lane.is_connector:
        t["lane_connectors"].append(
            {
                "fid": lane.fid,
                "exit_lane_fid": lane.exit_lane,
                "entry_lane_fid": lane.entry_lane,
                "lane_group_connector_fid": lane.group,
                "traffic_light_stop_line_fids": "",
                **common,
                "geometry": LineString(lane.centerline),
            }
        )
        t["gen_lane_connectors_scaled_width_polygons"].append(
            {
                "fid": next_fid(),
                "lane_connector_fid": lane.fid,
                "left_boundary_fid": left_fid,
                "right_boundary_fid": right_fid,
                "geometry": lane.polygon,
            }
        )
    else:
        t["lanes_polygons"].append(
            {
                "fid": lane.fid,
                "lane_fid": lane.fid,
                "lane_group_fid": lane.group,
                "lane_index": lane.lane_index,
                "left_boundary_fid": left_fid,
                "right_boundary_fid": right_fid,
                **common,
                "geometry": lane.polygon,
            }
        )


def _add_group_rows(
    t: Dict[str, List[dict]],
    groups: Dict[int, List[_Lane]],
    by_fid: Dict[int, _Lane],
    intersection_fid: int,
    next_fid: _FidCounter,
) -> None:
    """One row per lane group (group fid -> its lanes): a lane group connector between the groups its first
    connector joins, or a lane group polygon and its road segment."""
    for group, members in groups.items():
        polygon = _as_polygon(unary_union([m.polygon for m in members]))
        if members[0].is_connector:
            t["lane_group_connectors"].append(
                {
                    "fid": group,
                    "from_lane_group_fid": by_fid[members[0].exit_lane].group,
                    "to_lane_group_fid": by_fid[members[0].entry_lane].group,
                    "intersection_fid": intersection_fid,
                    "geometry": polygon,
                }
            )
        else:
            t["lane_groups_polygons"].append({"fid": group, "geometry": polygon})
            t["road_segments"].append({"fid": next_fid(), "geometry": polygon})


def _add_element_rows(t: Dict[str, List[dict]], record: SceneRecord, junction_stubs: Sequence[Polygon] = ()) -> None:
    """The record's intersections (grown by ``junction_stubs``, the lane pieces between stop lines and the junction),
    crosswalks, walkways and stop lines as polygon rows."""
    for element in record.map_elements:
        name = _ELEMENT_LAYERS.get(element.layer)
        if name is None:
            continue
        polygon = Polygon(element.polygon)
        if name == "intersections" and junction_stubs:
            polygon = unary_union([polygon.buffer(0)] + [stub.buffer(1e-3, join_style=2) for stub in junction_stubs])
        row = {"fid": int(element.id), "geometry": _as_polygon(polygon)}
        if name == "stop_polygons":
            row["stop_polygon_type_fid"] = 3  # StopLineType.TRAFFIC_LIGHT
        if name == "intersections":
            row["intersection_type_fid"] = 1
        t[name].append(row)


def write_map(maps_root: str, location: str, tables: Dict[str, List[dict]]) -> str:
    """Write ``<maps_root>/<location>/<version>/map.gpkg`` with the ``meta`` table and every vector layer."""
    gpd, pd = _require_geopandas()
    crs = LOCATION_CRS[location]
    folder = os.path.join(maps_root, location, LOCATION_MAP_VERSION)
    os.makedirs(folder, exist_ok=True)
    path = os.path.join(folder, "map.gpkg")
    if os.path.exists(path):
        os.remove(path)
    meta = pd.DataFrame({"key": ["projectedCoordSystem", "version"], "value": [crs, LOCATION_MAP_VERSION]})
    gpd.GeoDataFrame(meta).to_file(path, layer="meta", driver="GPKG", engine="pyogrio")
    for name, rows in tables.items():
        if not rows:  # an empty layer still needs its columns: a far-away placeholder row keeps the schema simple
            rows = [_placeholder_row(name)]
        frame = gpd.GeoDataFrame(pd.DataFrame(rows), geometry="geometry", crs=crs)
        frame.to_file(path, layer=name, driver="GPKG", engine="pyogrio")
    return path


_PLACEHOLDER_COLUMNS = {
    "lanes_polygons": ("lane_fid", "lane_group_fid", "lane_index", "left_boundary_fid", "right_boundary_fid"),
    "lane_connectors": ("exit_lane_fid", "entry_lane_fid", "lane_group_connector_fid"),
    "gen_lane_connectors_scaled_width_polygons": ("lane_connector_fid", "left_boundary_fid", "right_boundary_fid"),
    "lane_group_connectors": ("from_lane_group_fid", "to_lane_group_fid", "intersection_fid"),
    "baseline_paths": ("lane_fid", "lane_connector_fid"),
    "stop_polygons": ("stop_polygon_type_fid",),
    "intersections": ("intersection_type_fid",),
}
_LINE_LAYERS = ("lane_connectors", "baseline_paths", "boundaries")


def _placeholder_row(name: str) -> dict:
    """A tiny object 1e6 m away (fid 1, which ``place_records`` never hands out)."""
    far = 1e6
    geometry = (
        LineString([(far, far), (far + 1.0, far)])
        if name in _LINE_LAYERS
        else Polygon([(far, far), (far + 1, far), (far + 1, far + 1), (far, far + 1)])
    )
    row = {"fid": 1, "geometry": geometry}
    row.update({column: -1 for column in _PLACEHOLDER_COLUMNS.get(name, ())})
    if name in ("lanes_polygons", "lane_connectors"):
        row["speed_limit_mps"] = SPEED_LIMIT_MPS
    if name == "lane_connectors":
        row["traffic_light_stop_line_fids"] = ""
    return row


def write_map_version_file(maps_root: str) -> str:
    """``nuplan-maps-v1.0.json``: the version of each of the four locations (all are written)."""
    content = {location: {"version": LOCATION_MAP_VERSION} for location in MAP_LOCATIONS}
    return atomic_write_text(os.path.join(maps_root, f"{MAP_VERSION}.json"), json.dumps(content, indent=2))


# ----------------------------------------------------------------------------- logs and sensors
def yaw_quaternion(heading: float) -> np.ndarray:
    """Quaternion (w, x, y, z) of a rotation by ``heading`` about z."""
    return np.array([math.cos(heading / 2.0), 0.0, 0.0, math.sin(heading / 2.0)], dtype=np.float64)


def frame_dicts(
    record: SceneRecord, cfg: SyntheticWorldConfig, roadblock_ids: List[str], sensor_config, blob_root: str
) -> List[dict]:
    """The OpenScene frame dicts of one scene; writes the sensors ``sensor_config`` asks for under ``blob_root``."""
    rig = sensors.camera_rig(cfg)
    frames = []
    lights = [(int(cid), bool(red)) for cid, red in sorted(record.light_states.items())]
    for f in range(record.num_frames):
        token = record.frame_tokens[f]
        x, y, heading = (float(v) for v in record.ego_poses[f])
        annotations = frame_annotations(record, f, cfg)
        names = _sensors_at_log_frame(sensor_config, f, record.num_history_frames)
        cameras, lidar = render_frame_sensors(record, f, names, cfg)
        cams = {}
        for name in sensors.CAMERA_NAMES:
            spec = rig[name]
            rel = f"{record.log_name}/{camera_folder(name)}/{token}.jpg"
            cams[camera_folder(name)] = {
                "data_path": rel,
                "sensor2lidar_rotation": spec.sensor2lidar_rotation,
                "sensor2lidar_translation": spec.sensor2lidar_translation,
                "cam_intrinsic": spec.intrinsics,
                "distortion": spec.distortion,
            }
            if name in names:
                atomic_write_bytes(os.path.join(blob_root, rel), encode_jpeg(getattr(cameras, name).image, name, token))
        lidar_rel = f"{record.log_name}/{LIDAR_FOLDER}/{token}.pcd"
        if "lidar_pc" in names:
            atomic_write_bytes(os.path.join(blob_root, lidar_rel), encode_pcd(lidar.lidar_pc))
        ego2global = np.eye(4)
        c, s = math.cos(heading), math.sin(heading)
        ego2global[:2, :2] = [[c, -s], [s, c]]
        ego2global[:2, 3] = [x, y]
        frames.append(
            {
                "token": token,
                "frame_idx": f,
                "timestamp": int(record.timestamps[f]),
                "log_name": record.log_name,
                "log_token": record.log_name,
                "scene_name": record.scene_token,
                "scene_token": record.scene_token,
                "map_location": record.map_name,
                "roadblock_ids": list(roadblock_ids),
                "traffic_lights": lights,
                "vehicle_name": "synthetic",
                "can_bus": np.zeros(18, dtype=np.float64),
                "lidar_path": lidar_rel,
                "lidar2ego_translation": np.zeros(3),
                "lidar2ego_rotation": np.array([1.0, 0.0, 0.0, 0.0]),
                "ego2global_translation": np.array([x, y, 0.0], dtype=np.float64),
                "ego2global_rotation": yaw_quaternion(heading),
                "ego2global": ego2global,
                "ego_dynamic_state": [
                    float(record.ego_velocity[f, 0]),
                    float(record.ego_velocity[f, 1]),
                    float(record.ego_acceleration[f, 0]),
                    float(record.ego_acceleration[f, 1]),
                ],
                "driving_command": record.driving_command.astype(np.int64),
                "cams": cams,
                "anns": {
                    "gt_boxes": np.asarray(annotations.boxes, dtype=np.float64),
                    "gt_names": np.array(annotations.names, dtype=object),
                    "gt_velocity_3d": np.asarray(annotations.velocity_3d, dtype=np.float64),
                    "instance_tokens": np.array(annotations.instance_tokens, dtype=object),
                    "track_tokens": np.array(annotations.track_tokens, dtype=object),
                },
            }
        )
    return frames


def _sensors_at_log_frame(sensor_config, frame: int, num_history: int) -> List[str]:
    """Sensors needed at log frame ``frame`` by any scene of the log (scenes start at frames 0..EXTRA_FRAMES)."""
    if sensor_config is None:
        return []
    names: List[str] = []
    for start in range(EXTRA_FRAMES + 1):
        if 0 <= frame - start < num_history:
            names += [n for n in sensor_config.get_sensors_at_iteration(frame - start) if n not in names]
    return names


def scene_tokens(record: SceneRecord) -> List[str]:
    """Tokens (current frames) of the scenes NAVSIM extracts from an exported log with frame_interval 1."""
    first = record.num_history_frames - 1
    return list(record.frame_tokens[first : first + 1 + EXTRA_FRAMES])


def simulation_config(cfg: SyntheticWorldConfig) -> SyntheticWorldConfig:
    """The world config the export simulates with: EXTRA_FRAMES more future frames (same scenes otherwise)."""
    return cfg.replace(num_future_frames=cfg.num_future_frames + EXTRA_FRAMES)


# ----------------------------------------------------------------------------- the export
def _truncated(record: SceneRecord, num_frames: int) -> SceneRecord:
    """The first ``num_frames`` frames of a record (the simulation does not depend on the horizon)."""
    if record.num_frames == num_frames:
        return record
    return dataclasses.replace(
        record,
        frame_tokens=record.frame_tokens[:num_frames],
        timestamps=record.timestamps[:num_frames],
        ego_poses=record.ego_poses[:num_frames],
        ego_velocity=record.ego_velocity[:num_frames],
        ego_acceleration=record.ego_acceleration[:num_frames],
        actor_poses=record.actor_poses[:, :num_frames],
        actor_speeds=record.actor_speeds[:, :num_frames],
    )


def _simulated_records(
    cfg: SyntheticWorldConfig, seed: int, counts: Dict[str, int], test_future_frames: int = 0
) -> List[SceneRecord]:
    """Placed records of every split; test records simulated with ``test_future_frames`` future frames when that is
    more than a log holds (the two-stage split's follow-ups need 8.5 s past the first scene)."""
    sim = simulation_config(cfg)
    long = sim.replace(num_future_frames=max(sim.num_future_frames, test_future_frames))
    raw = [
        generate_record(long if split == "test" else sim, seed, split, i)
        for split, n in counts.items()
        for i in range(int(n))
    ]
    return place_records(raw)[0]


def exported_records(cfg: SyntheticWorldConfig, seed: int, counts: Dict[str, int]) -> List[SceneRecord]:
    """The records :func:`export_openscene` writes for these settings (placed and renumbered as on disk).

    They have ``num_future_frames + EXTRA_FRAMES`` future frames; the first frames equal those of
    ``generate_record(cfg, ...)`` exactly (the simulation does not depend on the horizon).
    """
    return _simulated_records(cfg, seed, counts)


def export_openscene(
    out: str,
    cfg: SyntheticWorldConfig,
    seed: int,
    counts: Dict[str, int],
    sensor_config=None,
    progress: bool = True,
    two_stage: bool = True,
) -> Dict:
    """Write logs, sensor blobs, nuPlan maps and ``cophy_splits.json`` for ``counts[split]`` scenes per split.

    With ``two_stage`` (and test scenes), also the second-stage scenes of NAVSIM v2's two-stage split of the test
    logs and its tokens (:mod:`cophy_agent.synthetic.two_stage`; ``train_test_split=synthetic_two_stage``).
    """
    from cophy_agent.synthetic import two_stage as ts

    _require_geopandas()  # fail before any scene is simulated
    unknown = set(counts) - set(DATA_SPLIT_OF)
    if unknown:
        raise ValueError(f"unknown splits {sorted(unknown)}; use train, val and test")
    two_stage = two_stage and int(counts.get("test", 0)) > 0
    simulated = _simulated_records(cfg, seed, counts, ts.FUTURE_FRAMES_NEEDED if two_stage else 0)
    log_frames = simulation_config(cfg).num_frames
    records = [_truncated(r, log_frames) for r in simulated]
    _refuse_foreign_logs(out, records)
    plans = {r.token: ts.plan_second_stage(r, cfg) for r in simulated if two_stage and r.split == "test"}
    _refuse_foreign_follow_ups(
        out, {t for r in simulated if r.token in plans for t in ts.planned_tokens(plans[r.token][0], r)}
    )
    next_fids = _next_fids(records)
    maps_root = os.path.join(out, "maps")
    write_map_version_file(maps_root)
    routes: Dict[str, List[str]] = {}
    for location in MAP_LOCATIONS:
        on_map = [r for r in records if r.map_name == location]
        tables, location_routes = map_tables(on_map, next_fids.get(location, 2) + 1)
        routes.update(location_routes)
        write_map(maps_root, location, tables)
    logs: Dict[str, List[str]] = {"train": [], "val": [], "test": []}
    tokens: Dict[str, List[str]] = {"train": [], "val": [], "test": []}
    no_route = []
    follow_ups = []
    for i, (record, long_record) in enumerate(zip(records, simulated)):
        data_split = DATA_SPLIT_OF[record.split]
        blob_root = os.path.join(out, "sensor_blobs", data_split)
        frames = frame_dicts(record, cfg, routes[record.token], sensor_config, blob_root)
        path = os.path.join(out, "navsim_logs", data_split, f"{record.log_name}.pkl")
        atomic_write_bytes(path, pickle.dumps(frames, protocol=pickle.HIGHEST_PROTOCOL))
        logs[record.split].append(record.log_name)
        tokens[record.split] += scene_tokens(record) if record.split == "test" else [record.token]
        if not routes[record.token]:
            no_route.append(record.token)
        if record.token in plans:
            runs = plans[record.token][0]
            follow_ups.append(ts.write_second_stage(out, long_record, runs, cfg, routes[record.token], sensor_config))
        if progress:
            print(f"\rexported {i + 1}/{len(records)} scenes", end="", file=sys.stderr, flush=True)
    if progress:
        print(file=sys.stderr)
    summary = {
        "format": FORMAT,
        "seed": int(seed),
        "counts": {k: int(v) for k, v in counts.items()},
        "camera_hw": list(cfg.camera_hw),
        "data_splits": {"train": TRAINVAL_SPLIT, "val": TRAINVAL_SPLIT, "test": TEST_SPLIT},
        "train_logs": logs["train"],
        "val_logs": logs["val"],
        "test_logs": logs["test"],
        "tokens": tokens,
        "scenes_without_route": no_route,
        "env": {"OPENSCENE_DATA_ROOT": os.path.abspath(out), "NUPLAN_MAPS_ROOT": os.path.abspath(maps_root)},
    }
    if two_stage:
        split_tokens = ts.write_split_files(out, follow_ups)
        summary["two_stage"] = {
            "split": ts.TWO_STAGE_SPLIT,
            "variants": [dataclasses.asdict(v) for v in ts.VARIANTS],
            "first_stage_tokens": split_tokens["first_stage"],
            "synthetic_tokens": split_tokens["synthetic"],
            "dropped_variants": {t: plan[1] for t, plan in plans.items() if plan[1]},
            "tokens_file": os.path.abspath(ts.tokens_file(out)),
        }
    atomic_write_text(os.path.join(out, SPLITS_FILE), json.dumps(summary, indent=2))
    return summary


def _refuse_foreign_follow_ups(out: str, planned: set) -> None:
    """NAVSIM reads every synthetic scene of the folder: refuse one holding scenes this export would not write."""
    from cophy_agent.synthetic import two_stage as ts

    folder = os.path.join(out, ts.SYNTHETIC_ROOT, ts.SCENES_FOLDER)
    if not os.path.isdir(folder):
        return
    foreign = sorted(n for n in os.listdir(folder) if n.endswith(".pkl") and n[: -len(".pkl")] not in planned)
    if foreign:
        raise ValueError(
            f"{folder} already holds {len(foreign)} synthetic scenes that this export does not write (e.g. "
            f"{foreign[0]}); NAVSIM would read them too: use an empty --navsim-out folder or the same settings"
        )


def _refuse_foreign_logs(out: str, records: Sequence[SceneRecord]) -> None:
    """NAVSIM loads every log of a data split: refuse a folder holding logs this export would not write."""
    planned = {(DATA_SPLIT_OF[r.split], f"{r.log_name}.pkl") for r in records}
    for split in set(DATA_SPLIT_OF.values()):
        folder = os.path.join(out, "navsim_logs", split)
        if not os.path.isdir(folder):
            continue
        foreign = sorted(n for n in os.listdir(folder) if n.endswith(".pkl") and (split, n) not in planned)
        if foreign:
            raise ValueError(
                f"{folder} already holds {len(foreign)} logs that this export does not write (e.g. {foreign[0]}); "
                "NAVSIM would load them too: use an empty --navsim-out folder or the same settings"
            )


def write_caption_priors(folder: str, cfg: SyntheticWorldConfig, seed: int, counts: Dict[str, int], encoder) -> str:
    """A prior store (token -> encoded scene description, the embedded teacher's C) for every exported scene.

    ``encoder`` is a ``cophy_agent.cognition.text_encoder.TextEncoder`` (MiniLM needs the ``text`` extra).
    The second scene of a test log gets its log's description.
    """
    from cophy_agent.cognition.prior_store import write_prior_store

    tokens, texts = [], []
    for record in exported_records(cfg, seed, counts):
        for token in scene_tokens(record) if record.split == "test" else [record.token]:
            tokens.append(token)
            texts.append(record.description)
    return write_prior_store(folder, tokens, texts, encoder.encode(texts), encoder.encoder_id)


def expert_vocabulary(cfg: SyntheticWorldConfig, seed: int, counts: Dict[str, int], num: int) -> np.ndarray:
    """k-means vocabulary (num, 8, 3) of the train split's expert trajectories (needs >= num train scenes)."""
    from cophy_agent.data.vocabulary import build_vocabulary
    from cophy_agent.synthetic.world import record_to_scene

    train = [r for r in exported_records(cfg, seed, counts) if r.split == "train"]
    trajectories = np.stack([record_to_scene(r, cfg).get_future_trajectory(8).poses for r in train])
    return build_vocabulary(trajectories.astype(np.float32), num, seed=seed)


def read_splits(root: str) -> Dict:
    path = os.path.join(root, SPLITS_FILE)
    if not os.path.isfile(path):
        raise FileNotFoundError(f"{path} not found: export the synthetic world with `cophy synth --navsim-out {root}`")
    return read_json(path)


def log_overrides(root: str) -> str:
    """Hydra overrides ``train_logs=[...] val_logs=[...]`` for NAVSIM's run_training.py on an export."""
    splits = read_splits(root)
    train, val = splits["train_logs"], splits["val_logs"] or splits["train_logs"]
    return f"train_logs=[{','.join(train)}] val_logs=[{','.join(val)}]"


def main(argv: Optional[Sequence[str]] = None) -> int:
    """``python -m cophy_agent.synthetic.openscene_export overrides ROOT``: print the training log overrides."""
    args = list(sys.argv[1:] if argv is None else argv)
    if len(args) != 2 or args[0] != "overrides":
        print("usage: python -m cophy_agent.synthetic.openscene_export overrides OPENSCENE_DATA_ROOT", file=sys.stderr)
        return 2
    print(log_overrides(args[1]))
    return 0


if __name__ == "__main__":
    sys.exit(main())
