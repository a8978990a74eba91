"""A **local PDMS / EPDMS proxy** from ground-truth geometry -- not the official NAVSIM score.

NAVSIM's PDM scorer tracks a plan with an LQR controller at 10 Hz, replays (v1) or simulates (v2) the other
agents and normalises ego progress by the best proposal of a set that includes PDM-Closed.  None of that is
here.  This module scores the planned poses themselves (8 poses, 4 s at 0.5 s, current ego frame) against
the scene's own ground truth:

* agents: the annotated boxes of each future frame, moved into the current ego frame (``SceneGeometry``),
  with their annotated velocities for TTC;
* map: lanes, lane connectors and intersections from ``scene.map_api`` (polygons and directed centrelines);
* traffic lights: the ``(lane_connector_id, is_red)`` list of each future frame.

Sub-scores per trajectory (docs/proxy_score.md explains each one and how it differs from NAVSIM):

* ``nc``  1, or 0 when the footprint overlaps an agent box at the matching frame (0.5 when every object hit
  is a static object: cones, barriers, generic objects); at-fault-agnostic (any overlap counts);
* ``dac`` 1 when every footprint lies inside lanes, connectors and intersections (``DRIVABLE_TOLERANCE``);
* ``ep``  progress along the route (the expert's path, extended straight beyond its last pose) normalised
  by ``max(expert progress, planned progress)``; 1 when both are below ``PROXY.ep_min_progress``;
* ``ttc`` binary: 0 when, at some pose with the ego moving, the ego box and an agent box ahead of the ego
  would overlap within ``PROXY.ttc_horizon`` under constant-velocity extrapolation of both;
* ``c``   binary comfort: nuPlan-style bounds on longitudinal / lateral acceleration, jerk, yaw rate and yaw
  acceleration, from finite differences of the plan anchored at the current ego state;
* ``ddc`` driving direction: distance driven with the rear axle only on lanes of the opposite direction;
  1 below ``PROXY.ddc_warn_distance``, 0.5 below ``PROXY.ddc_fail_distance``, else 0;
* ``tl``  0 when the front bumper crosses the entry of a lane connector whose light is red at that frame;
* ``lk``  0 when the rear axle stays more than ``PROXY.lk_max_deviation`` from the nearest lane (or connector)
  centreline for more than ``PROXY.lk_max_time`` in a row (poses inside intersections reset the count);
* ``hc``  history comfort, here equal to ``c``;
* ``ec``  extended comfort stand-in (one plan per scene, no previous plan to compare with): 1 when the
  plan's longitudinal acceleration and yaw rate over the first ``PROXY.ec_window`` agree with the current ego
  state within ``PROXY.ec_max_acc_delta`` and ``PROXY.ec_max_yaw_rate_delta``.

``pdms = nc * dac * (5 ep + 5 ttc + 2 c) / 12`` and
``epdms = nc * dac * ddc * tl * (5 ttc + 5 ep + 2 lk + 2 hc + 2 ec) / 16``.  Diagnostics beside them:
``progress`` / ``expert_progress`` (m), ``d_min`` (least ego-to-agent box distance, m) and the raster rewards'
soft forms on the same exact geometry (``raster_ep``, ``raster_ttc``, ``raster_comf``, with the constants of
``CoPhyConfig``), for comparison with ``gt_reward``.
"""

from __future__ import annotations

from collections import defaultdict
from typing import Dict, Iterable, List, Mapping, Optional, Sequence, Tuple

import numpy as np
import torch
from shapely.affinity import translate
from shapely.geometry import LineString, Point, Polygon
from tqdm import tqdm

from cophy_agent import navsim_api as nav
from cophy_agent.config import CoPhyConfig, ProxyScoreConfig
from cophy_agent.data.dataset import cached_dataset
from cophy_agent.eval.metrics import SceneGeometry, footprints, predict
from cophy_agent.geometry import global_to_local, local_to_global, points_global_to_local, wrap_angle
from cophy_agent.rl.rewards import comfort_reward, progress_reward

PROXY_NOTE = "local proxy from ground-truth geometry, not the official NAVSIM score"

PROXY = ProxyScoreConfig()  # every constant of the proxy: cophy_agent.config.ProxyScoreConfig

SUB_SCORES = ("nc", "dac", "ep", "ttc", "c", "ddc", "tl", "lk", "hc", "ec")


# ----------------------------------------------------------------------------- geometry of one scene
class _Path:
    """A directed centreline in the current ego frame: direction at the nearest point, distance to it."""

    def __init__(self, points: np.ndarray):
        self.line = LineString(points)
        self.length = float(self.line.length)

    def project(self, xy: Sequence[float]) -> float:
        return float(self.line.project(Point(xy[0], xy[1])))

    def direction(self, xy: Sequence[float]) -> float:
        """Heading of the centreline at the point nearest to ``xy``."""
        s = self.project(xy)
        a = self.line.interpolate(max(s - 0.5, 0.0))
        b = self.line.interpolate(min(s + 0.5, self.length))
        return float(np.arctan2(b.y - a.y, b.x - a.x))

    def distance(self, xy: Sequence[float]) -> float:
        return float(self.line.distance(Point(xy[0], xy[1])))


class _MapLane:
    """A lane or lane connector in the current ego frame."""

    def __init__(self, obj, ego_now: np.ndarray):
        self.id = str(obj.id)
        self.polygon = Polygon(points_global_to_local(np.asarray(obj.polygon.exterior.coords), ego_now)).buffer(0)
        coords = np.asarray(obj.baseline_path.linestring.coords)
        self.path = _Path(points_global_to_local(coords, ego_now))
        self.half_width = 0.5 * self.polygon.area / max(self.path.length, 1e-6)


def _dedupe(points: np.ndarray, eps: float = 1e-3) -> np.ndarray:
    keep = [points[0]]
    for p in points[1:]:
        if np.linalg.norm(p - keep[-1]) > eps:
            keep.append(p)
    return np.asarray(keep)


class ProxyGeometry(SceneGeometry):
    """``SceneGeometry`` plus what the proxy needs: agent names and velocities per future frame, lanes and
    connectors with directed centrelines, intersections, red connectors per frame, the route, the ego state."""

    def __init__(self, scene, cfg: CoPhyConfig):
        super().__init__(scene, cfg)
        meta = scene.scene_metadata
        cur = meta.num_history_frames - 1
        if len(scene.frames) < cur + 1 + cfg.num_poses:
            raise ValueError(
                f"scene {meta.initial_token!r} has {len(scene.frames) - cur - 1} future frames, "
                f"the proxy needs {cfg.num_poses}"
            )
        status = scene.frames[cur].ego_status
        ego_now = np.asarray(status.ego_pose, dtype=np.float64)
        self.velocity = np.asarray(status.ego_velocity, dtype=np.float64)[:2]
        self.acceleration = np.asarray(status.ego_acceleration, dtype=np.float64)[:2]
        if cur >= 1:
            prev = np.asarray(scene.frames[cur - 1].ego_status.ego_pose, dtype=np.float64)
            dt = max((scene.frames[cur].timestamp - scene.frames[cur - 1].timestamp) * 1e-6, 1e-3)
            self.yaw_rate = float(wrap_angle(ego_now[2] - prev[2])) / dt
        else:
            self.yaw_rate = 0.0
        # agents per future frame: names, centre poses (x, y, heading) and velocities in the current ego frame
        self.names: List[List[str]] = []
        self.agent_poses: List[np.ndarray] = []
        self.agent_velocities: List[np.ndarray] = []
        self.red: List[set] = []
        for i in range(cfg.num_poses):
            frame = scene.frames[cur + 1 + i]
            ann = frame.annotations
            boxes = np.asarray(ann.boxes, dtype=np.float64).reshape(-1, 7)
            ego_then = np.asarray(frame.ego_status.ego_pose, dtype=np.float64)
            poses = global_to_local(local_to_global(boxes[:, [0, 1, 6]], ego_then), ego_now) if len(boxes) else None
            vel = np.asarray(ann.velocity_3d, dtype=np.float64).reshape(-1, 3)[:, :2]
            rot = ego_then[2] - ego_now[2]
            c, s = np.cos(rot), np.sin(rot)
            vel = np.stack([c * vel[:, 0] - s * vel[:, 1], s * vel[:, 0] + c * vel[:, 1]], axis=-1)
            self.names.append(list(ann.names))
            self.agent_poses.append(poses if poses is not None else np.zeros((0, 3)))
            self.agent_velocities.append(vel)
            self.red.append({str(cid) for cid, is_red in (frame.traffic_lights or []) if is_red})
        # map
        L = nav.SemanticMapLayer
        objects = scene.map_api.get_proximal_map_objects(
            nav.Point2D(float(ego_now[0]), float(ego_now[1])),
            PROXY.map_radius,
            [L.LANE, L.LANE_CONNECTOR, L.INTERSECTION],
        )

        def lanes(layer) -> List[_MapLane]:
            return [
                _MapLane(o, ego_now)
                for o in objects.get(layer, [])
                if not o.polygon.is_empty and getattr(o, "baseline_path", None) is not None
            ]

        self.lanes = lanes(L.LANE)
        self.connectors = lanes(L.LANE_CONNECTOR)
        self.intersections = [
            Polygon(points_global_to_local(np.asarray(o.polygon.exterior.coords), ego_now)).buffer(0)
            for o in objects.get(L.INTERSECTION, [])
            if not o.polygon.is_empty
        ]
        # route: the expert's path from the current pose, extended straight beyond its last pose
        pts = _dedupe(np.vstack([np.zeros((1, 2)), self.expert[:, :2]]))
        end = pts[-1]
        heading = float(self.expert[-1, 2]) if len(pts) < 2 else float(np.arctan2(*(pts[-1] - pts[-2])[::-1]))
        ext = end + PROXY.ep_route_extension * np.array([np.cos(heading), np.sin(heading)])
        self.route = _Path(np.vstack([pts, ext[None]]))
        self.expert_progress = self.route.project(self.expert[-1, :2])

    def in_intersection(self, xy: Sequence[float]) -> bool:
        p = Point(xy[0], xy[1])
        return any(poly.contains(p) for poly in self.intersections)


# ----------------------------------------------------------------------------- kinematics
def kinematics(traj: np.ndarray, geo: ProxyGeometry, cfg: CoPhyConfig) -> Dict[str, np.ndarray]:
    """Finite-difference kinematics of the current pose (the origin, with the logged velocity and
    acceleration) followed by the plan: 9 samples at ``interval_length``."""
    dt = cfg.interval_length
    xy = np.vstack([np.zeros((1, 2)), traj[:, :2]])
    heading = np.unwrap(np.concatenate([[0.0], traj[:, 2]]))
    vel = np.gradient(xy, dt, axis=0)
    vel[0] = geo.velocity
    acc = np.gradient(vel, dt, axis=0)
    acc[0] = geo.acceleration
    jerk = np.gradient(acc, dt, axis=0)
    c, s = np.cos(heading), np.sin(heading)
    lon_acc = acc[:, 0] * c + acc[:, 1] * s
    lat_acc = -acc[:, 0] * s + acc[:, 1] * c
    yaw_rate = np.gradient(heading, dt)
    yaw_rate[0] = geo.yaw_rate
    return {
        "velocity": vel,
        "lon_acc": lon_acc,
        "lat_acc": lat_acc,
        "lon_jerk": np.gradient(lon_acc, dt),
        "jerk": np.linalg.norm(jerk, axis=-1),
        "yaw_rate": yaw_rate,
        "yaw_acc": np.gradient(yaw_rate, dt),
    }


def comfort(kin: Dict[str, np.ndarray]) -> float:
    """Binary comfort: every sample within the nuPlan-style bounds."""
    ok = (
        np.all(kin["lon_acc"] <= PROXY.comfort_max_lon_acc)
        and np.all(kin["lon_acc"] >= PROXY.comfort_min_lon_acc)
        and np.all(np.abs(kin["lat_acc"]) <= PROXY.comfort_max_abs_lat_acc)
        and np.all(np.abs(kin["yaw_rate"]) <= PROXY.comfort_max_abs_yaw_rate)
        and np.all(np.abs(kin["yaw_acc"]) <= PROXY.comfort_max_abs_yaw_acc)
        and np.all(np.abs(kin["lon_jerk"]) <= PROXY.comfort_max_abs_lon_jerk)
        and np.all(np.abs(kin["jerk"]) <= PROXY.comfort_max_abs_jerk)
    )
    return float(ok)


def extended_comfort(kin: Dict[str, np.ndarray], geo: ProxyGeometry, cfg: CoPhyConfig) -> float:
    """EC stand-in: the plan's first ``PROXY.ec_window`` agrees with the current ego state (acceleration, yaw rate)."""
    n = max(1, int(round(PROXY.ec_window / cfg.interval_length)))
    a_now = float(geo.acceleration[0])
    d_acc = np.abs(kin["lon_acc"][1 : n + 1] - a_now)
    d_yaw = np.abs(kin["yaw_rate"][1 : n + 1] - geo.yaw_rate)
    return float(np.all(d_acc <= PROXY.ec_max_acc_delta) and np.all(d_yaw <= PROXY.ec_max_yaw_rate_delta))


# ----------------------------------------------------------------------------- sub-scores
def no_collision(traj: np.ndarray, geo: ProxyGeometry, cfg: CoPhyConfig) -> float:
    """1, 0.5 when only static objects are hit, 0 when an agent is hit (any overlap, at any pose)."""
    score = 1.0
    for fp, boxes, names in zip(footprints(traj, cfg), geo.boxes, geo.names):
        for box, name in zip(boxes, names):
            if fp.intersects(box):
                if name not in PROXY.static_object_names:
                    return 0.0
                score = 0.5
    return score


def ego_progress(traj: np.ndarray, geo: ProxyGeometry) -> Tuple[float, float]:
    """(EP, progress in m) of the final pose along the route, normalised by max(expert, plan)."""
    progress = geo.route.project(traj[-1, :2])
    best = max(geo.expert_progress, progress)
    if best < PROXY.ep_min_progress:
        return 1.0, progress
    return float(np.clip(progress / best, 0.0, 1.0)), progress


def time_to_collision(traj: np.ndarray, kin: Dict[str, np.ndarray], geo: ProxyGeometry, cfg: CoPhyConfig) -> float:
    """0 when constant-velocity extrapolation (ego and agents) overlaps an agent ahead within ``PROXY.ttc_horizon``."""
    steps = np.arange(1, int(round(PROXY.ttc_horizon / PROXY.ttc_step)) + 1) * PROXY.ttc_step
    for k, fp in enumerate(footprints(traj, cfg)):
        v_ego = kin["velocity"][k + 1]
        if np.linalg.norm(v_ego) < PROXY.ttc_min_speed:
            continue
        x, y, h = traj[k]
        for box, pose, v_agent in zip(geo.boxes[k], geo.agent_poses[k], geo.agent_velocities[k]):
            if fp.intersects(box):
                continue  # already a collision (NC)
            ahead = (pose[0] - x) * np.cos(h) + (pose[1] - y) * np.sin(h)
            if ahead < 0.0:
                continue  # an agent behind the rear axle: not the ego's fault
            for tau in steps:
                ego_t = translate(fp, *(v_ego * tau))
                agent_t = translate(box, *(v_agent * tau))
                if ego_t.intersects(agent_t):
                    return 0.0
    return 1.0


def least_distance(traj: np.ndarray, geo: ProxyGeometry, cfg: CoPhyConfig) -> float:
    """Least distance (m) between the ego box and any agent box at the matching frame; inf without agents."""
    d = [fp.distance(b) for fp, boxes in zip(footprints(traj, cfg), geo.boxes) for b in boxes]
    return float(min(d)) if d else float("inf")


def _angle_diff(a: float, b: float) -> float:
    return abs(float(wrap_angle(a - b)))


def driving_direction(traj: np.ndarray, geo: ProxyGeometry) -> float:
    """1 / 0.5 / 0 by the distance driven with the rear axle only on lanes of the opposite direction."""
    xy = np.vstack([np.zeros((1, 2)), traj[:, :2]])
    against = 0.0
    for k in range(len(traj)):
        p, h = traj[k, :2], float(traj[k, 2])
        point = Point(p[0], p[1])
        containing = [lane for lane in geo.lanes + geo.connectors if lane.polygon.contains(point)]
        if not containing:
            continue
        if all(_angle_diff(lane.path.direction(p), h) > PROXY.ddc_heading_tolerance for lane in containing):
            against += float(np.linalg.norm(xy[k + 1] - xy[k]))
    if against <= PROXY.ddc_warn_distance:
        return 1.0
    return 0.5 if against <= PROXY.ddc_fail_distance else 0.0


def traffic_light_compliance(traj: np.ndarray, geo: ProxyGeometry, cfg: CoPhyConfig) -> float:
    """0 when the front bumper crosses the entry of a connector whose light is red at that frame."""
    poses = np.vstack([np.zeros((1, 3)), traj])
    bumper = poses[:, :2] + cfg.ego_front * np.stack([np.cos(poses[:, 2]), np.sin(poses[:, 2])], axis=-1)
    by_id = {c.id: c for c in geo.connectors}
    for k in range(len(traj)):
        for cid in geo.red[k]:
            conn = by_id.get(cid)
            if conn is None:
                continue
            start = np.asarray(conn.path.line.coords[0])
            h0 = conn.path.direction(start)
            d = np.array([np.cos(h0), np.sin(h0)])
            n = np.array([-d[1], d[0]])
            a, b = (bumper[k] - start) @ d, (bumper[k + 1] - start) @ d
            if not (a < 0.0 <= b):
                continue
            u = a / (a - b)
            lateral = ((1 - u) * bumper[k] + u * bumper[k + 1] - start) @ n
            if abs(lateral) <= conn.half_width and _angle_diff(float(poses[k + 1, 2]), h0) < PROXY.tl_heading_tolerance:
                return 0.0
    return 1.0


def lane_keeping(traj: np.ndarray, geo: ProxyGeometry, cfg: CoPhyConfig) -> float:
    """0 when the rear axle is > ``PROXY.lk_max_deviation`` from every lane / connector centreline for
    > ``PROXY.lk_max_time`` in a row (outside intersections; a pose in an intersection resets the count);
    1 without lanes."""
    if not geo.lanes and not geo.connectors:
        return 1.0
    run = 0
    for p in traj[:, :2]:
        if geo.in_intersection(p):
            run = 0
            continue
        deviation = min(lane.path.distance(p) for lane in geo.lanes + geo.connectors)
        run = run + 1 if deviation > PROXY.lk_max_deviation else 0
        if run * cfg.interval_length > PROXY.lk_max_time + 1e-9:
            return 0.0
    return 1.0


def _raster_forms(traj: np.ndarray, geo: ProxyGeometry, d_min: float, cfg: CoPhyConfig) -> Dict[str, float]:
    """The raster rewards' soft EP / TTC / comfort (``rl.rewards``, ``CoPhyConfig`` constants) on this geometry."""
    t = torch.as_tensor(traj, dtype=torch.float64)[None, None]
    velocity = torch.as_tensor(geo.velocity, dtype=torch.float64)[None]
    ep = progress_reward(t, velocity.norm(dim=-1), cfg)
    comf = comfort_reward(t, velocity, cfg)
    ttc = 1.0 / (1.0 + np.exp(-(d_min - cfg.ttc_d0) / cfg.ttc_scale)) if np.isfinite(d_min) else 1.0
    return {"raster_ep": float(ep), "raster_ttc": float(ttc), "raster_comf": float(comf)}


def pdms(s: Mapping[str, float]) -> float:
    """NC * DAC * (5 EP + 5 TTC + 2 C) / 12 (the proxy's sub-scores)."""
    return s["nc"] * s["dac"] * (5 * s["ep"] + 5 * s["ttc"] + 2 * s["c"]) / 12.0


def epdms(s: Mapping[str, float]) -> float:
    """NC * DAC * DDC * TL * (5 TTC + 5 EP + 2 LK + 2 HC + 2 EC) / 16 (the proxy's sub-scores)."""
    weighted = 5 * s["ttc"] + 5 * s["ep"] + 2 * s["lk"] + 2 * s["hc"] + 2 * s["ec"]
    return s["nc"] * s["dac"] * s["ddc"] * s["tl"] * weighted / 16.0


def trajectory_proxy_scores(traj: np.ndarray, geo: ProxyGeometry, cfg: CoPhyConfig) -> Dict[str, float]:
    """Every sub-score, ``pdms``, ``epdms`` and the diagnostics of one trajectory (T, 3) in the current ego frame
    (a local proxy, not the official NAVSIM score)."""
    traj = np.asarray(traj, dtype=np.float64)
    if traj.shape != (cfg.num_poses, 3):
        raise ValueError(f"trajectory must be ({cfg.num_poses}, 3) poses, got shape {traj.shape}")
    if not np.all(np.isfinite(traj)):
        raise ValueError("trajectory has non-finite values")
    kin = kinematics(traj, geo, cfg)
    ep, progress = ego_progress(traj, geo)
    c = comfort(kin)
    out = {
        "nc": no_collision(traj, geo, cfg),
        "dac": 0.0 if geo.off_road(traj, cfg) else 1.0,
        "ep": ep,
        "ttc": time_to_collision(traj, kin, geo, cfg),
        "c": c,
        "ddc": driving_direction(traj, geo),
        "tl": traffic_light_compliance(traj, geo, cfg),
        "lk": lane_keeping(traj, geo, cfg),
        "hc": c,
        "ec": extended_comfort(kin, geo, cfg),
    }
    out["pdms"] = pdms(out)
    out["epdms"] = epdms(out)
    d_min = least_distance(traj, geo, cfg)
    out.update(progress=float(progress), expert_progress=float(geo.expert_progress), d_min=d_min)
    out.update(_raster_forms(traj, geo, d_min, cfg))
    return out


def aggregate_proxy(rows: Iterable[Dict[str, float]]) -> Dict:
    """Means over trajectories (``d_min`` over the finite ones), ``scenes`` and the proxy note."""
    rows = list(rows)
    if not rows:
        return {"scenes": 0, "note": PROXY_NOTE}
    out: Dict = {}
    for key in ("pdms", "epdms") + SUB_SCORES + ("progress", "expert_progress", "raster_ep", "raster_ttc"):
        out[key] = float(np.mean([r[key] for r in rows]))
    out["raster_comf"] = float(np.mean([r["raster_comf"] for r in rows]))
    finite = [r["d_min"] for r in rows if np.isfinite(r["d_min"])]
    out["d_min"] = float(np.mean(finite)) if finite else float("inf")
    out["scenes"] = len(rows)
    out["note"] = PROXY_NOTE
    return out


def proxy_scores(
    predictions: Mapping[str, np.ndarray],
    scene_loader,
    cfg: CoPhyConfig,
    progress: bool = False,
    families: Optional[Mapping[str, str]] = None,
) -> Dict:
    """Local PDMS / EPDMS proxy of trajectories (token -> (8, 3), current ego frame) on the scenes of
    ``scene_loader`` (anything with ``get_scene_from_token``): means of ``pdms``, ``epdms``, every sub-score
    and the diagnostics, ``scenes``; ``per_family`` when ``families`` (token -> family) is given.
    Not the official NAVSIM score (see docs/proxy_score.md)."""
    rows, by_family = [], defaultdict(list)
    for token in tqdm(list(predictions), desc="proxy score", unit="scene", disable=not progress):
        geo = ProxyGeometry(scene_loader.get_scene_from_token(token), cfg)
        row = trajectory_proxy_scores(np.asarray(predictions[token], dtype=np.float64), geo, cfg)
        rows.append(row)
        if families is not None:
            by_family[families[token]].append(row)
    result = aggregate_proxy(rows)
    if families is not None:
        result["per_family"] = {f: aggregate_proxy(r) for f, r in sorted(by_family.items())}
    return result


# ----------------------------------------------------------------------------- helpers for `cophy eval --proxy`
def expert_predictions(scene_loader, cfg: CoPhyConfig) -> Dict[str, np.ndarray]:
    """token -> the logged expert's future poses (T, 3) for every scene of a synthetic loader."""
    return {
        t: np.asarray(scene_loader.get_scene_from_token(t).get_future_trajectory(cfg.num_poses).poses)
        for t in scene_loader.tokens
    }


def dataset_proxy_scores(data, split: str, cfg: CoPhyConfig, agent=None, cache_dir: str = "", progress=False) -> Dict:
    """Proxy scores of ``agent`` (features from ``cache_dir``) or, without an agent, of the logged expert on
    ``split`` of a ``SyntheticDataset``, with a per-family breakdown."""
    loader = data.loader(split)
    families = {r.token: r.family for r in loader.records.values()}
    if agent is None:
        predictions = expert_predictions(loader, cfg)
    else:
        dataset = cached_dataset(agent, cache_dir, data.tokens(split), in_memory=True)
        predictions = predict(agent, dataset, progress=progress)
        cfg = agent.config
    return proxy_scores(predictions, loader, cfg, progress=progress, families=families)


def proxy_table(results: Mapping[str, Mapping]) -> str:
    """A markdown table of the planners' ``proxy`` entries (a local proxy, not the official NAVSIM score)."""
    keys = ("pdms", "epdms") + SUB_SCORES
    lines = [
        f"local PDMS / EPDMS proxy ({PROXY_NOTE})",
        "",
        "| planner | " + " | ".join(keys) + " | scenes |",
        "|" + "---|" * (len(keys) + 2),
    ]
    for planner, result in results.items():
        proxy = result.get("proxy")
        if proxy:
            cells = [f"{proxy[k]:.3f}" if k in proxy else "" for k in keys]
            lines.append(f"| {planner} | " + " | ".join(cells) + f" | {proxy.get('scenes', 0)} |")
    return "\n".join(lines)
