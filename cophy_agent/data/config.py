"""The data side's part of ``CoPhyConfig``: sensors and their features, the BEV maps and the vocabulary.

Each class is one concern's fields with its checks; ``cophy_agent.config.CoPhyConfig`` composes them (the field
names stay flat: ``cfg.lidar_pixels_per_meter``).  Units: metres, seconds, radians.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Dict, Tuple

# The ego vehicle (nuPlan's Chrysler Pacifica), shared by the agent and the synthetic world.
EGO_LENGTH = 5.176
EGO_WIDTH = 2.297
EGO_REAR_AXLE_TO_CENTER = 1.461
EGO_HEIGHT = 1.777

# BEV semantic classes (TransFuser's 7 + WoTE's ego box). Index = class id.
BEV_CLASS_NAMES: Tuple[str, ...] = (
    "background",
    "road",
    "walkway",
    "centerline",
    "static_object",
    "vehicle",
    "pedestrian",
    "ego",
)


@dataclass
class SensorFields:
    """Poses and frames, the modalities and their TransFuser-style features (camera, LiDAR, ego status)."""

    # ---- trajectory / time -------------------------------------------------
    num_poses: int = 8  # future poses predicted (NAVSIM: 4 s at 0.5 s)
    interval_length: float = 0.5  # seconds between poses
    num_history_frames: int = 4  # frames in AgentInput (1.5 s back to now)

    # ---- modalities ----------------------------------------------------------
    use_camera: bool = True
    use_lidar: bool = True

    # ---- camera features (TransFuser conventions) ----------------------------
    # cameras stitched left-front-right; crops are fractions of the image so the
    # TransFuser pixel crops (28 rows, 416 cols of 1080x1920) hold at any size.
    stitched_cameras: Tuple[str, ...] = ("cam_l0", "cam_f0", "cam_r0")
    camera_crop_rows: float = 28.0 / 1080.0  # cropped from top and bottom
    camera_crop_cols_side: float = 416.0 / 1920.0  # cropped from both sides of l0 / r0
    camera_height: int = 256  # stitched feature image height
    camera_width: int = 1024  # stitched feature image width

    # ---- LiDAR features (TransFuser conventions) -----------------------------
    lidar_min_x: float = -32.0
    lidar_max_x: float = 32.0
    lidar_min_y: float = -32.0
    lidar_max_y: float = 32.0
    lidar_pixels_per_meter: float = 4.0
    lidar_hist_max_per_pixel: int = 5
    lidar_split_height: float = 0.2  # points above it form the histogram
    lidar_max_height: float = 100.0
    # LiDAR sweeps in lidar_feature, one histogram channel each: channel 0 the current sweep, channel i the sweep
    # i frames (0.5 s each) back, moved into the current ego frame by AgentInput's ego poses.  One sweep cannot
    # tell a parked car from a moving one; two let the world model see motion.  Paper / TransFuser: 1
    lidar_history_frames: int = 1

    # ---- ego status feature --------------------------------------------------
    status_dim: int = 8  # driving command (4) + velocity (2) + acceleration (2)

    @property
    def trajectory_horizon(self) -> float:
        return self.num_poses * self.interval_length

    @property
    def lidar_hw(self) -> Tuple[int, int]:
        rows = int(round((self.lidar_max_x - self.lidar_min_x) * self.lidar_pixels_per_meter))
        cols = int(round((self.lidar_max_y - self.lidar_min_y) * self.lidar_pixels_per_meter))
        return rows, cols

    def _check_sensors(self) -> None:
        if self.num_poses <= 0:
            raise ValueError(f"num_poses must be positive, got {self.num_poses}")
        if not (self.use_camera or self.use_lidar):
            raise ValueError("use_camera and use_lidar are both False: the encoder needs at least one modality")
        if not 1 <= self.lidar_history_frames <= self.num_history_frames:
            raise ValueError(
                f"lidar_history_frames must be 1..num_history_frames ({self.num_history_frames}), "
                f"got {self.lidar_history_frames}"
            )


@dataclass
class BEVFields:
    """The BEV semantic maps (grid, classes, what each class draws) and the ego box drawn in them."""

    bev_pixel_height: int = 128  # rows: x forward from 0 to 32 m
    bev_pixel_width: int = 256  # cols: y lateral from -32 to 32 m
    bev_pixel_size: float = 0.25  # metres per pixel
    # half-size of the single (axis-aligned, global) map query per scene; >= 32*sqrt(2) so that a
    # rotated ego still gets every object under its 32 x 64 m BEV window (TransFuser uses 32)
    bev_map_query_radius: float = 50.0
    bev_centerline_thickness: int = 2  # pixels
    bev_class_names: Tuple[str, ...] = BEV_CLASS_NAMES
    static_object_names: Tuple[str, ...] = ("czone_sign", "barrier", "traffic_cone", "generic_object")
    vehicle_names: Tuple[str, ...] = ("vehicle",)
    pedestrian_names: Tuple[str, ...] = ("pedestrian",)
    max_agents: int = 30  # agent boxes kept in the targets (nearest first)
    # the hazard maps of the s_phy target (phy_hazard_weight > 0; data.hazard): the drivable area and every
    # agent at each plan pose, on a coarse grid reaching past the BEV window to where a plan at speed goes
    hazard_min_x: float = -8.0  # m, the grid's rear edge (x forward)
    hazard_max_x: float = 88.0  # m, its front edge: 4 s at 22 m/s
    hazard_half_width: float = 40.0  # m each side (y)
    hazard_pixel_size: float = 0.5  # m per pixel

    @property
    def hazard_grid(self) -> Tuple[int, int, float, float, float]:
        """The hazard maps' grid for ``BEVRasterizer(grid=...)``: rows, cols, pixel size, x of row 0, y of col 0."""
        size = self.hazard_pixel_size
        rows = int(round((self.hazard_max_x - self.hazard_min_x) / size))
        cols = int(round(2 * self.hazard_half_width / size))
        return rows, cols, size, self.hazard_min_x, -self.hazard_half_width

    # ---- ego vehicle (nuPlan Pacifica) ---------------------------------------
    ego_length: float = EGO_LENGTH
    ego_width: float = EGO_WIDTH
    ego_rear_axle_to_center: float = EGO_REAR_AXLE_TO_CENTER

    @property
    def ego_front(self) -> float:
        """Metres from the ego's rear axle (the trajectory's reference point) to its front bumper."""
        return self.ego_rear_axle_to_center + self.ego_length / 2.0

    @property
    def num_bev_classes(self) -> int:
        return len(self.bev_class_names)

    @property
    def bev_class_ids(self) -> Dict[str, int]:
        return {name: i for i, name in enumerate(self.bev_class_names)}

    @property
    def agent_class_names(self) -> Dict[str, Tuple[str, ...]]:
        """The annotation names each agent class of the BEV maps draws (static object, vehicle, pedestrian)."""
        return {
            "static_object": self.static_object_names,
            "vehicle": self.vehicle_names,
            "pedestrian": self.pedestrian_names,
        }


@dataclass
class VocabularyFields:
    """The trajectory vocabulary: N prototypes from `cophy vocab`."""

    num_prototypes: int = 256  # N
    vocab_seed: int = 0
    # k-means runs on this many OpenMP / BLAS threads whatever the process allows (torch.set_num_threads caps
    # OpenMP): with 1 and with 2 threads it gave other prototypes, and every figure trained on them differed
    # (docs/results.md, "A vocabulary that depends on the thread count"); 2 is what the published vocabularies
    # were built with
    vocab_threads: int = 2
    vocab_path: str = ""  # .npy (N, num_poses, 3) from `cophy vocab`; empty: taken from the checkpoint
