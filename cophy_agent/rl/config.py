"""The RL stage's part of ``CoPhyConfig``: the rewards on BEV maps and GRPO.  Composed by
``cophy_agent.config.CoPhyConfig`` (flat field names)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Tuple


@dataclass
class RewardFields:
    """The rewards from BEV maps (RL stage; on ground-truth maps: the raster driving score)."""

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

    def _check_rewards(self) -> None:
        for name in ("reward_obstacle_classes", "reward_agent_classes", "reward_drivable_classes"):
            unknown = set(getattr(self, name)) - set(self.bev_class_names)
            if unknown:
                raise ValueError(f"{name} names unknown BEV classes {sorted(unknown)}; known: {self.bev_class_names}")
        if not 0.0 < self.reward_prob_threshold <= 1.0:
            raise ValueError(f"reward_prob_threshold must be in (0, 1], got {self.reward_prob_threshold}")


@dataclass
class GRPOFields:
    """The GRPO stage (stage="rl": only the refiner and its Gaussian policy train)."""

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
    # the maps the group's rewards are read on: "imagined" (the paper: the frozen world model's rollout of each
    # sample, decoded) | "log" (the training sample's ground-truth maps now and at t_1..t_K, the other agents as
    # the log replays them, which is what NAVSIM's scorers do; the world model then only scores at selection).
    # "log" is the control that tells the world model's part from the RL stage's: it did not raise the
    # ground-truth reward either (docs/results.md, "GRPO from a finished IL run")
    rl_reward_maps: str = "imagined"
    rl_lr: float = 1e-5  # paper
    rl_max_epochs: int = 10  # paper

    def _check_grpo(self) -> None:
        if self.stage not in ("il", "rl"):
            raise ValueError(f"stage must be 'il' or 'rl', got {self.stage!r}")
        if self.rl_reward_maps not in ("imagined", "log"):
            raise ValueError(
                f"rl_reward_maps must be 'imagined' (the world model's maps, the paper) or 'log' (the sample's "
                f"ground-truth maps), got {self.rl_reward_maps!r}"
            )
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
