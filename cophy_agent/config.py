"""Configuration dataclasses: the single source of truth for every constant.

``CoPhyConfig`` holds everything the agent, its builders, losses and stages use
(grid, classes, horizons, sensor conventions, vocabulary, ...), composed of one small dataclass per concern that
lives beside the code it configures (``data/config.py``, ``model/config.py``, ``cognition/config.py``,
``training/config.py``, ``rl/config.py``); the presets (``TINY_SIZE``, ``CPU_METHOD``) are here.  The synthetic
world that the demo, tests and benchmarks run on has its own
``SyntheticWorldConfig``.  Both are plain dataclasses, so Hydra can instantiate
them (``_target_: cophy_agent.config.CoPhyConfig``) and every value can be
overridden from a NAVSIM agent yaml.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Dict, Tuple

from cophy_agent.cognition.config import CognitionFields
from cophy_agent.data.config import (  # noqa: F401  (the constants are re-exported: the synthetic world reads them)
    BEV_CLASS_NAMES,
    EGO_HEIGHT,
    EGO_LENGTH,
    EGO_REAR_AXLE_TO_CENTER,
    EGO_WIDTH,
    BEVFields,
    SensorFields,
    VocabularyFields,
)
from cophy_agent.model.config import EncoderFields, ForesightFields, PlannerFields
from cophy_agent.rl.config import GRPOFields, RewardFields
from cophy_agent.training.config import LossFields, OptimFields

# NAVSIM's eight cameras, in its order, and the log sets of its training config (train_logs / val_logs / both).
NAVSIM_CAMERAS: Tuple[str, ...] = ("cam_f0", "cam_l0", "cam_l1", "cam_l2", "cam_r0", "cam_r1", "cam_r2", "cam_b0")
NAVSIM_LOG_SETS: Tuple[str, ...] = ("train", "val", "all")


def is_path_field(name: str) -> bool:
    """CoPhyConfig fields that hold a path (``*_path``, ``*_dir``, ``*_checkpoint``): read from the environment
    in the NAVSIM yaml, free to differ when a run resumes from a moved folder."""
    return name.endswith(("_path", "_dir", "_checkpoint"))


# CoPhyConfig fields that were removed: name -> (the value the code now always behaves as, why). A checkpoint or
# config that sets one to that value still loads; another value fails naming the change (``drop_retired``).
RETIRED_FIELDS: Dict[str, Tuple[object, str]] = {
    "command_conditioning": ("all", "the score-only command variant gave the same figures (docs/results.md)"),
    "command_max_reverse": (None, "commands without reversing plans collided more on the demo's run (docs/results.md)"),
    "score_gradient_to_refiner": (False, "the scores' gradients pushed the candidates to what is easy to score"),
    "traj_loss_candidates": ("nearest", "'all' and 'nearest+selected' lost on safety (docs/results.md)"),
    "wm_loss_steps": ("all", "the rewards read every imagined step, so L_WM supervises every step"),
    "refiner_ego_status": (True, "the refiner without the raw ego status planned the first second worse"),
    "cognition_prior_prob": (0.5, "cognition_input 'mixed' lost to 'distilled' (docs/model.md)"),
    "agent_detection_score": ("class", "'any' (one objectness peak) found more agents, drove worse (docs/results.md)"),
    "agent_forecast_value": ("score", "measured with agent_detection_score 'any', which lost (docs/results.md)"),
    "agent_detector_still_prob": (0.0, "the detector shown still agents drove worse on two seeds (docs/results.md)"),
    "agent_brake_decel": (0.0, "drawing braking agents changed no choice on three seeds (docs/results.md)"),
    "map_obstacle_weight": (1.0, "obstacle-weighted map losses drew obstacles where there are none (docs/results.md)"),
    "rl_soft_hazards": (False, "soft R_NC / R_DAC in the RL group won on one seed of three (docs/results.md)"),
    "agent_lidar_extra_x": (0.0, "the detector's window to 64 m changed no choice on three seeds (docs/results.md)"),
    "agent_detector_lr_scale": (1.0, "the detector's own lr changed no choice, AUROC -0.007 (docs/results.md)"),
    "collision_pooling": ("max", "noisy-OR over the poses: better ranking, worse driving on 1 seed (docs/results.md)"),
    "lidar_high_height": (0.0, "a high-points channel for the detector changed no choice in 9 runs (docs/results.md)"),
    "agent_heat_shape": ("round", "a heat target along the box found no more trucks, AUROC -0.014 (docs/results.md)"),
    "agent_forecast_at_poses": (False, "the forecast at each pose changed no choice on 2 seeds (docs/results.md)"),
}


# The tiny preset's size: a model of about a million parameters.
TINY_SIZE: Dict[str, object] = dict(
    image_backbone="tiny_resnet",
    lidar_backbone="tiny_resnet",
    image_downsample=4,
    image_token_grid=(2, 8),
    d_model=64,
    num_heads=4,
    ffn_dim=128,
    fusion_layers=1,
    refiner_layers=1,
    wm_layers=1,
    decoder_channels=(16, 16, 8, 8, 8),
    score_channels=32,
    cognitive_proj_dim=64,
    num_prototypes=64,
    lr=2e-3,
    max_epochs=8,
    warmup_epochs=0.5,
    batch_size=16,
)

# Our additions to the paper's planner for a CPU budget (the tiny preset's method; "paper" leaves them at the
# class defaults, which are the paper's).  Each is measured in docs/results.md.
CPU_METHOD: Dict[str, object] = dict(
    # the plan's first seconds on a CPU budget (docs/results.md, "The tiny preset's selection"): every
    # candidate starts from the kinematic prior T_kin (gate 0.99 at 0.5 s, 0.83 at 2 s, 0.05 at
    # 4 s), the physical score reads T_hat - T_kin, and its target is sharper than the paper's exp(-d)
    refiner_kinematic_prior=True,
    kinematic_gate_init=(5.0, -3.0),
    score_kinematic_offset=True,
    phy_sigma=0.5,
    # and the target of s_phy and the pre-score counts the hazards each candidate meets in the logged future,
    # on hazard maps reaching 88 m ahead (docs/results.md, "A physical score taught the hazards")
    phy_hazard_weight=3.0,
    # foresight (docs/results.md, "The world model's foresight, measured"): the decoder reads the forward
    # LiDAR histogram beside the 8 m tokens, and selection passes over the first of its top 8 candidates
    # that are imagined to collide or leave the road
    decoder_lidar_skip=True,
    safety_top_k=8,
    # where none of the 8 is imagined safe, the least hazardous replaces the first only if clearly less hazardous
    # (docs/results.md, "Why CoPhy still collides")
    safety_fallback_margin=0.1,
    # and the other agents' boxes from a LiDAR detector, moved by their motion between the last two
    # sweeps into the imagined maps (docs/results.md, "Agent foresight")
    lidar_history_frames=2,
    agent_forecast=True,
    # commands: L_cmd teaches s_co the six intent commands, which the synthetic teacher never says
    # (docs/results.md, "Commands")
    w_cmd=0.5,
    # and a command may not take the plan further out of the imagined window (32 m ahead) than the plain choice
    # goes: beyond it the collision check is blind (docs/results.md, "Commands")
    command_in_view=True,
    # and it must do what the command asks relative to the plain choice (cognition.intent's check): compliance at
    # least the plain plan's on three seeds, where s_co's best matches alone fell below it (docs/results.md)
    command_relative=True,
    # and it may not put the ego, relative to the plain choice, on LiDAR returns that moved forward between the last
    # two sweeps in the first 3 s: traffic that keeps pace beside the ego, which the detector misses (a truck one lane
    # over; docs/results.md, "Commands that keep clear of the traffic alongside")
    command_co_moving=True,
    # a measurement: a probe trained on the imagined states (detached) to each candidate's ground-truth collision,
    # reported by eval.imagination beside the decoded maps' score; the plans are the same without it
    # (docs/results.md, "A collision probe on the imagined states")
    collision_probe=True,
)


# The tiny preset rolls out every one of its 64 candidates: with a shortlist of 16 (wm_candidates 16, wm_explore
# 8) it matched them on three seeds of cophy demo's many small steps, but through NAVSIM's run_training.py (24
# steps of batch 64 on a 240-scene export) its pre-score was not yet trained and CoPhy's EPDMS fell from 0.845 to
# 0.682 (docs/navsim.md).
# The paper preset's cost choice (issue "CoPhy at TransFuser's cost"): the world model rolls out the pre-score's
# best 32 of the 256 candidates (16 random ones beside them in training), not every one.  Not in the paper
# (``wm_candidates: 0`` is): the rollout of all 256 was 72 % of an inference and 4.1-4.4x the TransFuser-style
# planner's time (docs/benchmarks.md); its quality was checked at the tiny size (docs/results.md), where a
# shortlist needs a trained pre-score: the paper's 30 epochs of navtrain are ~47k steps of batch 64, but a few
# dozen steps are not enough (the tiny preset above).
PAPER_COST: Dict[str, object] = dict(wm_candidates=32, wm_explore=16)


def method_values(method: str) -> Dict[str, object]:
    """The fields of a preset's ``method``: "paper" (none: the class defaults) or "cpu" (``CPU_METHOD``)."""
    if method not in ("paper", "cpu"):
        raise ValueError(f"unknown method {method!r}; use 'paper' (the paper's planner) or 'cpu' (our additions)")
    return dict(CPU_METHOD) if method == "cpu" else {}


def drop_retired(values: Dict) -> Dict:
    """``values`` (CoPhyConfig fields) without the retired fields that hold their surviving value; a retired
    field with another value raises, naming the change."""
    out = dict(values)
    for name, (kept, why) in RETIRED_FIELDS.items():
        if name in out:
            value = out.pop(name)
            if value != kept:
                raise ValueError(
                    f"CoPhyConfig field {name!r} was removed ({why}); only {name}={kept!r} remains, got {value!r}: "
                    "retrain with this version or use the commit that had it"
                )
    return out


@dataclass
class CoPhyConfig(
    OptimFields,
    GRPOFields,
    RewardFields,
    LossFields,
    CognitionFields,
    ForesightFields,
    PlannerFields,
    EncoderFields,
    VocabularyFields,
    BEVFields,
    SensorFields,
):
    """Every constant of the CoPhy agent, composed of one dataclass per concern, each beside the code it
    configures with its own checks: ``data.config`` (sensors, BEV maps, vocabulary), ``model.config`` (encoder,
    planner, agent foresight), ``cognition.config``, ``training.config`` (losses, optimiser) and ``rl.config``
    (rewards, GRPO).  Field names stay flat (``cfg.d_model``, ``agent.config.lr=...``, ``--set lr=...``), so
    checkpoints, yaml overrides and the CLI read one namespace.  Units: metres, seconds, radians."""

    @classmethod
    def paper(cls, method: str = "paper", **overrides) -> CoPhyConfig:
        """The paper's settings: ResNet-34 branches, N=256, K=2, lr 5e-5, 30 epochs (CLIP text: set text_encoder),
        with the world model on a shortlist of 32 (``PAPER_COST``; ``wm_candidates=0`` rolls out all 256, as the
        paper does).  ``method``: "paper" (the paper's planner) or "cpu" (with our additions, ``CPU_METHOD``)."""
        return cls(**{**PAPER_COST, **method_values(method), **overrides})

    @classmethod
    def tiny(cls, method: str = "cpu", **overrides) -> CoPhyConfig:
        """A model of about a million parameters that trains on a CPU in minutes (``TINY_SIZE``).  ``method``:
        "cpu" (the default: our additions, ``CPU_METHOD``, what its short training needs to select and foresee
        well) or "paper" (the paper's planner at this size)."""
        return cls(**{**TINY_SIZE, **method_values(method), **overrides})

    @classmethod
    def preset(cls, name: str, **overrides) -> CoPhyConfig:
        if name not in ("paper", "tiny"):
            raise ValueError(f"unknown preset {name!r}; use 'paper' or 'tiny'")
        return getattr(cls, name)(**overrides)

    def __post_init__(self) -> None:
        """Lists from Hydra / JSON become tuples; then every concern checks its fields."""
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if isinstance(value, list):  # Hydra / JSON give lists where the fields hold tuples
                setattr(self, f.name, tuple(value))
        self._check_sensors()
        self._check_encoder()
        self._check_planner()
        self._check_foresight()
        self._check_cognition()
        self._check_losses()
        self._check_rewards()
        self._check_grpo()

    def replace(self, **changes) -> CoPhyConfig:
        return dataclasses.replace(self, **changes)

    def with_shortlist(self, wm_candidates: int) -> CoPhyConfig:
        """This config with the world model's shortlist of ``wm_candidates``; 0 rolls out every candidate (the
        paper) and drops ``wm_explore``, which needs a shortlist."""
        return self.replace(wm_candidates=wm_candidates, wm_explore=self.wm_explore if wm_candidates else 0)


@dataclass
class SyntheticWorldConfig:
    """Constants of the embedded synthetic driving world (scenes, sensors)."""

    # ---- frames ----------------------------------------------------------------
    num_history_frames: int = 4  # NAVSIM default: 1.5 s of history at 2 Hz
    num_future_frames: int = 10  # NAVSIM default: 5 s (the trajectory uses 8)
    frame_interval: float = 0.5  # seconds (2 Hz)
    sim_dt: float = 0.1  # expert / agent integration step

    # ---- road geometry --------------------------------------------------------
    lane_width: float = 3.5
    walkway_width: float = 3.0
    road_length_behind: float = 60.0  # map extent behind the ego start
    road_length_ahead: float = 160.0  # map extent ahead of the ego start
    lane_segment_length: float = 40.0  # lanes are split into map objects of this length
    intersection_half_size: float = 9.0
    annotation_range: float = 80.0  # agents farther than this are not annotated

    # ---- scenario mix -----------------------------------------------------------
    family_weights: Dict[str, float] = field(
        default_factory=lambda: {
            "lane_follow_straight": 1.0,
            "lane_follow_curve": 1.0,
            "car_follow_braking": 1.0,
            "red_light": 1.0,
            "green_light": 1.0,
            "pedestrian_crossing": 1.0,
            "static_obstacle": 1.0,
            "turn": 1.5,
        }
    )

    # ---- ego vehicle ---------------------------------------------------------------
    ego_length: float = EGO_LENGTH
    ego_width: float = EGO_WIDTH
    ego_height: float = EGO_HEIGHT
    ego_rear_axle_to_center: float = EGO_REAR_AXLE_TO_CENTER

    # ---- expert -----------------------------------------------------------------
    max_accel: float = 1.5  # IDM a
    comfort_decel: float = 2.5  # IDM b
    max_decel: float = 7.0
    idm_time_headway: float = 1.2
    idm_min_gap: float = 2.0
    idm_delta: float = 4.0
    max_lateral_accel: float = 2.5  # caps speed in curves and turns

    # ---- cameras -------------------------------------------------------------
    camera_hw: Tuple[int, int] = (1080, 1920)  # OpenScene size; (270, 480) for fast runs
    camera_hfov_deg: float = 63.7  # horizontal field of view (OpenScene ~ f=1545 px at 1920)
    camera_mount_height: float = 1.6  # metres above ground
    camera_mount_x: float = 1.6  # metres ahead of the rear axle

    # ---- LiDAR ------------------------------------------------------------------
    lidar_mount_height: float = 1.9  # sensor origin above ground (points are in the ego frame, z=0 ground)
    lidar_mount_x: float = 1.0
    lidar_num_rings: int = 32
    lidar_min_elevation_deg: float = -25.0
    lidar_max_elevation_deg: float = 10.0
    lidar_azimuth_steps: int = 1024
    lidar_max_range: float = 80.0

    @property
    def num_frames(self) -> int:
        return self.num_history_frames + self.num_future_frames

    @property
    def ego_front(self) -> float:
        """Distance from the rear axle to the front bumper."""
        return self.ego_rear_axle_to_center + self.ego_length / 2.0

    @property
    def camera_focal(self) -> float:
        """Focal length in pixels for ``camera_hfov_deg`` at ``camera_hw``."""
        return 0.5 * self.camera_hw[1] / math.tan(math.radians(self.camera_hfov_deg) / 2.0)

    def __post_init__(self) -> None:
        h, w = self.camera_hw
        if h <= 0 or w <= 0:
            raise ValueError(f"camera_hw must be positive (height, width), got {self.camera_hw}")
        unknown = set(self.family_weights) - set(SCENARIO_FAMILIES)
        if unknown:
            raise ValueError(
                f"family_weights names unknown scenario families {sorted(unknown)}; known: {list(SCENARIO_FAMILIES)}"
            )

    def replace(self, **changes) -> SyntheticWorldConfig:
        return dataclasses.replace(self, **changes)


SCENARIO_FAMILIES: Tuple[str, ...] = (
    "lane_follow_straight",
    "lane_follow_curve",
    "car_follow_braking",
    "red_light",
    "green_light",
    "pedestrian_crossing",
    "static_obstacle",
    "turn",
)


@dataclass
class ProxyScoreConfig:
    """Constants of the local PDMS / EPDMS proxy (``cophy_agent.eval.proxy_score``; docs/proxy_score.md)."""

    map_radius: float = 80.0  # m, half-size of the map patch read around the current ego pose
    # hitting only these gives NC 0.5 instead of 0
    static_object_names: Tuple[str, ...] = ("traffic_cone", "barrier", "czone_sign", "generic_object")
    ep_min_progress: float = 5.0  # m: below this for both the expert and the plan, EP = 1 (nothing to make progress on)
    ep_route_extension: float = 60.0  # m the route is extended straight beyond the expert's last pose
    ttc_horizon: float = 1.0  # s of constant-velocity look-ahead at each pose
    ttc_step: float = 0.1  # s between look-ahead samples
    ttc_min_speed: float = 0.5  # m/s: a slower ego is not judged for TTC
    # comfort bounds (nuPlan's published comfort thresholds)
    comfort_max_lon_acc: float = 2.40  # m/s^2
    comfort_min_lon_acc: float = -4.05  # m/s^2
    comfort_max_abs_lat_acc: float = 4.89  # m/s^2
    comfort_max_abs_yaw_rate: float = 0.95  # rad/s
    comfort_max_abs_yaw_acc: float = 1.93  # rad/s^2
    comfort_max_abs_lon_jerk: float = 4.13  # m/s^3
    comfort_max_abs_jerk: float = 8.37  # m/s^3
    ddc_warn_distance: float = 2.0  # m driven against the lane direction: up to here DDC = 1
    ddc_fail_distance: float = 6.0  # m: up to here DDC = 0.5, beyond DDC = 0
    ddc_heading_tolerance: float = math.pi / 2  # rad: a lane agrees with the ego when their directions differ by less
    tl_heading_tolerance: float = math.pi / 4  # rad: crossing a connector's entry counts only when moving along it
    lk_max_deviation: float = 0.5  # m from the nearest lane centreline
    lk_max_time: float = 2.0  # s of continuous deviation allowed
    ec_window: float = 0.5  # s of the plan (its first pose) compared with the current ego state
    ec_max_acc_delta: float = 1.5  # m/s^2 longitudinal acceleration difference allowed
    ec_max_yaw_rate_delta: float = 0.3  # rad/s yaw-rate difference allowed
