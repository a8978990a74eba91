"""Stand-ins for the parts of NAVSIM and nuplan-devkit that cophy-agent uses.

They carry NAVSIM's names, fields and behaviour (as far as the builders, the
agent and the synthetic world use them), so the project runs, trains and is
tested without NAVSIM installed.  ``cophy_agent.navsim_api`` exports either
these or the real classes; nothing else imports this module directly.
"""

from __future__ import annotations

import abc
from dataclasses import asdict, dataclass, field
from enum import IntEnum
from typing import Any, Dict, List, Optional, Union

import numpy as np
import torch

from cophy_agent.geometry import global_to_local

NAVSIM_INTERVAL_LENGTH = 0.5


# ---------------------------------------------------------------------------- nuplan
class SemanticMapLayer(IntEnum):
    """nuPlan's map layers (same members and values as nuplan.common.maps.maps_datatypes)."""

    LANE = 0
    INTERSECTION = 1
    STOP_LINE = 2
    TURN_STOP = 3
    CROSSWALK = 4
    DRIVABLE_AREA = 5
    YIELD = 6
    TRAFFIC_LIGHT = 7
    STOP_SIGN = 8
    EXTENDED_PUDO = 9
    SPEED_BUMP = 10
    LANE_CONNECTOR = 11
    BASELINE_PATHS = 12
    BOUNDARIES = 13
    WALKWAYS = 14
    CARPARK_AREA = 15
    PUDO = 16
    ROADBLOCK = 17
    ROADBLOCK_CONNECTOR = 18

    @classmethod
    def deserialize(cls, name: str) -> SemanticMapLayer:
        return cls[name.upper()]


@dataclass
class Point2D:
    """A 2-D point (nuPlan's ``Point2D``)."""

    x: float
    y: float

    @property
    def array(self) -> np.ndarray:
        return np.array([self.x, self.y], dtype=np.float64)


@dataclass
class StateSE2(Point2D):
    """A pose x, y, heading (nuPlan's ``StateSE2``)."""

    heading: float = 0.0

    @property
    def point(self) -> Point2D:
        return Point2D(self.x, self.y)

    def serialize(self) -> List[float]:
        return [self.x, self.y, self.heading]


@dataclass
class TrajectorySampling:
    """Sampling of a trajectory: give two of num_poses, time_horizon, interval_length."""

    num_poses: Optional[int] = None
    time_horizon: Optional[float] = None
    interval_length: Optional[float] = None

    def __post_init__(self) -> None:
        given = [v is not None for v in (self.num_poses, self.time_horizon, self.interval_length)]
        if sum(given) < 2:
            raise ValueError("TrajectorySampling needs two of num_poses, time_horizon, interval_length")
        if self.num_poses is None:
            self.num_poses = int(round(self.time_horizon / self.interval_length))
        elif self.time_horizon is None:
            self.time_horizon = self.num_poses * self.interval_length
        elif self.interval_length is None:
            self.interval_length = self.time_horizon / self.num_poses
        if abs(self.num_poses * self.interval_length - self.time_horizon) > 1e-6:
            raise ValueError(
                f"inconsistent TrajectorySampling: num_poses={self.num_poses} x interval_length="
                f"{self.interval_length} != time_horizon={self.time_horizon}"
            )

    @property
    def step_time(self) -> float:
        return float(self.interval_length)


# ---------------------------------------------------------------------------- navsim dataclasses
@dataclass
class Camera:
    """One camera: image (H, W, 3) uint8 or None when not loaded."""

    image: Optional[np.ndarray] = None
    sensor2lidar_rotation: Optional[np.ndarray] = None  # (3, 3)
    sensor2lidar_translation: Optional[np.ndarray] = None  # (3,)
    intrinsics: Optional[np.ndarray] = None  # (3, 3)
    distortion: Optional[np.ndarray] = None  # (5,)


@dataclass
class Cameras:
    """The eight cameras of a frame."""

    cam_f0: Camera
    cam_l0: Camera
    cam_l1: Camera
    cam_l2: Camera
    cam_r0: Camera
    cam_r1: Camera
    cam_r2: Camera
    cam_b0: Camera


@dataclass
class Lidar:
    """Merged point cloud (6, n): x, y, z, intensity, ring, lidar id; None when not loaded."""

    lidar_pc: Optional[np.ndarray] = None


@dataclass
class EgoStatus:
    """Ego state: pose (3,), velocity (2,), acceleration (2,), driving command (4,) one-hot."""

    ego_pose: np.ndarray
    ego_velocity: np.ndarray
    ego_acceleration: np.ndarray
    driving_command: np.ndarray
    in_global_frame: bool = False


@dataclass
class AgentInput:
    """What an agent sees: lists over the history frames, the last is the current frame."""

    ego_statuses: List[EgoStatus]
    cameras: List[Cameras]
    lidars: List[Lidar]


@dataclass
class Annotations:
    """Boxes (N, 7) x, y, z, length, width, height, heading in the frame's ego frame."""

    boxes: np.ndarray
    names: List[str]
    velocity_3d: np.ndarray
    instance_tokens: List[str]
    track_tokens: List[str]

    def __post_init__(self) -> None:
        n = len(self.boxes)
        for name in ("names", "velocity_3d", "instance_tokens", "track_tokens"):
            if len(getattr(self, name)) != n:
                raise ValueError(f"Annotations.{name} has {len(getattr(self, name))} entries, boxes has {n}")


@dataclass
class SceneMetadata:
    log_name: str
    scene_token: str
    map_name: str
    initial_token: str
    num_history_frames: int
    num_future_frames: int
    corresponding_original_scene: Optional[str] = None
    corresponding_original_initial_token: Optional[str] = None


@dataclass
class Frame:
    token: str
    timestamp: int
    roadblock_ids: List[str]
    traffic_lights: List[Any]  # (lane_connector_id: str, is_red: bool)
    annotations: Annotations
    ego_status: EgoStatus  # ego_pose in the global frame
    lidar: Lidar
    cameras: Cameras


@dataclass
class Trajectory:
    """Poses (T, 3) x, y, heading in the ego rear-axle frame."""

    poses: np.ndarray
    trajectory_sampling: TrajectorySampling = field(
        default_factory=lambda: TrajectorySampling(time_horizon=4, interval_length=0.5)
    )

    def __post_init__(self) -> None:
        if self.poses.ndim != 2 or self.poses.shape[-1] != 3:
            raise ValueError(f"Trajectory.poses must have shape (T, 3), got {self.poses.shape}")
        if self.poses.shape[0] != self.trajectory_sampling.num_poses:
            raise ValueError(
                f"Trajectory has {self.poses.shape[0]} poses but its sampling says {self.trajectory_sampling.num_poses}"
            )


@dataclass
class Scene:
    """A scene: history + future frames, the map and metadata."""

    scene_metadata: SceneMetadata
    map_api: Any
    frames: List[Frame]
    extended_traffic_light_data: Optional[List[Any]] = None
    extended_detections_tracks: Optional[List[Any]] = None

    def get_future_trajectory(self, num_trajectory_frames: Optional[int] = None) -> Trajectory:
        """Future ego poses relative to the current frame."""
        if num_trajectory_frames is None:
            num_trajectory_frames = self.scene_metadata.num_future_frames
        start = self.scene_metadata.num_history_frames - 1
        poses = np.array([f.ego_status.ego_pose for f in self.frames[start : start + num_trajectory_frames + 1]])
        local = global_to_local(poses[1:], poses[0])
        return Trajectory(local, TrajectorySampling(num_poses=len(local), interval_length=NAVSIM_INTERVAL_LENGTH))

    def get_history_trajectory(self, num_trajectory_frames: Optional[int] = None) -> Trajectory:
        """History ego poses relative to the current frame (the last is the origin)."""
        if num_trajectory_frames is None:
            num_trajectory_frames = self.scene_metadata.num_history_frames
        start = self.scene_metadata.num_history_frames - num_trajectory_frames
        end = self.scene_metadata.num_history_frames
        poses = np.array([f.ego_status.ego_pose for f in self.frames[start:end]])
        local = global_to_local(poses, poses[-1])
        return Trajectory(local, TrajectorySampling(num_poses=len(local), interval_length=NAVSIM_INTERVAL_LENGTH))

    def get_agent_input(self) -> AgentInput:
        """The agent's view: history ego statuses in the current ego frame, sensors as loaded."""
        n = self.scene_metadata.num_history_frames
        current = self.frames[n - 1].ego_status.ego_pose
        statuses, cameras, lidars = [], [], []
        for frame in self.frames[:n]:
            status = frame.ego_status
            statuses.append(
                EgoStatus(
                    ego_pose=global_to_local(status.ego_pose[None], current)[0].astype(np.float32),
                    ego_velocity=status.ego_velocity,
                    ego_acceleration=status.ego_acceleration,
                    driving_command=status.driving_command,
                )
            )
            cameras.append(frame.cameras)
            lidars.append(frame.lidar)
        return AgentInput(statuses, cameras, lidars)


@dataclass
class SensorConfig:
    """Which sensors to load: True / False, or the list of history indices to load."""

    cam_f0: Union[bool, List[int]]
    cam_l0: Union[bool, List[int]]
    cam_l1: Union[bool, List[int]]
    cam_l2: Union[bool, List[int]]
    cam_r0: Union[bool, List[int]]
    cam_r1: Union[bool, List[int]]
    cam_r2: Union[bool, List[int]]
    cam_b0: Union[bool, List[int]]
    lidar_pc: Union[bool, List[int]]

    def get_sensors_at_iteration(self, iteration: int) -> List[str]:
        """Names of the sensors to load at history index ``iteration``."""
        sensors = []
        for name, include in asdict(self).items():
            if isinstance(include, bool) and include:
                sensors.append(name)
            elif isinstance(include, list) and iteration in include:
                sensors.append(name)
        return sensors

    @classmethod
    def build_all_sensors(cls, include: Union[bool, List[int]] = True) -> SensorConfig:
        return cls(*([include] * 9))

    @classmethod
    def build_no_sensors(cls) -> SensorConfig:
        return cls.build_all_sensors(include=False)


# ---------------------------------------------------------------------------- abstract interfaces
class AbstractFeatureBuilder(abc.ABC):
    """Computes an agent's features from its ``AgentInput`` (no ground truth)."""

    @abc.abstractmethod
    def get_unique_name(self) -> str: ...

    @abc.abstractmethod
    def compute_features(self, agent_input: AgentInput) -> Dict[str, torch.Tensor]: ...


class AbstractTargetBuilder(abc.ABC):
    """Computes training targets from a ``Scene`` (has ground truth)."""

    @abc.abstractmethod
    def get_unique_name(self) -> str: ...

    @abc.abstractmethod
    def compute_targets(self, scene: Scene) -> Dict[str, torch.Tensor]: ...


class AbstractAgent(torch.nn.Module, abc.ABC):
    """NAVSIM's agent interface (main-branch signature)."""

    requires_scene = False

    def __init__(self, trajectory_sampling: TrajectorySampling, requires_scene: bool = False):
        super().__init__()
        self.requires_scene = requires_scene
        self._trajectory_sampling = trajectory_sampling

    @abc.abstractmethod
    def name(self) -> str: ...

    @abc.abstractmethod
    def get_sensor_config(self) -> SensorConfig: ...

    @abc.abstractmethod
    def initialize(self) -> None: ...

    def forward(self, features: Dict[str, torch.Tensor]) -> Dict[str, torch.Tensor]:
        raise NotImplementedError

    def get_feature_builders(self) -> List[AbstractFeatureBuilder]:
        raise NotImplementedError

    def get_target_builders(self) -> List[AbstractTargetBuilder]:
        raise NotImplementedError

    def compute_trajectory(self, agent_input: AgentInput, scene: Optional[Scene] = None) -> Trajectory:
        """Run the feature builders on one input and return the planned trajectory."""
        self.eval()
        features: Dict[str, torch.Tensor] = {}
        for builder in self.get_feature_builders():
            features.update(builder.compute_features(agent_input))
        features = {k: v.unsqueeze(0) for k, v in features.items()}
        with torch.no_grad():
            poses = self.forward(features)["trajectory"].squeeze(0).numpy()
        return Trajectory(poses, self._trajectory_sampling)

    def compute_loss(self, features, targets, predictions) -> torch.Tensor:
        raise NotImplementedError("No loss implemented for this agent")

    def get_optimizers(self):
        raise NotImplementedError("No optimizers implemented for this agent")

    def get_training_callbacks(self) -> list:
        return []
