"""The model's part of ``CoPhyConfig``: the encoder, the planner (refiner, world model, decoder, scores,
selection) and the agent foresight.  Composed by ``cophy_agent.config.CoPhyConfig`` (flat field names)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Tuple


@dataclass
class EncoderFields:
    """E_theta: the TransFuser-style camera + LiDAR fusion into the token grid B0."""

    image_backbone: str = "resnet34"  # a timm model name, or "tiny_resnet"
    lidar_backbone: str = "resnet34"
    backbone_pretrained: bool = False  # timm weights: from backbone_weights_dir, else the timm cache/hub
    backbone_weights_dir: str = ""  # folder with <backbone name>.safetensors / .pth files
    image_downsample: int = 1  # average-pool the stitched camera by this factor before the backbone
    image_token_grid: Tuple[int, int] = (8, 32)  # image tokens after pooling the backbone output
    bev_grid: int = 8  # B0 is a bev_grid x bev_grid token map over the LiDAR window (lidar_min_x ... lidar_max_y)
    d_model: int = 256
    num_heads: int = 8
    ffn_dim: int = 1024
    dropout: float = 0.0
    fusion_layers: int = 2

    def _check_encoder(self) -> None:
        if self.d_model % self.num_heads:
            raise ValueError(f"d_model={self.d_model} must be divisible by num_heads={self.num_heads}")
        if self.bev_grid % 2:
            raise ValueError(f"bev_grid must be even (the decoder uses its forward half), got {self.bev_grid}")


@dataclass
class PlannerFields:
    """The refiner pi_theta, the world model over K steps, the spatial decoder, the physical score, selection
    with its safety check, and the world model's shortlist."""

    wm_steps: int = 2  # K imagined steps over the horizon (paper best: 2)
    wm_horizon: float = 4.0  # seconds covered by the K steps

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
    # where none of the safety_top_k is imagined safe, the least hazardous one replaces the order's first only if
    # its hazard is lower by more than this (hazard units: 1 is the threshold); 0 takes the least hazardous however
    # small the difference (a constant score under every candidate then picks by float rounding)
    safety_fallback_margin: float = 0.0
    decode_imagined: bool = True  # decode the selected candidate's imagined maps at inference
    # a measurement, not in the paper (off in its preset): a collision probe reads each rolled-out candidate's
    # imagined states (the physical score's features, detached) and is trained by L_coll to its collision on the
    # ground-truth maps; nothing of the planner reads it or receives its gradient, so the plans are the same as
    # without it.  eval.imagination reports its AUROC beside the decoded maps' collision score: what the states
    # know against what the decoder draws (docs/results.md, "A collision probe on the imagined states")
    collision_probe: bool = False
    # L_coll's labels for this many random rolled-out candidates a sample (each label reads the footprint on the
    # ground-truth maps; with all 25 of the demo's training rollout one run on world 0 trained in 226 s, with 8 in
    # 182 s: one run each, not side by side)
    collision_probe_candidates: int = 8
    # foresight on a shortlist: a light pre-score on e_0, the status token and B0 (trained by L_pre to the physical
    # score's target) keeps the best wm_candidates candidates, and only they are rolled out by the world model and
    # scored by s_phy (the others get s_phy = 0); the expert-nearest prototype in training and a command's
    # command_top_k matches are always kept besides.  At most: wm_candidates >= num_prototypes (a small world's
    # vocabulary) rolls out every candidate, without a pre-score (``shortlist_size``).  0: every candidate (the
    # paper; the tiny preset's).  The world model is most of the paper preset's cost (docs/benchmarks.md), whose
    # preset rolls out 32 of 256; the recall and the quality of 16 of 64 are measured in docs/results.md, and 16 of
    # 64 lost through NAVSIM's few training steps (docs/navsim.md)
    wm_candidates: int = 0
    # training only, with a shortlist: this many random candidates join it (beside the expert-nearest prototype), so
    # that the world model and s_phy also learn the candidates the pre-score ranks low, which a command can still
    # pick (its matches are rolled out at inference).  0: the shortlist alone; without a shortlist it has no effect
    wm_explore: int = 0

    @property
    def shortlist_size(self) -> int:
        """R, the candidates the world model rolls out on the pre-score's shortlist; 0 when it rolls out every
        candidate (``wm_candidates`` 0, or at least ``num_prototypes``)."""
        return self.wm_candidates if 0 < self.wm_candidates < self.num_prototypes else 0

    @property
    def bev_forward_token_rows(self) -> int:
        """Rows of the token grid ahead of the ego (x >= 0), the rows the spatial decoder reads: half the grid for
        TransFuser's LiDAR window (x from -32 to 32 m), more when the window reaches further ahead (``lidar_min_x``
        -8, ``lidar_max_x`` 56: 7 of 8).  ``_check_view`` says when x = 0 is not on a token boundary."""
        return int(round(self.bev_grid * self.lidar_max_x / (self.lidar_max_x - self.lidar_min_x)))

    @property
    def decoder_stage_rows(self) -> Tuple[int, ...]:
        """BEV rows after each x2 stage of the spatial decoder (it starts from the grid's forward rows)."""
        return tuple(self.bev_forward_token_rows * 2 ** (i + 1) for i in range(len(self.decoder_channels)))

    def _check_view(self) -> None:
        """The LiDAR window, the token grid and the BEV maps must agree: the maps cover x from 0 to lidar_max_x at
        bev_pixel_size, the token grid's forward rows cover the same, and the map query reaches the window's far
        corners."""
        if not self.lidar_min_x < 0.0 < self.lidar_max_x:
            raise ValueError(
                f"the LiDAR window must hold the ego: lidar_min_x < 0 < lidar_max_x, got {self.lidar_min_x}, "
                f"{self.lidar_max_x}"
            )
        cell = (self.lidar_max_x - self.lidar_min_x) / self.bev_grid  # metres a token row
        if abs(self.lidar_max_x / cell - round(self.lidar_max_x / cell)) > 1e-6:
            raise ValueError(
                f"x = 0 must fall on a token boundary: lidar_max_x={self.lidar_max_x} is not a multiple of the "
                f"{cell:g} m token rows of bev_grid={self.bev_grid} over [{self.lidar_min_x}, {self.lidar_max_x}]"
            )
        if abs(self.bev_pixel_height * self.bev_pixel_size - self.lidar_max_x) > 1e-6:
            raise ValueError(
                f"the BEV maps end {self.bev_pixel_height * self.bev_pixel_size:g} m ahead (bev_pixel_height="
                f"{self.bev_pixel_height} x bev_pixel_size={self.bev_pixel_size}) but the LiDAR window at "
                f"lidar_max_x={self.lidar_max_x}: set bev_pixel_height={self.lidar_max_x / self.bev_pixel_size:g}"
            )
        half_width = self.bev_pixel_width * self.bev_pixel_size / 2
        reach = math.hypot(self.lidar_max_x, half_width)
        if self.bev_map_query_radius < reach:
            raise ValueError(
                f"bev_map_query_radius={self.bev_map_query_radius} m does not reach the BEV window's far corners "
                f"({reach:.1f} m away): a rotated ego would miss map objects there; set it to at least "
                f"{math.ceil(reach)}"
            )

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

    def _check_planner(self) -> None:
        if self.wm_steps <= 0:
            raise ValueError(f"wm_steps must be positive, got {self.wm_steps}")
        self.future_frame_offsets()
        if len(self.kinematic_gate_init) != 2:
            raise ValueError(
                f"kinematic_gate_init takes two gate logits (first pose, last pose), got {self.kinematic_gate_init!r}"
            )
        if self.score_kinematic_offset and not self.refiner_kinematic_prior:
            raise ValueError(
                "score_kinematic_offset reads T_hat - T_kin, which needs refiner_kinematic_prior: true "
                "(set both, or score_kinematic_offset: false)"
            )
        if self.collision_probe_candidates < 1:
            raise ValueError(
                f"collision_probe_candidates must be >= 1 (L_coll's candidates a sample), got "
                f"{self.collision_probe_candidates}"
            )
        self._check_view()
        first = self.bev_forward_token_rows
        upsampled = first * 2 ** len(self.decoder_channels)
        if upsampled != self.bev_pixel_height:
            raise ValueError(
                f"decoder_channels has {len(self.decoder_channels)} x2 stages: {first} forward token rows -> "
                f"{upsampled}, but bev_pixel_height is {self.bev_pixel_height}; use "
                f"log2({self.bev_pixel_height} / {first}) stages"
            )
        if self.safety_fallback_margin < 0:
            raise ValueError(
                f"safety_fallback_margin must be >= 0 (hazard units; 0: the least hazardous), got "
                f"{self.safety_fallback_margin}"
            )
        for name in ("safety_collision_threshold", "safety_offroad_threshold"):
            if not 0.0 < getattr(self, name) <= 1.0:
                raise ValueError(f"{name} must be in (0, 1] (a soft score's threshold), got {getattr(self, name)}")
        if self.wm_candidates < 0:
            raise ValueError(
                f"wm_candidates must be 0 (every candidate) or the shortlist's size R > 0, got {self.wm_candidates}"
            )
        if self.wm_explore and not self.wm_candidates:
            raise ValueError(
                f"wm_explore={self.wm_explore} adds random candidates to the world model's shortlist, but "
                "wm_candidates is 0 (every candidate is rolled out): set wm_candidates or wm_explore=0"
            )
        if self.wm_explore < 0:
            raise ValueError(f"wm_explore must be >= 0, got {self.wm_explore}")
        if 0 < self.shortlist_size < self.safety_top_k:
            raise ValueError(
                f"wm_candidates={self.wm_candidates} is under safety_top_k={self.safety_top_k}: the safety check "
                "walks the shortlist's first safety_top_k candidates; raise wm_candidates or lower safety_top_k"
            )
        if self.decoder_lidar_skip:
            if not self.use_lidar:
                raise ValueError("decoder_lidar_skip reads the LiDAR histogram: it needs use_lidar: true")
            ahead = int(round(self.lidar_max_x * self.lidar_pixels_per_meter))
            _, cols = self.lidar_hw
            if (ahead, cols) != (self.bev_pixel_height, self.bev_pixel_width):
                raise ValueError(
                    f"decoder_lidar_skip needs the LiDAR histogram's rows ahead of the ego ({ahead} x {cols}) to be "
                    f"the BEV map's grid ({self.bev_pixel_height} x {self.bev_pixel_width} at {self.bev_pixel_size} m)"
                )
            if self.bev_pixel_height // 4 not in self.decoder_stage_rows:
                raise ValueError("decoder_lidar_skip needs a decoder stage at a quarter of bev_pixel_height")


@dataclass
class ForesightFields:
    """Agent foresight (model/agent_forecast.py): the other agents detected on the LiDAR and moved."""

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
    # m: eval.imagination reports the detector's recall of the agents at least this long (trucks, buses) apart
    agent_long_length: float = 7.0

    def _check_foresight(self) -> None:
        if not self.agent_forecast:
            return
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
        if not self.agent_long_length > 0.0:
            raise ValueError(
                f"agent_long_length (m, the report's long agents) must be > 0, got {self.agent_long_length}"
            )
