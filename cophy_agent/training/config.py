"""The IL stage's part of ``CoPhyConfig``: the loss terms and their weights, the optimiser and its schedule.
Composed by ``cophy_agent.config.CoPhyConfig`` (flat field names)."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass
class LossFields:
    """L_IL = the weighted sum of its terms (docs/model.md, "Losses")."""

    # L_traj trains the candidate of the prototype nearest the expert; the world model and both scorers see the
    # candidates detached, so only L_traj (and, in the RL stage, the policy gradient) moves the refiner
    phy_sigma: float = 1.0  # s_phy target = softmax(-d / sigma), d = mean L2 to the expert (m)
    # not in the paper (0: its target): the target's logits also lose phy_hazard_weight for each hazard a
    # candidate meets in the logged future (a collision with any agent box, a pose off the drivable area; 0, 1 or
    # 2), judged on the hazard maps of data.hazard, which reach past the BEV window
    phy_hazard_weight: float = 0.0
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

    def _check_losses(self) -> None:
        if self.phy_hazard_weight < 0:
            raise ValueError(f"phy_hazard_weight must be >= 0 (0: the paper's target), got {self.phy_hazard_weight}")
        if not (self.hazard_pixel_size > 0 and self.hazard_half_width > 0 and self.hazard_max_x > self.hazard_min_x):
            raise ValueError(
                "the hazard grid needs hazard_pixel_size > 0, hazard_half_width > 0 and hazard_max_x > hazard_min_x, "
                f"got {self.hazard_pixel_size}, {self.hazard_half_width}, {self.hazard_min_x}..{self.hazard_max_x}"
            )
        if self.co_num_negatives >= self.num_prototypes:
            raise ValueError(f"co_num_negatives={self.co_num_negatives} must be < num_prototypes={self.num_prototypes}")


@dataclass
class OptimFields:
    """AdamW with warm-up + cosine, per epoch or per step."""

    lr: float = 5e-5
    weight_decay: float = 1e-2
    max_epochs: int = 30
    warmup_epochs: float = 1.0
    batch_size: int = 8
    schedule_total_steps: int = 0  # >0: step-wise warm-up + cosine over this many steps; 0: per epoch
