"""The baselines as NAVSIM agents, trained and evaluated exactly like CoPhy (same builders and data)."""

from __future__ import annotations

from typing import Dict, List, Optional

import torch.nn.functional as F

from cophy_agent import navsim_api as nav
from cophy_agent.agent import CoPhyAgent, TrainableAgentMixin, load_agent_state
from cophy_agent.config import CoPhyConfig
from cophy_agent.data.features import CoPhyFeatureBuilder
from cophy_agent.data.targets import CoPhyTargetBuilder
from cophy_agent.losses import focal_loss
from cophy_agent.model.baselines import EgoStatusMLP, TransFuserStyle, constant_velocity


class _BaselineAgent(nav.AbstractAgent):
    def __init__(self, config: Optional[CoPhyConfig], checkpoint_path: Optional[str], trajectory_sampling):
        cfg = config or CoPhyConfig()
        sampling = trajectory_sampling or nav.TrajectorySampling(
            num_poses=cfg.num_poses, interval_length=cfg.interval_length
        )
        nav.init_abstract_agent(self, sampling)
        self._config = cfg
        self._checkpoint_path = checkpoint_path
        self.last_loss_terms: Dict[str, float] = {}

    @property
    def config(self) -> CoPhyConfig:
        return self._config

    def initialize(self) -> None:
        if self._checkpoint_path:
            load_agent_state(self, self._checkpoint_path)

    def get_sensor_config(self):
        return CoPhyFeatureBuilder(self._config).sensor_config()

    def get_feature_builders(self) -> List:
        return [CoPhyFeatureBuilder(self._config)]

    def get_target_builders(self) -> List:
        return [CoPhyTargetBuilder(self._config)]


class ConstantVelocityAgent(_BaselineAgent):
    """Keeps the current velocity for 4 s (no training)."""

    def __init__(
        self, config: Optional[CoPhyConfig] = None, checkpoint_path: Optional[str] = None, trajectory_sampling=None
    ):
        super().__init__(config, None, trajectory_sampling)

    def name(self) -> str:
        return "constant_velocity"

    def get_sensor_config(self):
        return nav.SensorConfig.build_no_sensors()

    def forward(self, features):
        return {"trajectory": constant_velocity(features["status_feature"], self._config)}


class EgoStatusMLPAgent(TrainableAgentMixin, _BaselineAgent):
    """An MLP on the ego status alone (the 'blind' baseline)."""

    def __init__(
        self, config: Optional[CoPhyConfig] = None, checkpoint_path: Optional[str] = None, trajectory_sampling=None
    ):
        super().__init__(config, checkpoint_path, trajectory_sampling)
        self.model = EgoStatusMLP(self._config)

    def name(self) -> str:
        return "ego_status_mlp"

    def get_sensor_config(self):
        return nav.SensorConfig.build_no_sensors()

    def forward(self, features):
        return self.model(features)

    def compute_loss(self, features, targets, predictions):
        loss = F.l1_loss(predictions["trajectory"], targets["trajectory"].to(predictions["trajectory"]))
        self.last_loss_terms = {"loss_traj": float(loss.detach())}
        return loss


class TransFuserStyleAgent(TrainableAgentMixin, _BaselineAgent):
    """CoPhy's encoder with direct trajectory regression and the current-map head (no WM, no scores)."""

    def __init__(
        self, config: Optional[CoPhyConfig] = None, checkpoint_path: Optional[str] = None, trajectory_sampling=None
    ):
        super().__init__(config, checkpoint_path, trajectory_sampling)
        self.model = TransFuserStyle(self._config)

    def name(self) -> str:
        return "transfuser_style"

    def forward(self, features):
        return self.model(features)

    def compute_loss(self, features, targets, predictions):
        cfg = self._config
        traj = F.l1_loss(predictions["trajectory"], targets["trajectory"].to(predictions["trajectory"]))
        bev = focal_loss(predictions["bev_semantic_map"], targets["bev_semantic_map"].to(traj.device), cfg.focal_gamma)
        self.last_loss_terms = {"loss_traj": float(traj.detach()), "loss_map": float(bev.detach())}
        return cfg.w_traj * traj + cfg.w_map * bev


AGENTS = {
    "cophy": CoPhyAgent,
    "constant_velocity": ConstantVelocityAgent,
    "ego_status_mlp": EgoStatusMLPAgent,
    "transfuser_style": TransFuserStyleAgent,
}
TRAINABLE_AGENTS = tuple(kind for kind in AGENTS if kind != "constant_velocity")  # the kinds train_planner trains


def agent_class(kind: str):
    """The agent class for a kind name (``cophy``, ``constant_velocity``, ``ego_status_mlp``, ``transfuser_style``)."""
    if kind not in AGENTS:
        raise ValueError(f"unknown agent {kind!r}; use one of {sorted(AGENTS)}")
    return AGENTS[kind]
