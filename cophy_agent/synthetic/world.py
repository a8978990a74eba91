"""The synthetic world: deterministic scene records and NAVSIM-shaped ``Scene`` objects.

``generate_record`` simulates one scenario and stores it as a plain
``SceneRecord`` (numpy arrays and strings, no NAVSIM classes, so a dataset
written with the stand-ins loads where NAVSIM is installed and vice versa).
``record_to_scene`` turns a record into ``navsim_api.Scene`` with a
``SyntheticMap`` and renders only the sensors a ``SensorConfig`` asks for.
``SyntheticSceneLoader`` offers NAVSIM's ``SceneLoader`` interface on top.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, field
from typing import Dict, List, Optional, Sequence, Tuple

import numpy as np

from cophy_agent import navsim_api as nav
from cophy_agent.config import SCENARIO_FAMILIES, SyntheticWorldConfig
from cophy_agent.geometry import global_to_local, local_to_global, points_global_to_local, points_local_to_global
from cophy_agent.synthetic import roads, sensors
from cophy_agent.synthetic.map_api import SyntheticMap
from cophy_agent.synthetic.scenarios import COMMANDS, Scenario, build_scenario, frame_step_indices, sim_times

SPLITS: Dict[str, int] = {"train": 0, "val": 1, "test": 2}
MAP_LOCATIONS = ("sg-one-north", "us-ma-boston", "us-nv-las-vegas-strip", "us-pa-pittsburgh-hazelwood")
SCENES_PER_LOG = 50
_TIMESTAMP_BASE = 1_620_000_000_000_000  # microseconds


@dataclass
class SceneRecord:
    """Everything about one synthetic scene, as plain arrays in the global frame."""

    token: str  # current frame token (NAVSIM's initial_token)
    scene_token: str
    log_name: str
    map_name: str
    split: str
    seed: int
    index: int
    family: str
    command: str
    description: str
    frame_tokens: List[str]
    timestamps: List[int]
    ego_poses: np.ndarray  # (F, 3) global x, y, heading
    ego_velocity: np.ndarray  # (F, 2) ego frame
    ego_acceleration: np.ndarray  # (F, 2) ego frame
    actor_names: List[str]
    actor_sizes: np.ndarray  # (A, 3) length, width, height
    actor_tracks: List[str]
    actor_poses: np.ndarray  # (A, F, 3) global
    actor_speeds: np.ndarray  # (A, F)
    map_elements: List[roads.MapElement]  # global frame
    lane_marks: List[roads.LaneMark]  # global frame
    light_states: Dict[str, bool]  # lane connector id -> is_red
    light_poles: List[Tuple[np.ndarray, bool]]  # (position (2,), is_red), global
    route: np.ndarray  # (P, 2) global, the expert's route
    scenery_names: List[str]  # unannotated buildings and trees (sensors only)
    scenery_boxes: np.ndarray  # (S, 7) x, y, z, length, width, height, heading, global
    num_history_frames: int
    facts: Dict[str, object] = field(default_factory=dict)

    @property
    def num_frames(self) -> int:
        return len(self.frame_tokens)

    @property
    def current_index(self) -> int:
        return self.num_history_frames - 1

    @property
    def driving_command(self) -> np.ndarray:
        one_hot = np.zeros(len(COMMANDS), dtype=np.float32)
        one_hot[COMMANDS.index(self.command)] = 1.0
        return one_hot


def _token(*parts) -> str:
    return hashlib.sha1(":".join(str(p) for p in parts).encode()).hexdigest()[:16]


def scene_token_of(cfg: SyntheticWorldConfig, seed: int, split: str, index: int) -> str:
    """The token (current frame) of scene ``index`` of ``split``, known without simulating it."""
    return _token(seed, split, index, cfg.num_history_frames - 1)


def scene_rng(seed: int, split: str, index: int) -> np.random.Generator:
    """The random generator of scene ``index`` of ``split``; splits never share scenes."""
    if split not in SPLITS:
        raise ValueError(f"unknown split {split!r}; use one of {list(SPLITS)}")
    if index < 0:
        raise ValueError(f"scene index must be >= 0, got {index}")
    return np.random.default_rng([int(seed), SPLITS[split], int(index)])


def choose_family(cfg: SyntheticWorldConfig, rng: np.random.Generator) -> str:
    names = [f for f in SCENARIO_FAMILIES if cfg.family_weights.get(f, 0.0) > 0]
    if not names:
        raise ValueError("family_weights gives no scenario family a positive weight")
    weights = np.array([cfg.family_weights[f] for f in names], dtype=np.float64)
    return str(rng.choice(names, p=weights / weights.sum()))


def generate_record(
    cfg: SyntheticWorldConfig, seed: int, split: str, index: int, family: Optional[str] = None
) -> SceneRecord:
    """Simulate scene ``index`` of ``split`` for ``seed`` (the family is drawn unless given)."""
    rng = scene_rng(seed, split, index)
    family = family or choose_family(cfg, rng)
    scenario = build_scenario(family, cfg, rng)
    # random placement in the world: rotation and translation of the layout frame
    origin = np.array([rng.uniform(-5000, 5000), rng.uniform(-5000, 5000), rng.uniform(-np.pi, np.pi)])
    map_name = str(rng.choice(MAP_LOCATIONS))
    return _record_from_scenario(cfg, scenario, origin, map_name, seed, split, index)


def _record_from_scenario(
    cfg: SyntheticWorldConfig, sc: Scenario, origin: np.ndarray, map_name: str, seed: int, split: str, index: int
) -> SceneRecord:
    steps = frame_step_indices(cfg)
    times = sim_times(cfg)
    ego_layout = sc.route.pose(sc.ego_s[steps])  # (F, 3)
    ego_poses = local_to_global(ego_layout, origin)
    kappa = sc.route.curvature(sc.ego_s[steps])
    v, a = sc.ego_v[steps], sc.ego_a[steps]
    ego_velocity = np.stack([v, np.zeros_like(v)], axis=-1)
    ego_acceleration = np.stack([a, v**2 * kappa], axis=-1)
    frame_tokens = [_token(seed, split, index, f) for f in range(cfg.num_frames)]
    stamp0 = _TIMESTAMP_BASE + (SPLITS[split] * 10_000_000 + index) * 100_000_000
    timestamps = [int(stamp0 + round((times[k] - times[0]) * 1e6)) for k in steps]
    actor_poses = np.array([local_to_global(actor.poses[steps], origin) for actor in sc.actors]).reshape(
        -1, len(steps), 3
    )
    actor_speeds = np.array([actor.speeds[steps] for actor in sc.actors]).reshape(-1, len(steps))
    elements = [
        roads.MapElement(
            e.id,
            e.layer,
            points_local_to_global(e.polygon, origin),
            None if e.centerline is None else points_local_to_global(e.centerline, origin),
        )
        for e in sc.layout.elements
    ]
    marks = [roads.LaneMark(points_local_to_global(m.points, origin), m.dashed) for m in sc.layout.marks]
    poles = [(points_local_to_global(p, origin), red) for p, red in sc.light_poles]
    record = SceneRecord(
        token=frame_tokens[cfg.num_history_frames - 1],
        scene_token=_token("scene", seed, split, index),
        log_name=f"synthetic-{split}-seed{seed}-{index // SCENES_PER_LOG:04d}",
        map_name=map_name,
        split=split,
        seed=int(seed),
        index=int(index),
        family=sc.family,
        command=sc.command,
        description="",
        frame_tokens=frame_tokens,
        timestamps=timestamps,
        ego_poses=ego_poses,
        ego_velocity=ego_velocity,
        ego_acceleration=ego_acceleration,
        actor_names=[actor.name for actor in sc.actors],
        actor_sizes=np.array([actor.size for actor in sc.actors], dtype=np.float64).reshape(-1, 3),
        actor_tracks=[_token("track", seed, split, index, i) for i in range(len(sc.actors))],
        actor_poses=actor_poses,
        actor_speeds=actor_speeds,
        map_elements=elements,
        lane_marks=marks,
        light_states=dict(sc.light_states),
        light_poles=poles,
        route=points_local_to_global(sc.route.points, origin),
        scenery_names=[name for name, _ in sc.layout.scenery],
        scenery_boxes=_boxes_to_global(np.array([box for _, box in sc.layout.scenery]).reshape(-1, 7), origin),
        num_history_frames=cfg.num_history_frames,
        facts={k: v for k, v in sc.facts.items() if isinstance(v, (bool, int, float, str))},
    )
    record.description = describe(record, sc, cfg)
    return record


def _boxes_to_global(boxes: np.ndarray, origin: np.ndarray) -> np.ndarray:
    out = boxes.copy()
    if len(boxes):
        poses = local_to_global(boxes[:, [0, 1, 6]], origin)
        out[:, 0], out[:, 1], out[:, 6] = poses[:, 0], poses[:, 1], poses[:, 2]
    return out


# ----------------------------------------------------------------------------- description text
def describe(record: SceneRecord, sc: Scenario, cfg: SyntheticWorldConfig) -> str:
    """The ground-truth scene description a driving VLM should produce (the embedded teacher caption)."""
    cur = record.current_index
    ego = record.ego_poses[cur]
    facts = sc.facts
    parts = [f"The ego vehicle is driving on {facts['topology']} at {record.ego_velocity[cur, 0]:.0f} m/s."]
    if "light_red" in facts:
        d = float(facts["stop_s"]) - sc.ego_s[frame_step_indices(cfg)[cur]] - cfg.ego_front
        state = "red" if facts["light_red"] else "green"
        parts.append(f"The traffic light for the ego lane is {state}, the stop line is {max(d, 0.0):.0f} m ahead.")
    else:
        parts.append("There is no traffic light ahead.")
    # lead vehicle: nearest vehicle ahead close to the route
    local = [global_to_local(p[cur][None], ego)[0] for p in record.actor_poses]
    lead_d, lead_speed = None, 0.0
    for name, pose, speed in zip(record.actor_names, local, record.actor_speeds[:, cur] if len(local) else []):
        if name == "vehicle" and 0.0 < pose[0] < 50.0 and abs(pose[1]) < cfg.lane_width / 2 and abs(pose[2]) < 0.6:
            if lead_d is None or pose[0] < lead_d:
                lead_d, lead_speed = float(pose[0]), float(speed)
    if lead_d is not None:
        motion = "stopped" if lead_speed < 0.5 else ("braking" if sc.family == "car_follow_braking" else "moving")
        parts.append(f"A vehicle is ahead in the ego lane, {lead_d:.0f} m away, {motion}.")
    else:
        parts.append("The ego lane ahead is clear of vehicles.")
    n_ped_road, n_ped = 0, 0
    for name, pose in zip(record.actor_names, local):
        if name == "pedestrian" and np.hypot(pose[0], pose[1]) < 40.0:
            n_ped += 1
    if sc.family == "pedestrian_crossing":
        n_ped_road = int(facts.get("crossing", 0))
        parts.append(
            f"{n_ped_road} pedestrian{'s' if n_ped_road != 1 else ''} "
            f"{'are' if n_ped_road != 1 else 'is'} crossing at the crosswalk ahead."
        )
    elif n_ped:
        parts.append(f"{n_ped} pedestrian{'s' if n_ped != 1 else ''} on the sidewalk nearby.")
    else:
        parts.append("No pedestrians nearby.")
    if sc.family == "static_obstacle":
        kind = {"cones": "Traffic cones block", "barrier": "A barrier blocks", "generic_object": "An object blocks"}[
            str(facts["obstacle_kind"])
        ]
        parts.append(f"{kind} the ego lane ahead; the left lane is free.")
    maneuver = {
        "keep_lane": "keep the lane and cruise",
        "follow_braking_lead": "slow down and keep a safe distance to the braking lead vehicle",
        "yield_pedestrians": "yield to the pedestrians and stop before the crosswalk",
        "change_lane_left": "change lanes to the left to pass the obstacle",
        "stop_at_red": "stop before the stop line and wait for green",
        "go_straight": "go straight through the intersection",
        "turn_left": "turn left at the intersection",
        "turn_right": "turn right at the intersection",
    }[str(facts["maneuver"])]
    parts.append(f"The ego vehicle should {maneuver}.")
    return " ".join(parts)


# ----------------------------------------------------------------------------- NAVSIM objects
def frame_annotations(record: SceneRecord, frame: int, cfg: SyntheticWorldConfig) -> nav.Annotations:
    """Agents within ``annotation_range`` at ``frame``, in that frame's ego frame."""
    ego = record.ego_poses[frame]
    boxes, names, vel, inst, tracks = [], [], [], [], []
    for i, name in enumerate(record.actor_names):
        pose = global_to_local(record.actor_poses[i, frame][None], ego)[0]
        if np.hypot(pose[0], pose[1]) > cfg.annotation_range:
            continue
        length, width, height = record.actor_sizes[i]
        boxes.append([pose[0], pose[1], height / 2.0, length, width, height, pose[2]])
        speed = record.actor_speeds[i, frame]
        vel.append([speed * np.cos(pose[2]), speed * np.sin(pose[2]), 0.0])
        names.append(name)
        tracks.append(record.actor_tracks[i])
        inst.append(_token(record.actor_tracks[i], frame))
    return nav.Annotations(
        boxes=np.array(boxes, dtype=np.float64).reshape(-1, 7),
        names=names,
        velocity_3d=np.array(vel, dtype=np.float64).reshape(-1, 3),
        instance_tokens=inst,
        track_tokens=tracks,
    )


_GROUND_ORDER = (
    (roads.WALKWAY, "walkway"),
    (roads.LANE, "road"),
    (roads.LANE_CONNECTOR, "road"),
    (roads.INTERSECTION, "intersection"),
    (roads.CROSSWALK, "crosswalk"),
    (roads.STOP_LINE, "stop_line"),
)
_LANE_MARK_WIDTH = 0.15  # metres
_SENSOR_RANGE = 120.0  # map elements farther than this are not drawn


def sensor_scene(record: SceneRecord, frame: int) -> sensors.SensorScene:
    """What the sensors see at ``frame``, in that frame's ego frame."""
    ego = record.ego_poses[frame]
    ground = []
    for layer, material in _GROUND_ORDER:
        for element in record.map_elements:
            if element.layer != layer:
                continue
            local = points_global_to_local(element.polygon, ego)
            if np.min(np.hypot(local[:, 0], local[:, 1])) > _SENSOR_RANGE and layer != roads.INTERSECTION:
                continue
            ground.append(sensors.GroundPolygon(local, material))
    lines = [
        sensors.GroundLine(points_global_to_local(m.points, ego), "lane_mark", _LANE_MARK_WIDTH, dashed=m.dashed)
        for m in record.lane_marks
    ]
    boxes, names = [], []
    for i, name in enumerate(record.actor_names):
        pose = global_to_local(record.actor_poses[i, frame][None], ego)[0]
        length, width, height = record.actor_sizes[i]
        boxes.append([pose[0], pose[1], height / 2.0, length, width, height, pose[2]])
        names.append(name)
    for name, box in zip(record.scenery_names, record.scenery_boxes):
        pose = global_to_local(box[[0, 1, 6]][None], ego)[0]
        if np.hypot(pose[0], pose[1]) < _SENSOR_RANGE:
            boxes.append([pose[0], pose[1], box[2], box[3], box[4], box[5], pose[2]])
            names.append(name)
    lights = []
    for position, red in record.light_poles:
        p = points_global_to_local(np.asarray(position)[None], ego)[0]
        lights.append((float(p[0]), float(p[1]), bool(red)))
    return sensors.SensorScene(ground, lines, np.array(boxes, dtype=np.float64).reshape(-1, 7), names, lights)


def _empty_cameras() -> nav.Cameras:
    return nav.Cameras(**{name: nav.Camera() for name in sensors.CAMERA_NAMES})


def render_frame_sensors(
    record: SceneRecord, frame: int, names: Sequence[str], cfg: SyntheticWorldConfig
) -> Tuple[nav.Cameras, nav.Lidar]:
    """Render the named sensors (camera names and/or ``lidar_pc``) of one frame."""
    if not names:
        return _empty_cameras(), nav.Lidar()
    view = sensor_scene(record, frame)
    rig = sensors.camera_rig(cfg)
    cams = {}
    for cam in sensors.CAMERA_NAMES:
        if cam in names:
            spec = rig[cam]
            cams[cam] = nav.Camera(
                image=sensors.render_camera(view, spec, cfg),
                sensor2lidar_rotation=spec.sensor2lidar_rotation,
                sensor2lidar_translation=spec.sensor2lidar_translation,
                intrinsics=spec.intrinsics,
                distortion=spec.distortion,
            )
        else:
            cams[cam] = nav.Camera()
    lidar = nav.Lidar(sensors.render_lidar(view, cfg)) if "lidar_pc" in names else nav.Lidar()
    return nav.Cameras(**cams), lidar


class SensorSource:
    """Where sensor data comes from: rendered from the record (default) or read from disk first."""

    def load(
        self, record: SceneRecord, frame: int, names: Sequence[str], cfg: SyntheticWorldConfig
    ) -> Tuple[nav.Cameras, nav.Lidar]:
        return render_frame_sensors(record, frame, names, cfg)


def record_to_scene(
    record: SceneRecord, cfg: SyntheticWorldConfig, sensor_config=None, source: Optional[SensorSource] = None
) -> nav.Scene:
    """A NAVSIM ``Scene`` of the record with only the sensors ``sensor_config`` asks for."""
    source = source or SensorSource()
    frames = []
    for f in range(record.num_frames):
        names = sensor_config.get_sensors_at_iteration(f) if sensor_config is not None else []
        cameras, lidar = source.load(record, f, names, cfg)
        status = nav.EgoStatus(
            ego_pose=record.ego_poses[f].astype(np.float64),
            ego_velocity=record.ego_velocity[f].astype(np.float32),
            ego_acceleration=record.ego_acceleration[f].astype(np.float32),
            driving_command=record.driving_command,
            in_global_frame=True,
        )
        frames.append(
            nav.Frame(
                token=record.frame_tokens[f],
                timestamp=record.timestamps[f],
                roadblock_ids=[],
                traffic_lights=[(str(cid), bool(red)) for cid, red in sorted(record.light_states.items())],
                annotations=frame_annotations(record, f, cfg),
                ego_status=status,
                lidar=lidar,
                cameras=cameras,
            )
        )
    metadata = nav.SceneMetadata(
        log_name=record.log_name,
        scene_token=record.scene_token,
        map_name=record.map_name,
        initial_token=record.token,
        num_history_frames=record.num_history_frames,
        num_future_frames=record.num_frames - record.num_history_frames,
    )
    return nav.Scene(scene_metadata=metadata, map_api=SyntheticMap(record.map_name, record.map_elements), frames=frames)


class SyntheticSceneLoader:
    """NAVSIM ``SceneLoader``-like access to ``num_scenes`` synthetic scenes of one split."""

    def __init__(
        self,
        cfg: SyntheticWorldConfig,
        seed: int,
        split: str,
        num_scenes: int,
        sensor_config=None,
        records: Optional[List[SceneRecord]] = None,
        source: Optional[SensorSource] = None,
    ):
        self.cfg = cfg
        self.sensor_config = sensor_config if sensor_config is not None else nav.SensorConfig.build_no_sensors()
        self.source = source
        if records is None:
            records = [generate_record(cfg, seed, split, i) for i in range(num_scenes)]
        self.records = {r.token: r for r in records}

    @property
    def tokens(self) -> List[str]:
        return list(self.records)

    def __len__(self) -> int:
        return len(self.records)

    def _record(self, token: str) -> SceneRecord:
        if token not in self.records:
            raise KeyError(f"token {token!r} is not in this loader ({len(self.records)} scenes)")
        return self.records[token]

    def get_scene_from_token(self, token: str) -> nav.Scene:
        return record_to_scene(self._record(token), self.cfg, self.sensor_config, self.source)

    def get_agent_input_from_token(self, token: str) -> nav.AgentInput:
        return self.get_scene_from_token(token).get_agent_input()

    def get_tokens_list_per_log(self) -> Dict[str, List[str]]:
        logs: Dict[str, List[str]] = {}
        for token, record in self.records.items():
            logs.setdefault(record.log_name, []).append(token)
        return logs
