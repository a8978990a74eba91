"""Configuration dataclasses: the single source of truth for every constant.

``CoPhyConfig`` holds everything the agent, its builders, losses and stages use
(grid, classes, horizons, sensor conventions, vocabulary, ...).  The synthetic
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

# The ego vehicle (nuPlan's Chrysler Pacifica), shared by the agent and the synthetic world.
EGO_LENGTH = 5.176
EGO_WIDTH = 2.297
EGO_REAR_AXLE_TO_CENTER = 1.461
EGO_HEIGHT = 1.777

# NAVSIM's eight cameras, in its order, and the log sets of its training config (train_logs / val_logs / both).
NAVSIM_CAMERAS: Tuple[str, ...] = ("cam_f0", "cam_l0", "cam_l1", "cam_l2", "cam_r0", "cam_r1", "cam_r2", "cam_b0")
NAVSIM_LOG_SETS: Tuple[str, ...] = ("train", "val", "all")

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


def is_path_field(name: str) -> bool:
    """CoPhyConfig fields that hold a path (``*_path``, ``*_dir``, ``*_checkpoint``): read from the environment
    in the NAVSIM yaml, free to differ when a run resumes from a moved folder."""
    return name.endswith(("_path", "_dir", "_checkpoint"))


# CoPhyConfig fields that were removed: name -> (the value the code now always behaves as, why). A checkpoint or
# config that sets one to that value still loads; another value fails naming the change (``drop_retired``).
RETIRED_FIELDS: Dict[str, Tuple[object, str]] = {
    "command_conditioning": ("all", "the score-only command variant gave the same figures (docs/results.md)"),
    "score_gradient_to_refiner": (False, "the scores' gradients pushed the candidates to what is easy to score"),
    "traj_loss_candidates": ("nearest", "'all' and 'nearest+selected' lost on safety (docs/results.md)"),
    "wm_loss_steps": ("all", "the rewards read every imagined step, so L_WM supervises every step"),
    "refiner_ego_status": (True, "the refiner without the raw ego status planned the first second worse"),
    "cognition_prior_prob": (0.5, "cognition_input 'mixed' lost to 'distilled' (docs/model.md)"),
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
    # foresight (docs/results.md, "The world model's foresight, measured"): the decoder reads the forward
    # LiDAR histogram beside the 8 m tokens, and selection passes over the first of its top 8 candidates
    # that are imagined to collide or leave the road
    decoder_lidar_skip=True,
    safety_top_k=8,
    # and the other agents' boxes from a LiDAR detector, moved by their motion between the last two
    # sweeps into the imagined maps (docs/results.md, "Agent foresight")
    lidar_history_frames=2,
    agent_forecast=True,
    # commands: L_cmd teaches s_co the six intent commands, which the synthetic teacher never says
    # (docs/results.md, "Commands")
    w_cmd=0.5,
)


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
class CoPhyConfig:
    """Every constant of the CoPhy agent.  Units: metres, seconds, radians."""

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

    # ---- BEV semantic maps ---------------------------------------------------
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

    # ---- ego vehicle (nuPlan Pacifica) ---------------------------------------
    ego_length: float = EGO_LENGTH
    ego_width: float = EGO_WIDTH
    ego_rear_axle_to_center: float = EGO_REAR_AXLE_TO_CENTER

    # ---- world model / planning horizon ---------------------------------------
    wm_steps: int = 2  # K imagined steps over the horizon (paper best: 2)
    wm_horizon: float = 4.0  # seconds covered by the K steps

    # ---- trajectory vocabulary -------------------------------------------------
    num_prototypes: int = 256  # N
    vocab_seed: int = 0
    vocab_path: str = ""  # .npy (N, num_poses, 3) from `cophy vocab`; empty: taken from the checkpoint

    # ---- encoder E_theta (TransFuser-style camera + LiDAR fusion) ---------------
    image_backbone: str = "resnet34"  # a timm model name, or "tiny_resnet"
    lidar_backbone: str = "resnet34"
    backbone_pretrained: bool = False  # timm weights: from backbone_weights_dir, else the timm cache/hub
    backbone_weights_dir: str = ""  # folder with <backbone name>.safetensors / .pth files
    image_downsample: int = 1  # average-pool the stitched camera by this factor before the backbone
    image_token_grid: Tuple[int, int] = (8, 32)  # image tokens after pooling the backbone output
    bev_grid: int = 8  # B0 is a bev_grid x bev_grid token map over the LiDAR range (+-32 m)
    d_model: int = 256
    num_heads: int = 8
    ffn_dim: int = 1024
    dropout: float = 0.0
    fusion_layers: int = 2

    # ---- cognition (C, BE, cognitive score) --------------------------------------
    text_encoder: str = "minilm"  # minilm (offline default, 384-d) | clip (paper: CLIP ViT-L/14 text, 768-d)
    text_encoder_path: str = ""  # local weights; empty: the packaged / cached default
    clip_model: str = "ViT-L-14"
    cognitive_dim: int = 384  # = the text encoder's dimension
    cognitive_proj_dim: int = 256  # MLP_t / MLP_c output size of the cognitive scorer
    command: str = ""  # a user intent ("slow down", ...): at inference C = text_encoder(command)
    command_top_k: int = 8  # with a command: the k candidates of highest s_co are eligible, argmax s_phy wins
    # with a command and the safety check on, an eligible candidate is taken only if it is imagined safe and its
    # imagined collision score is at most the no-command choice's + this margin; else the command is declined
    command_safety_margin: float = 0.0
    # L_cmd (0: off, the paper): s_co under each intent command's text ranks the candidates that comply with it
    # (relative to the expert, the checks of cognition.intent) first; the synthetic teacher never speaks in commands
    w_cmd: float = 0.0
    # intent compliance checks (synthetic world), relative to the logged expert at the last pose
    intent_speed_delta: float = 0.5  # m/s faster ("speed up") or slower ("slow down", "pull over")
    intent_lateral_offset: float = 1.75  # m to the left / right (half a lane) for lane changes and pulling over
    intent_stop_speed: float = 0.5  # m/s: "stop" means the last interval is slower than this
    # C seen by refiner / WM / scorer in training: "prior" (the teacher's C, the paper's teacher forcing; the
    # tests of command steering train with it) or "distilled" (BE(B0), what inference sees; our default, see
    # docs/model.md)
    cognition_input: str = "distilled"

    # ---- planner: refiner pi_theta, world model WM, decoder, scores ---------------
    refiner_layers: int = 2
    # a kinematic prior inside pi_theta: T_kin = the ego status' constant turn rate and acceleration rollout plus
    # an ego-status MLP's residual (zero at the start; trained by L_kin), and
    # every candidate starts from T_p + sigmoid(g) * (T_kin - T_p), g (T, 3) learned from kinematic_gate_init.
    # Not in the paper, so off in the paper preset; on in the tiny preset, whose few hundred CPU steps leave
    # the offsets near zero: it lowers L2 at 1-2 s but raises the off-road rate and lowers the PDMS / EPDMS
    # proxies; the gate hardly learns, so its start below decides (docs/model.md, docs/results.md)
    refiner_kinematic_prior: bool = False
    # initial gate logits g at the first and the last pose, linear in between (the same for x, y, heading):
    # the first second follows the current kinematics, the horizon's end the prototypes (their spread)
    kinematic_gate_init: Tuple[float, float] = (3.0, -3.0)
    kinematic_max_curvature: float = 0.2  # 1/m: the kinematic rollout's curvature bound (a 5 m turning radius)
    wm_layers: int = 2
    decoder_channels: Tuple[int, ...] = (128, 64, 64, 32, 32)  # one x2 upsampling stage each
    # the spatial decoder also reads the scene's forward LiDAR histogram through a stride-4 conv stem (a skip at
    # the 32 x 64 stage): the 8 x 8 token grid (8 m a token) alone cannot draw agents where a footprint meets them.
    # Not in the paper (its decoder reads B_k only): off in the paper preset; measured in docs/results.md
    decoder_lidar_skip: bool = False
    decoder_skip_channels: int = 16
    # agent foresight (model/agent_forecast.py): a CenterNet-style detector on the LiDAR histogram gives the other
    # agents' boxes now, the previous sweep each box's motion, and the imagined maps' obstacle classes are those
    # boxes moved to each t_k (NAVSIM replays the other agents from the log: their future is the same for every
    # candidate).  Not in the paper; needs lidar_history_frames >= 2; measured in docs/results.md
    agent_forecast: bool = False
    agent_detector_channels: int = 32
    agent_detector_stride: int = 4  # LiDAR pixels per detector cell (1 m on the 0.25 m grid)
    agent_score_threshold: float = 0.3  # detections below it draw nothing in the forecast
    agent_match_margin: float = 0.5  # m around a box where its points are looked for
    agent_match_reach: float = 8.0  # m along a box's axis between sweeps (16 m/s)
    agent_match_lateral: float = 0.5  # m across it
    # boxes shorter than 2 m (pedestrians, small objects) search this far along and across
    agent_match_small: float = 1.5
    agent_match_step: float = 0.25  # m between tried shifts along the axis
    agent_match_min_points: float = 0.4  # summed histogram value under a box below which it stands still
    agent_match_gain: float = 0.05  # share of points a shift must explain beyond no shift
    score_channels: int = 128
    # the physical score also reads each candidate's offset from T_kin, T_hat - T_kin (scaled by
    # refiner_offset_norm): with the kinematic prior on, how far a candidate leaves the current kinematics is
    # what separates it from the expert at 1-2 s; needs refiner_kinematic_prior
    score_kinematic_offset: bool = False
    trajectory_norm: Tuple[float, float, float] = (32.0, 16.0, 1.0)  # x, y, heading scales of TE / regressors
    # x, y, heading scales of the refiner's offsets: residuals to a prototype are ~1 m, and with the trajectory's
    # 32 m scale one optimiser step moved every candidate by metres
    refiner_offset_norm: Tuple[float, float, float] = (2.0, 1.0, 0.1)
    selection_threshold: float = 0.5  # psi: candidates with s_co >= psi are eligible
    # safety check at selection (also with a command): walk the first safety_top_k candidates of the selection's
    # order and take the first that is imagined safe: soft collision score on its imagined maps below
    # safety_collision_threshold and soft off-road score on the decoded current map below
    # safety_offroad_threshold; where none is, the least hazardous (the larger of the two scores over its
    # threshold).  0: off (the paper).  The tiny decoder's collision scores lie in 0.1-0.3, so at 0.5 the check
    # acts on off-road only (a cut calibrated on validation cost more than it gave: docs/results.md)
    safety_top_k: int = 0
    safety_collision_threshold: float = 0.5
    safety_offroad_threshold: float = 0.5
    decode_imagined: bool = True  # decode the selected candidate's imagined maps at inference
    # foresight on a shortlist: a light pre-score on e_0, the status token and the pooled B0 (trained by L_pre to
    # the physical score's target) keeps this many candidates, and only they are rolled out by the world model and
    # scored by s_phy (the others get s_phy = 0); the expert-nearest prototype in training and a command's
    # command_top_k matches are always kept besides.  0: every candidate (the paper).  The world model is most of
    # the paper preset's cost (docs/benchmarks.md); its recall is measured in docs/results.md
    wm_candidates: int = 0

    # ---- losses (L_IL = sum of weighted terms) -----------------------------------
    # L_traj trains the candidate of the prototype nearest the expert; the world model and both scorers see the
    # candidates detached, so only L_traj (and, in the RL stage, the policy gradient) moves the refiner
    phy_sigma: float = 1.0  # s_phy target = softmax(-d / sigma), d = mean L2 to the expert (m)
    co_temperature: float = 0.1  # epsilon of the InfoNCE cognitive loss
    co_num_negatives: int = 5  # farthest candidates used as negatives
    focal_gamma: float = 2.0
    w_traj: float = 1.0
    w_kin: float = 1.0  # L_kin = L1(T_kin, T_expert), with refiner_kinematic_prior
    w_distill: float = 1.0
    w_wm: float = 1.0
    w_phy: float = 1.0
    w_co: float = 1.0
    w_map: float = 1.0  # current-map auxiliary loss on the decoded B0
    w_det: float = 1.0  # the agent detector's CenterNet loss (with agent_forecast)
    w_pre: float = 1.0  # L_pre: the pre-score's soft cross-entropy to the s_phy target (with wm_candidates)

    # ---- rewards from BEV maps (RL stage; on ground-truth maps: the raster driving score) ----------
    # DAC reads the current map (the static layout does not move in the current ego frame); NC and TTC read
    # the map nearest in time to each pose among (now, t_1 .. t_K).  See docs/rl.md.
    reward_obstacle_classes: Tuple[str, ...] = ("static_object", "vehicle", "pedestrian")  # NC
    reward_agent_classes: Tuple[str, ...] = ("vehicle", "pedestrian")  # TTC's "other agents"
    # DAC: agents stand on the road now, so their pixels (and the ego box) count as drivable in the current map
    reward_drivable_classes: Tuple[str, ...] = ("road", "centerline", "static_object", "vehicle", "pedestrian", "ego")
    reward_prob_threshold: float = 0.5  # a pixel is obstacle / drivable when its probability >= this
    reward_dac_margin: float = 0.3  # metres the footprint may stick out of the drivable area
    reward_ttc_cell: int = 2  # agent pixels are max-pooled into cells of this many pixels for d_min
    reward_ttc_max_cells: int = 512  # agent boundary cells kept per map (nearest to the ego first)
    ep_horizon: float = 4.0  # R_EP: mu_v = v_ego * ep_horizon
    ep_sigma_frac: float = 0.3  # sigma_v = max(ep_sigma_frac * mu_v, ep_sigma_min)
    ep_sigma_min: float = 2.0
    ttc_d0: float = 5.0  # R_TTC = sigmoid((d_min - ttc_d0) / ttc_scale)
    ttc_scale: float = 2.0
    comf_acc_scale: float = 2.0  # R_comf = exp(-a_mean / comf_acc_scale) * exp(-j_mean / comf_jerk_scale)
    comf_jerk_scale: float = 5.0
    r_w_nc: float = 1.0  # R_phy weights (paper: 1, 1, 0.4, 0.4, 0.2)
    r_w_dac: float = 1.0
    r_w_ep: float = 0.4
    r_w_ttc: float = 0.4
    r_w_comf: float = 0.2
    r_w_co: float = 1.0  # R = R_phy + r_w_co * R_co

    # ---- GRPO stage (stage="rl": only the refiner and its Gaussian policy train) ------------------
    stage: str = "il"  # il: imitation learning | rl: GRPO from an IL checkpoint (rl_init_checkpoint)
    rl_init_checkpoint: str = ""  # the IL checkpoint the RL stage starts from (loaded at construction)
    rl_group_size: int = 8  # G samples per scene
    rl_clip: float = 0.2  # PPO-clip range
    rl_epochs_per_batch: int = 2  # E: each batch's samples enter E consecutive updates
    rl_entropy_coef: float = 1e-3
    rl_il_coef: float = 0.2  # objective = surrogate + entropy bonus - rl_il_coef * L_IL
    rl_adv_eps: float = 1e-4  # phi in A = (R - mean) / (std + phi)
    # policy noise: "acceleration" (offsets = double integral of white noise: smooth samples) | "white"
    rl_noise: str = "acceleration"
    # std of the noise per coordinate x, y (m), heading (rad); with "acceleration" the offset at the last pose
    # has about 14x this std (0.7 m, 0.3 m, 0.04 rad)
    rl_init_std: Tuple[float, float, float] = (0.05, 0.02, 0.003)
    rl_log_std_min: float = -8.0  # log-std bounds (applied with a smooth tanh squash)
    rl_log_std_max: float = 0.5
    rl_learn_std: bool = True  # False: the std stays at rl_init_std
    rl_lr: float = 1e-5  # paper
    rl_max_epochs: int = 10  # paper

    # ---- optimisation ----------------------------------------------------------------
    lr: float = 5e-5
    weight_decay: float = 1e-2
    max_epochs: int = 30
    warmup_epochs: float = 1.0
    batch_size: int = 8
    schedule_total_steps: int = 0  # >0: step-wise warm-up + cosine over this many steps; 0: per epoch

    # ---- derived values ----------------------------------------------------------
    @property
    def num_bev_classes(self) -> int:
        return len(self.bev_class_names)

    @property
    def bev_class_ids(self) -> Dict[str, int]:
        return {name: i for i, name in enumerate(self.bev_class_names)}

    @property
    def trajectory_horizon(self) -> float:
        return self.num_poses * self.interval_length

    @property
    def lidar_hw(self) -> Tuple[int, int]:
        rows = int(round((self.lidar_max_x - self.lidar_min_x) * self.lidar_pixels_per_meter))
        cols = int(round((self.lidar_max_y - self.lidar_min_y) * self.lidar_pixels_per_meter))
        return rows, cols

    @property
    def decoder_stage_rows(self) -> Tuple[int, ...]:
        """BEV rows after each x2 stage of the spatial decoder (it starts from the forward half of the grid)."""
        return tuple((self.bev_grid // 2) * 2 ** (i + 1) for i in range(len(self.decoder_channels)))

    @property
    def wm_step_times(self) -> Tuple[float, ...]:
        """Times (s after now) of the K imagined maps, e.g. (2.0, 4.0) for K=2."""
        return tuple(self.wm_horizon * (k + 1) / self.wm_steps for k in range(self.wm_steps))

    def future_frame_offsets(self) -> Tuple[int, ...]:
        """Frame offsets after the current frame for the K world-model steps.

        Raises when a step time does not fall on the 2 Hz frame grid.
        """
        offsets = []
        for t in self.wm_step_times:
            n = t / self.interval_length
            if abs(n - round(n)) > 1e-6:
                raise ValueError(
                    f"wm_steps={self.wm_steps} over wm_horizon={self.wm_horizon}s gives a step at {t:.3f}s, "
                    f"which is not a multiple of interval_length={self.interval_length}s; "
                    "choose wm_steps that divides wm_horizon/interval_length (1, 2, 4 or 8)."
                )
            offsets.append(int(round(n)))
        return tuple(offsets)

    @classmethod
    def paper(cls, method: str = "paper", **overrides) -> CoPhyConfig:
        """The paper's settings: ResNet-34 branches, N=256, K=2, lr 5e-5, 30 epochs (CLIP text: set text_encoder).
        ``method``: "paper" (the paper's planner) or "cpu" (with our additions, ``CPU_METHOD``)."""
        return cls(**{**method_values(method), **overrides})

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
        """Lists from Hydra / JSON become tuples; then every field is checked, by concern."""
        self._lists_to_tuples()
        self._check_planner_options()
        self._check_rewards_and_rl()
        self._check_network_shapes()
        self._check_foresight()
        self.future_frame_offsets()

    def _lists_to_tuples(self) -> None:
        for name in (
            "image_token_grid",
            "decoder_channels",
            "trajectory_norm",
            "refiner_offset_norm",
            "kinematic_gate_init",
            "stitched_cameras",
            "bev_class_names",
            "static_object_names",
            "vehicle_names",
            "pedestrian_names",
            "reward_obstacle_classes",
            "reward_agent_classes",
            "reward_drivable_classes",
            "rl_init_std",
        ):
            value = getattr(self, name)
            if isinstance(value, list):  # Hydra / JSON give lists
                setattr(self, name, tuple(value))

    def _check_planner_options(self) -> None:
        """The mode switches of the refiner, losses and commands."""
        if len(self.kinematic_gate_init) != 2:
            raise ValueError(
                f"kinematic_gate_init takes two gate logits (first pose, last pose), got {self.kinematic_gate_init!r}"
            )
        if self.score_kinematic_offset and not self.refiner_kinematic_prior:
            raise ValueError(
                "score_kinematic_offset reads T_hat - T_kin, which needs refiner_kinematic_prior: true "
                "(set both, or score_kinematic_offset: false)"
            )
        if not 0 <= self.wm_candidates <= self.num_prototypes:
            raise ValueError(
                f"wm_candidates must be 0 (every candidate) or at most num_prototypes={self.num_prototypes}, got "
                f"{self.wm_candidates}"
            )
        if 0 < self.wm_candidates < self.safety_top_k:
            raise ValueError(
                f"wm_candidates={self.wm_candidates} is under safety_top_k={self.safety_top_k}: the safety check "
                "walks the shortlist's first safety_top_k candidates; raise wm_candidates or lower safety_top_k"
            )
        if self.cognition_input not in ("prior", "distilled"):
            removed = (
                " ('mixed' was removed: it lost to 'distilled', docs/model.md)"
                if self.cognition_input == "mixed"
                else ""
            )
            raise ValueError(f"cognition_input must be prior or distilled, got {self.cognition_input!r}{removed}")
        if self.command_safety_margin < 0 or self.w_cmd < 0:
            raise ValueError(
                f"command_safety_margin ({self.command_safety_margin}) and w_cmd ({self.w_cmd}) must be >= 0"
            )
        if self.stage not in ("il", "rl"):
            raise ValueError(f"stage must be 'il' or 'rl', got {self.stage!r}")

    def _check_rewards_and_rl(self) -> None:
        for name in ("reward_obstacle_classes", "reward_agent_classes", "reward_drivable_classes"):
            unknown = set(getattr(self, name)) - set(self.bev_class_names)
            if unknown:
                raise ValueError(f"{name} names unknown BEV classes {sorted(unknown)}; known: {self.bev_class_names}")
        if not 0.0 < self.reward_prob_threshold <= 1.0:
            raise ValueError(f"reward_prob_threshold must be in (0, 1], got {self.reward_prob_threshold}")
        if self.rl_noise not in ("acceleration", "white"):
            raise ValueError(f"rl_noise must be 'acceleration' or 'white', got {self.rl_noise!r}")
        if self.rl_group_size < 2:
            raise ValueError(
                f"rl_group_size must be >= 2 (advantages are normalised per group), got {self.rl_group_size}"
            )
        if self.rl_epochs_per_batch < 1:
            raise ValueError(f"rl_epochs_per_batch must be >= 1, got {self.rl_epochs_per_batch}")
        if len(self.rl_init_std) != 3 or min(self.rl_init_std) <= 0:
            raise ValueError(f"rl_init_std must be three positive values (x, y, heading), got {self.rl_init_std}")
        if self.rl_log_std_min >= self.rl_log_std_max:
            raise ValueError("rl_log_std_min must be below rl_log_std_max")
        outside = [v for v in self.rl_init_std if not self.rl_log_std_min < math.log(v) < self.rl_log_std_max]
        if outside:
            raise ValueError(
                f"rl_init_std {outside} lies outside exp(rl_log_std_min)..exp(rl_log_std_max) = "
                f"{math.exp(self.rl_log_std_min):.2g}..{math.exp(self.rl_log_std_max):.2g}; widen the bounds"
            )

    def _check_network_shapes(self) -> None:
        if self.d_model % self.num_heads:
            raise ValueError(f"d_model={self.d_model} must be divisible by num_heads={self.num_heads}")
        if self.bev_grid % 2:
            raise ValueError(f"bev_grid must be even (the decoder uses its forward half), got {self.bev_grid}")
        upsampled = (self.bev_grid // 2) * 2 ** len(self.decoder_channels)
        if upsampled != self.bev_pixel_height:
            raise ValueError(
                f"decoder_channels has {len(self.decoder_channels)} x2 stages: {self.bev_grid // 2} rows -> "
                f"{upsampled}, but bev_pixel_height is {self.bev_pixel_height}; use "
                f"log2({self.bev_pixel_height} / {self.bev_grid // 2}) stages"
            )
        if self.co_num_negatives >= self.num_prototypes:
            raise ValueError(f"co_num_negatives={self.co_num_negatives} must be < num_prototypes={self.num_prototypes}")
        if self.num_poses <= 0:
            raise ValueError(f"num_poses must be positive, got {self.num_poses}")
        if self.wm_steps <= 0:
            raise ValueError(f"wm_steps must be positive, got {self.wm_steps}")
        if not (self.use_camera or self.use_lidar):
            raise ValueError("use_camera and use_lidar are both False: the encoder needs at least one modality")

    def _check_foresight(self) -> None:
        """The safety check, the decoder's LiDAR skip and agent_forecast."""
        for name in ("safety_collision_threshold", "safety_offroad_threshold"):
            if not 0.0 < getattr(self, name) <= 1.0:
                raise ValueError(f"{name} must be in (0, 1] (a soft score's threshold), got {getattr(self, name)}")
        if not 1 <= self.lidar_history_frames <= self.num_history_frames:
            raise ValueError(
                f"lidar_history_frames must be 1..num_history_frames ({self.num_history_frames}), "
                f"got {self.lidar_history_frames}"
            )
        if self.decoder_lidar_skip:
            if not self.use_lidar:
                raise ValueError("decoder_lidar_skip reads the LiDAR histogram: it needs use_lidar: true")
            rows, cols = self.lidar_hw
            if (rows // 2, cols) != (self.bev_pixel_height, self.bev_pixel_width) or self.lidar_max_x != (
                self.bev_pixel_height * self.bev_pixel_size
            ):
                raise ValueError(
                    f"decoder_lidar_skip needs the LiDAR histogram's forward half ({rows // 2} x {cols}) to be the BEV "
                    f"map's grid ({self.bev_pixel_height} x {self.bev_pixel_width} at {self.bev_pixel_size} m)"
                )
            if self.bev_pixel_height // 4 not in self.decoder_stage_rows:
                raise ValueError("decoder_lidar_skip needs a decoder stage at a quarter of bev_pixel_height")
        if self.agent_forecast:
            if not self.use_lidar or self.lidar_history_frames < 2:
                raise ValueError(
                    "agent_forecast measures each agent's motion between the last two LiDAR sweeps: it needs "
                    f"use_lidar: true and lidar_history_frames >= 2 (got use_lidar={self.use_lidar}, "
                    f"lidar_history_frames={self.lidar_history_frames})"
                )
            stride = self.agent_detector_stride
            if stride < 2 or stride & (stride - 1) or any(n % stride for n in self.lidar_hw):
                raise ValueError(
                    f"agent_detector_stride must be a power of two >= 2 dividing the LiDAR grid {self.lidar_hw}, "
                    f"got {stride}"
                )
            if self.lidar_min_y != -self.lidar_max_y:
                raise ValueError(
                    "agent_forecast mirrors the LiDAR histogram left-right in training: it needs lidar_min_y = "
                    f"-lidar_max_y (got {self.lidar_min_y}, {self.lidar_max_y})"
                )
            if not 0.0 <= self.agent_score_threshold < 1.0:
                raise ValueError(f"agent_score_threshold must be in [0, 1), got {self.agent_score_threshold}")

    def replace(self, **changes) -> CoPhyConfig:
        return dataclasses.replace(self, **changes)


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
