"""Scenario families of the synthetic world, each with a rule-based expert.

A scenario is simulated in its layout frame at ``sim_dt`` from the first
history frame (t = -1.5 s) to the last future frame (t = +5 s).  The expert is
an intelligent-driver model (IDM) along its route, with virtual obstacles for
red lights and occupied crosswalks, a curvature speed limit and, for static
obstacles, a lane change.  Other agents follow scripted tracks.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable, Dict, List, Tuple

import numpy as np

from cophy_agent.config import SyntheticWorldConfig
from cophy_agent.synthetic import roads
from cophy_agent.synthetic.paths import Path

COMMANDS = ("left", "straight", "right", "unknown")  # NAVSIM driving-command one-hot order
# the expert's yaw-rate limit in curves and turns (rad/s): tight junction turns at max_lateral_accel alone turned
# faster than nuPlan's comfort bound (0.95 rad/s) once NAVSIM's tracker followed them
MAX_YAW_RATE = 0.6


@dataclass
class Actor:
    """A non-ego agent: nuPlan type name, size and its poses (T, 3) / speeds (T,) over the sim times."""

    name: str
    size: Tuple[float, float, float]  # length, width, height
    poses: np.ndarray
    speeds: np.ndarray
    track_token: str = ""


@dataclass
class Obstacle:
    """An in-path obstacle for the expert at each sim step: arc length of its rear on the route (T,)."""

    s_rear: np.ndarray  # (T,)
    speed: np.ndarray  # (T,)
    active: np.ndarray  # (T,) bool
    min_gap: float


@dataclass
class Scenario:
    """A simulated scenario in its layout frame."""

    family: str
    layout: roads.RoadLayout
    route: Path
    ego_s: np.ndarray  # (T,) arc length along the route
    ego_v: np.ndarray  # (T,)
    ego_a: np.ndarray  # (T,)
    actors: List[Actor]
    command: str
    light_states: Dict[str, bool] = field(default_factory=dict)  # connector id -> is_red
    light_poles: List[Tuple[np.ndarray, bool]] = field(default_factory=list)  # (position (2,), is_red)
    facts: Dict[str, object] = field(default_factory=dict)  # for the description text


def sim_times(cfg: SyntheticWorldConfig) -> np.ndarray:
    """Simulation times (T,) from the first history frame to the last future frame."""
    t0 = -(cfg.num_history_frames - 1) * cfg.frame_interval
    t1 = cfg.num_future_frames * cfg.frame_interval
    n = int(round((t1 - t0) / cfg.sim_dt)) + 1
    return np.linspace(t0, t1, n)


def frame_step_indices(cfg: SyntheticWorldConfig) -> np.ndarray:
    """Indices into :func:`sim_times` of the frames (num_frames,)."""
    stride = int(round(cfg.frame_interval / cfg.sim_dt))
    return np.arange(cfg.num_frames) * stride


def speed_envelope(route: Path, cruise: float, cfg: SyntheticWorldConfig) -> Callable[[float], float]:
    """Desired speed at arc length s: the cruise speed, capped so that curves ahead are taken
    at ``max_lateral_accel`` after braking at ``comfort_decel``."""
    s_grid = route.sample_s(1.0)
    kappa = np.abs(route.curvature(s_grid, ds=2.0))
    v_lim = np.minimum(cruise, np.sqrt(cfg.max_lateral_accel / np.maximum(kappa, 1e-6)))

    def v_des(s: float) -> float:
        ahead = s_grid >= s
        if not np.any(ahead):
            return cruise
        dist = s_grid[ahead] - s
        return float(max(0.5, np.min(np.sqrt(v_lim[ahead] ** 2 + 2.0 * cfg.comfort_decel * dist))))

    return v_des


def curve_braking(route: Path, cfg: SyntheticWorldConfig) -> Callable[[float, float], float]:
    """The deceleration (m/s^2) at arc length s and speed v that reaches each curve ahead at its speed limit.

    A curve's limit keeps the lateral acceleration within ``max_lateral_accel`` and the yaw rate within
    ``MAX_YAW_RATE``; the returned value is the largest constant deceleration that brings v down to the limit of
    every route point ahead by the time it is reached (<= 0 where none needs braking).  :func:`speed_envelope` alone
    does not hold the limit: IDM runs well above a falling desired speed while it slows down (junction turns were
    taken at twice ``max_lateral_accel``, beyond nuPlan's comfort bounds).
    """
    s_grid = route.sample_s(1.0)
    kappa = np.maximum(np.abs(route.curvature(s_grid, ds=2.0)), 1e-6)  # (S,)
    v_lim_sq = np.minimum(cfg.max_lateral_accel / kappa, (MAX_YAW_RATE / kappa) ** 2)  # (S,)

    def decel(s: float, v: float) -> float:
        ahead = s_grid >= s
        if not np.any(ahead):
            return 0.0
        dist = np.maximum(s_grid[ahead] - s, 1.0)
        return float(np.max((v**2 - v_lim_sq[ahead]) / (2.0 * dist)))

    return decel


def drive_expert(
    route: Path,
    s0: float,
    v0: float,
    cruise: float,
    obstacles: List[Obstacle],
    cfg: SyntheticWorldConfig,
    times: np.ndarray,
) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
    """IDM along the route; returns arc length, speed and acceleration (T,) each."""
    v_des = speed_envelope(route, cruise, cfg)
    curve_decel = curve_braking(route, cfg)
    n = len(times)
    s, v, a = np.zeros(n), np.zeros(n), np.zeros(n)
    s[0], v[0] = s0, v0
    root_ab = np.sqrt(cfg.max_accel * cfg.comfort_decel)
    for k in range(n):
        vd = v_des(s[k])
        acc = cfg.max_accel * (1.0 - (v[k] / vd) ** cfg.idm_delta)
        acc = min(acc, -curve_decel(s[k], v[k]))
        for obs in obstacles:
            if not obs.active[k]:
                continue
            gap = obs.s_rear[k] - (s[k] + cfg.ego_front)
            if gap < -1.0:  # already past it
                continue
            dv = v[k] - obs.speed[k]
            s_star = obs.min_gap + max(0.0, v[k] * cfg.idm_time_headway + v[k] * dv / (2.0 * root_ab))
            idm = cfg.max_accel * (1.0 - (v[k] / vd) ** cfg.idm_delta - (s_star / max(gap, 0.2)) ** 2)
            if obs.speed[k] < 0.1:
                # stationary obstacle (stop line, occupied crosswalk, standing vehicle): once the constant
                # deceleration that stops at min_gap exceeds half the comfortable one, brake at exactly that
                # rate, so the expert comes to a clean stop instead of IDM's slow creep to the line (or IDM's
                # harder braking when the obstacle is first seen close, beyond nuPlan's -4.05 m/s^2 comfort bound)
                room = gap - obs.min_gap
                if room < 0.01:
                    idm = min(idm, -min(v[k] / (times[1] - times[0]), cfg.max_decel))
                elif v[k] ** 2 / (2.0 * room) > 0.5 * cfg.comfort_decel:
                    idm = -(v[k] ** 2) / (2.0 * room)
            acc = min(acc, idm)
        acc = float(np.clip(acc, -cfg.max_decel, cfg.max_accel))
        a[k] = acc
        if k + 1 < n:
            dt = times[k + 1] - times[k]
            v_next = max(0.0, v[k] + acc * dt)
            s[k + 1] = s[k] + 0.5 * (v[k] + v_next) * dt
            v[k + 1] = v_next
    a[-1] = a[-2] if n > 1 else 0.0
    return s, v, a


def stopping_speed(distance: float, cfg: SyntheticWorldConfig) -> float:
    """Largest speed from which the expert stops comfortably within ``distance``."""
    return float(np.sqrt(2.0 * cfg.comfort_decel * 0.8 * max(distance, 0.0)))


def actor_on_path(name: str, size, path: Path, s: np.ndarray, times: np.ndarray) -> Actor:
    """An actor whose arc length along ``path`` is ``s`` (T,)."""
    speeds = np.gradient(s, times)
    return Actor(name, tuple(size), path.pose(s), np.abs(speeds))


def static_actor(name: str, size, pose: np.ndarray, n: int) -> Actor:
    return Actor(name, tuple(size), np.repeat(np.asarray(pose, dtype=np.float64)[None], n, axis=0), np.zeros(n))


def vehicle_size(rng: np.random.Generator) -> Tuple[float, float, float]:
    kind = rng.integers(3)
    if kind == 0:
        return (float(rng.uniform(4.2, 4.9)), float(rng.uniform(1.8, 2.0)), float(rng.uniform(1.4, 1.6)))
    if kind == 1:
        return (float(rng.uniform(4.8, 5.3)), float(rng.uniform(1.9, 2.1)), float(rng.uniform(1.7, 1.9)))
    return (float(rng.uniform(7.0, 10.0)), float(rng.uniform(2.3, 2.5)), float(rng.uniform(2.8, 3.3)))


PEDESTRIAN_SIZE = (0.6, 0.6, 1.75)


def _pedestrians_on_walkways(
    layout: roads.RoadLayout, cfg: SyntheticWorldConfig, rng, times, count: int
) -> List[Actor]:
    ref = layout.paths.get("reference")
    if ref is None:
        return []
    n_lanes = sum(1 for k in layout.paths if k.startswith(("same_", "opp_")))
    sides = (-cfg.lane_width / 2 - cfg.walkway_width / 2, (n_lanes - 0.5) * cfg.lane_width + cfg.walkway_width / 2)
    actors = []
    for _ in range(count):
        side = sides[int(rng.integers(2))]
        path = ref.offset(side + float(rng.uniform(-0.6, 0.6)), step=2.0)
        if rng.random() < 0.5:
            path = path.reversed()
        s0 = float(rng.uniform(cfg.road_length_behind - 10, cfg.road_length_behind + 50))
        s = s0 + float(rng.uniform(0.9, 1.6)) * (times - times[0])
        actors.append(actor_on_path("pedestrian", PEDESTRIAN_SIZE, path, s, times))
    return actors


def _traffic_on_lane(layout: roads.RoadLayout, lane: str, rng, times, count: int, s_range, speed_range) -> List[Actor]:
    path = layout.paths[lane]
    actors = []
    spots = np.sort(rng.uniform(*s_range, size=count))
    for i, s0 in enumerate(spots):
        if i > 0 and s0 - spots[i - 1] < 12.0:
            continue
        v = float(rng.uniform(*speed_range))
        actors.append(actor_on_path("vehicle", vehicle_size(rng), path, s0 + v * (times - times[0]), times))
    return actors


# ----------------------------------------------------------------------------- road families
def _road(cfg, rng, n_same, n_opp, curvature=None, crosswalk_at=None) -> roads.RoadLayout:
    layout = roads.straight_or_curved(cfg, n_same, n_opp, curvature, crosswalk_at)
    ref = layout.paths["reference"]
    w = cfg.lane_width
    roads.add_roadside_scenery(layout, ref, w / 2 + cfg.walkway_width, -1.0, rng)
    roads.add_roadside_scenery(layout, ref, (n_same + n_opp - 0.5) * w + cfg.walkway_width, 1.0, rng)
    return layout


def lane_follow(cfg: SyntheticWorldConfig, rng: np.random.Generator, curved: bool) -> Scenario:
    times = sim_times(cfg)
    n_same = int(rng.integers(1, 3))
    curvature = None
    direction = "straight"
    if curved:
        radius = float(rng.uniform(40.0, 120.0))
        sign = 1.0 if rng.random() < 0.5 else -1.0
        direction = "left" if sign > 0 else "right"
        start = cfg.road_length_behind + float(rng.uniform(0.0, 25.0))

        def curvature(s, start=start, radius=radius, sign=sign):
            return np.where(s > start, sign / radius, 0.0)

    layout = _road(cfg, rng, n_same, 1, curvature)
    ego_lane = int(rng.integers(n_same))
    route = layout.paths[f"same_{ego_lane}"]
    cruise = float(rng.uniform(8.0, 15.0))
    v0 = float(np.clip(cruise + rng.normal(0, 1.5), 3.0, 16.0))
    s0 = cfg.road_length_behind - v0 * 1.5
    actors = _traffic_on_lane(layout, "opp_0", rng, times, int(rng.integers(0, 4)), (60.0, 200.0), (7.0, 14.0))
    if n_same == 2:
        other = f"same_{1 - ego_lane}"
        actors += _traffic_on_lane(layout, other, rng, times, int(rng.integers(0, 3)), (40.0, 130.0), (8.0, 14.0))
    # a far, faster lead vehicle sometimes
    lead = None
    if rng.random() < 0.4:
        s_lead = s0 + float(rng.uniform(45.0, 70.0))
        v_lead = cruise + float(rng.uniform(0.5, 3.0))
        lead = actor_on_path("vehicle", vehicle_size(rng), route, s_lead + v_lead * (times - times[0]), times)
        actors.append(lead)
    actors += _pedestrians_on_walkways(layout, cfg, rng, times, int(rng.integers(0, 4)))
    obstacles = [_vehicle_obstacle(route, lead)] if lead is not None else []
    s, v, a = drive_expert(route, s0, v0, cruise, obstacles, cfg, times)
    family = "lane_follow_curve" if curved else "lane_follow_straight"
    facts = {
        "topology": f"a road curving {direction}" if curved else "a straight road",
        "lanes": n_same,
        "maneuver": "keep_lane",
        "cruise": cruise,
    }
    return Scenario(family, layout, route, s, v, a, actors, "straight", facts=facts)


def _vehicle_obstacle(route: Path, actor: Actor, min_gap: float = 2.0) -> Obstacle:
    s_center = np.array([route.project(p[:2]) for p in actor.poses])
    return Obstacle(s_center - actor.size[0] / 2.0, actor.speeds, np.ones(len(s_center), bool), min_gap)


def car_follow_braking(cfg: SyntheticWorldConfig, rng: np.random.Generator) -> Scenario:
    times = sim_times(cfg)
    n_same = int(rng.integers(1, 3))
    layout = _road(cfg, rng, n_same, 1)
    route = layout.paths["same_0"]
    cruise = float(rng.uniform(9.0, 14.0))
    v0 = cruise
    s0 = cfg.road_length_behind - v0 * 1.5
    lead_size = vehicle_size(rng)
    gap0 = max(8.0, v0 * float(rng.uniform(1.2, 2.0)))
    s_lead0 = s0 + cfg.ego_front + gap0 + lead_size[0] / 2
    t_brake = float(rng.uniform(-0.5, 1.5))
    decel = float(rng.uniform(2.5, 5.0))
    v_final = float(rng.uniform(0.0, 0.5)) * v0
    v_lead = np.where(times < t_brake, v0, np.maximum(v_final, v0 - decel * (times - t_brake)))
    s_lead = s_lead0 + np.concatenate([[0.0], np.cumsum(0.5 * (v_lead[1:] + v_lead[:-1]) * np.diff(times))])
    lead = actor_on_path("vehicle", lead_size, route, s_lead, times)
    lead.speeds = v_lead
    actors = [lead]
    actors += _traffic_on_lane(layout, "opp_0", rng, times, int(rng.integers(0, 3)), (80.0, 200.0), (7.0, 13.0))
    actors += _pedestrians_on_walkways(layout, cfg, rng, times, int(rng.integers(0, 3)))
    s, v, a = drive_expert(route, s0, v0, cruise, [_vehicle_obstacle(route, lead)], cfg, times)
    facts = {
        "topology": "a straight road",
        "lanes": n_same,
        "maneuver": "follow_braking_lead",
        "cruise": cruise,
        "lead": lead,
        "lead_brakes_at": t_brake,
    }
    return Scenario("car_follow_braking", layout, route, s, v, a, actors, "straight", facts=facts)


def pedestrian_crossing(cfg: SyntheticWorldConfig, rng: np.random.Generator) -> Scenario:
    times = sim_times(cfg)
    cross_at = float(rng.uniform(8.0, 22.0))  # crosswalk distance ahead of the ego at t=0
    layout = _road(cfg, rng, 1, 1, crosswalk_at=cross_at)
    route = layout.paths["same_0"]
    s_cw = route.project(layout.anchors["crosswalk_start"])
    s_ego_t0 = cfg.road_length_behind
    cruise = float(rng.uniform(7.0, 12.0))
    d_start = s_cw - 1.0 - cfg.ego_front - (s_ego_t0 - cruise * 1.5)
    v0 = min(cruise, stopping_speed(d_start, cfg))
    s0 = s_ego_t0 - v0 * 1.5
    right_edge, left_edge = layout.anchors["crosswalk_lateral"]
    mid = 0.5 * (layout.anchors["crosswalk_start"] + layout.anchors["crosswalk_end"])
    heading = float(route.heading(s_cw))
    normal = np.array([-np.sin(heading), np.cos(heading)])
    peds = []
    lateral = []
    for _ in range(int(rng.integers(1, 4))):
        speed = float(rng.uniform(1.1, 1.6))
        from_right = rng.random() < 0.5
        start_lat = (right_edge - 2.0) if from_right else (left_edge + 2.0)
        direction = 1.0 if from_right else -1.0
        start_lat += direction * float(rng.uniform(0.0, 3.5))  # some are already on the road
        along = float(rng.uniform(-1.2, 1.2))
        lat = start_lat + direction * speed * (times - times[0])
        pts = mid[None] + along * np.array([np.cos(heading), np.sin(heading)])[None] + lat[:, None] * normal[None]
        poses = np.concatenate([pts, np.full((len(times), 1), heading + direction * np.pi / 2)], axis=1)
        peds.append(Actor("pedestrian", PEDESTRIAN_SIZE, poses, np.full(len(times), speed)))
        lateral.append(lat)
    lateral = np.array(lateral)  # (P, T)
    occupied = np.any((lateral > right_edge - 1.0) & (lateral < left_edge + 1.0), axis=0)
    obstacle = Obstacle(np.full(len(times), s_cw - 1.0), np.zeros(len(times)), occupied, min_gap=1.0)
    actors = peds + _traffic_on_lane(layout, "opp_0", rng, times, int(rng.integers(0, 2)), (120.0, 200.0), (6.0, 10.0))
    s, v, a = drive_expert(route, s0, v0, cruise, [obstacle], cfg, times)
    facts = {
        "topology": "a straight road with a crosswalk",
        "lanes": 1,
        "maneuver": "yield_pedestrians",
        "cruise": cruise,
        "crosswalk_s": s_cw,
        "crossing": len(peds),
        "occupied_t0": bool(occupied[frame_step_indices(cfg)[cfg.num_history_frames - 1]]),
    }
    return Scenario("pedestrian_crossing", layout, route, s, v, a, actors, "straight", facts=facts)


def static_obstacle(cfg: SyntheticWorldConfig, rng: np.random.Generator) -> Scenario:
    times = sim_times(cfg)
    layout = _road(cfg, rng, 2, 1)
    ref = layout.paths["reference"]
    cruise = float(rng.uniform(6.0, 10.0))
    v0 = cruise
    s_ego_t0 = cfg.road_length_behind
    s_obs = s_ego_t0 + float(rng.uniform(16.0, 30.0))  # inside the 32 m BEV window at t = 0
    lc_len = max(20.0, 2.5 * cruise)
    s_lc0 = s_obs - 6.0 - lc_len - cfg.ego_front
    w = cfg.lane_width

    def offset(s):
        u = np.clip((s - s_lc0) / lc_len, 0.0, 1.0)
        return w * (3 * u**2 - 2 * u**3)

    route = ref.offset_profile(offset, step=0.5)
    n = len(times)
    kind = rng.choice(["cones", "barrier", "generic_object"])
    heading = float(ref.heading(s_obs))
    actors = []
    if kind == "cones":
        for i in range(int(rng.integers(3, 6))):
            p = ref.position(s_obs + 2.0 * i) + ref.normal(s_obs + 2.0 * i) * (-1.2 + 0.6 * i)
            actors.append(static_actor("traffic_cone", (0.4, 0.4, 0.7), np.array([*p, heading]), n))
    elif kind == "barrier":
        p = ref.position(s_obs)
        actors.append(static_actor("barrier", (0.6, float(rng.uniform(2.5, 3.2)), 1.0), np.array([*p, heading]), n))
    else:
        p = ref.position(s_obs) + ref.normal(s_obs) * float(rng.uniform(-0.4, 0.4))
        actors.append(static_actor("generic_object", (2.0, 1.6, 1.2), np.array([*p, heading]), n))
    actors += _traffic_on_lane(layout, "opp_0", rng, times, int(rng.integers(0, 3)), (80.0, 200.0), (6.0, 12.0))
    actors += _pedestrians_on_walkways(layout, cfg, rng, times, int(rng.integers(0, 3)))
    s0 = route.project(ref.position(s_ego_t0 - v0 * 1.5))
    s, v, a = drive_expert(route, s0, v0, cruise, [], cfg, times)
    facts = {
        "topology": "a straight road with two lanes in our direction",
        "lanes": 2,
        "maneuver": "change_lane_left",
        "cruise": cruise,
        "obstacle_kind": str(kind),
        "obstacle_s": s_obs,
    }
    return Scenario("static_obstacle", layout, route, s, v, a, actors, "straight", facts=facts)


# ----------------------------------------------------------------------------- intersection families
def _junction(
    cfg: SyntheticWorldConfig, rng: np.random.Generator, ego_red: bool, to_arm: str, family: str, maneuver: str
) -> Scenario:
    times = sim_times(cfg)
    n = len(times)
    layout = roads.intersection(cfg)
    for phi in roads.ARM_DIRECTIONS.values():
        u = roads._unit(phi)
        arm = Path(np.array([(cfg.intersection_half_size + 1.0) * u, cfg.road_length_ahead * u]))
        for side in (1.0, -1.0):
            roads.add_roadside_scenery(layout, arm, cfg.lane_width + cfg.walkway_width, side, rng)
    route, s_entry, _ = roads.route_through(layout, "W", to_arm)
    s_stop = float(layout.anchors["stop_W"][0])
    red = {"W": ego_red, "E": ego_red, "N": not ego_red, "S": not ego_red}
    light_states: Dict[str, bool] = {}
    for a in roads.ARM_DIRECTIONS:
        for b in roads.ARM_DIRECTIONS:
            if a != b:
                for cid in layout.path_ids[f"{a}>{b}"]:
                    light_states[cid] = red[a]
    poles = [(layout.anchors[f"light_{a}"], red[a]) for a in roads.ARM_DIRECTIONS]
    cruise = float(rng.uniform(7.0, 12.0))
    # ego position at t=0: some metres before the stop line
    if ego_red:
        d_t0 = float(rng.uniform(4.0, 20.0))
    elif maneuver in ("turn_left", "turn_right"):
        d_t0 = float(rng.uniform(0.0, 3.0))  # close enough that the (slow) turn happens within the horizon
    else:
        d_t0 = float(rng.uniform(5.0, 30.0))
    s_t0 = s_stop - cfg.ego_front - d_t0
    v0 = cruise
    obstacles: List[Obstacle] = []
    actors: List[Actor] = []
    if ego_red:
        v0 = min(cruise, stopping_speed(s_stop - 1.0 - cfg.ego_front - (s_t0 - cruise * 1.5), cfg))
        obstacles.append(Obstacle(np.full(n, s_stop - 0.5), np.zeros(n), np.ones(n, bool), min_gap=1.0))
        if rng.random() < 0.4:  # a vehicle already waiting at the line
            size = vehicle_size(rng)
            p_in = layout.paths["in_W"]
            s_wait = s_stop - 1.5 - size[0] / 2
            waiting = static_actor("vehicle", size, p_in.pose(s_wait), n)
            actors.append(waiting)
            obstacles.append(Obstacle(np.full(n, s_wait - size[0] / 2), np.zeros(n), np.ones(n, bool), 2.0))
        for arm in ("N", "S"):  # cross traffic has green and flows through
            if rng.random() < 0.7:
                cross, _, _ = roads.route_through(layout, arm, {"N": "S", "S": "N"}[arm])
                v = float(rng.uniform(6.0, 11.0))
                s_c = float(rng.uniform(cross.length * 0.2, cross.length * 0.45)) + v * (times - times[0])
                actors.append(actor_on_path("vehicle", vehicle_size(rng), cross, s_c, times))
    else:
        for arm in ("N", "S"):  # cross traffic waits at its red light
            if rng.random() < 0.7:
                p_in = layout.paths[f"in_{arm}"]
                size = vehicle_size(rng)
                s_wait = float(layout.anchors[f"stop_{arm}"][0]) - 1.5 - size[0] / 2
                actors.append(static_actor("vehicle", size, p_in.pose(s_wait), n))
        if maneuver != "turn_left" and rng.random() < 0.5:  # oncoming traffic from the east
            on_route, _, _ = roads.route_through(layout, "E", "W")
            v = float(rng.uniform(6.0, 10.0))
            s_c = float(rng.uniform(on_route.length * 0.25, on_route.length * 0.4)) + v * (times - times[0])
            actors.append(actor_on_path("vehicle", vehicle_size(rng), on_route, s_c, times))
    for arm in ("N", "S", "E"):  # pedestrians waiting on corners, off the road
        if rng.random() < 0.3:
            p = layout.anchors[f"crosswalk_{arm}"] + roads._unit(roads.ARM_DIRECTIONS[arm] + np.pi / 2) * (
                cfg.lane_width + 1.2
            )
            actors.append(static_actor("pedestrian", PEDESTRIAN_SIZE, np.array([*p, 0.0]), n))
    s0 = s_t0 - v0 * 1.5
    s, v, a = drive_expert(route, s0, v0, cruise, obstacles, cfg, times)
    command = {"turn_left": "left", "turn_right": "right"}.get(maneuver, "straight")
    facts = {
        "topology": "a road approaching a four-way intersection",
        "lanes": 1,
        "maneuver": maneuver,
        "light_red": ego_red,
        "cruise": cruise,
        "stop_s": s_stop,
        "waiting_lead": ego_red and len(obstacles) > 1,
    }
    return Scenario(family, layout, route, s, v, a, actors, command, light_states, poles, facts)


def red_light(cfg: SyntheticWorldConfig, rng: np.random.Generator) -> Scenario:
    return _junction(cfg, rng, True, "E", "red_light", "stop_at_red")


def green_light(cfg: SyntheticWorldConfig, rng: np.random.Generator) -> Scenario:
    return _junction(cfg, rng, False, "E", "green_light", "go_straight")


def turn(cfg: SyntheticWorldConfig, rng: np.random.Generator) -> Scenario:
    to_arm = str(rng.choice(["N", "E", "S"]))
    maneuver = {"N": "turn_left", "E": "go_straight", "S": "turn_right"}[to_arm]
    return _junction(cfg, rng, False, to_arm, "turn", maneuver)


BUILDERS: Dict[str, Callable[[SyntheticWorldConfig, np.random.Generator], Scenario]] = {
    "lane_follow_straight": lambda cfg, rng: lane_follow(cfg, rng, curved=False),
    "lane_follow_curve": lambda cfg, rng: lane_follow(cfg, rng, curved=True),
    "car_follow_braking": car_follow_braking,
    "red_light": red_light,
    "green_light": green_light,
    "pedestrian_crossing": pedestrian_crossing,
    "static_obstacle": static_obstacle,
    "turn": turn,
}


def build_scenario(family: str, cfg: SyntheticWorldConfig, rng: np.random.Generator) -> Scenario:
    """Simulate one scenario of ``family``."""
    if family not in BUILDERS:
        raise ValueError(f"unknown scenario family {family!r}; known: {sorted(BUILDERS)}")
    return BUILDERS[family](cfg, rng)
