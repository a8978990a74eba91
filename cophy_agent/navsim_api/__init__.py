"""The one place where cophy-agent meets NAVSIM and nuplan-devkit.

When NAVSIM and nuplan-devkit are importable, this module re-exports their
classes; otherwise it exports the project's stand-ins (same names, fields and
behaviour as far as cophy-agent uses them).  ``NAVSIM_AVAILABLE`` says which
is active.  Set ``COPHY_FORCE_STANDINS=1`` to use the stand-ins even where
NAVSIM is installed (the synthetic-world tests do this to compare both).

Nothing else in the project imports ``navsim`` or ``nuplan`` directly.
"""

from __future__ import annotations

import inspect
import os
from typing import Any

_FORCE = os.environ.get("COPHY_FORCE_STANDINS", "0") not in ("", "0", "false", "False")

NAVSIM_IMPORT_ERROR: str = ""
try:
    if _FORCE:
        raise ImportError("COPHY_FORCE_STANDINS is set")
    from navsim.agents.abstract_agent import AbstractAgent
    from navsim.common.dataclasses import (
        AgentInput,
        Annotations,
        Camera,
        Cameras,
        EgoStatus,
        Frame,
        Lidar,
        Scene,
        SceneMetadata,
        SensorConfig,
        Trajectory,
    )
    from navsim.planning.training.abstract_feature_target_builder import (
        AbstractFeatureBuilder,
        AbstractTargetBuilder,
    )
    from nuplan.common.actor_state.state_representation import Point2D, StateSE2
    from nuplan.common.maps.maps_datatypes import SemanticMapLayer
    from nuplan.planning.simulation.trajectory.trajectory_sampling import TrajectorySampling

    NAVSIM_AVAILABLE = True
except ImportError as _error:  # NAVSIM or nuplan-devkit missing: use the stand-ins
    NAVSIM_IMPORT_ERROR = str(_error)
    from cophy_agent.navsim_api.standins import (  # noqa: F401
        AbstractAgent,
        AbstractFeatureBuilder,
        AbstractTargetBuilder,
        AgentInput,
        Annotations,
        Camera,
        Cameras,
        EgoStatus,
        Frame,
        Lidar,
        Point2D,
        Scene,
        SceneMetadata,
        SemanticMapLayer,
        SensorConfig,
        StateSE2,
        Trajectory,
        TrajectorySampling,
    )

    NAVSIM_AVAILABLE = False

# v1.1's AbstractAgent.__init__ takes (requires_scene); main's takes (trajectory_sampling, requires_scene).
AGENT_TAKES_TRAJECTORY_SAMPLING: bool = "trajectory_sampling" in inspect.signature(AbstractAgent.__init__).parameters


def init_abstract_agent(agent: Any, trajectory_sampling: Any, requires_scene: bool = False) -> None:
    """Call ``AbstractAgent.__init__`` for NAVSIM v1.1 or main and always set ``_trajectory_sampling``."""
    if AGENT_TAKES_TRAJECTORY_SAMPLING:
        AbstractAgent.__init__(agent, trajectory_sampling=trajectory_sampling, requires_scene=requires_scene)
    else:
        AbstractAgent.__init__(agent, requires_scene=requires_scene)
    agent._trajectory_sampling = trajectory_sampling


def backend() -> str:
    """'navsim' when the real NAVSIM classes are active, else 'standins'."""
    return "navsim" if NAVSIM_AVAILABLE else "standins"


__all__ = [
    "AGENT_TAKES_TRAJECTORY_SAMPLING",
    "NAVSIM_AVAILABLE",
    "NAVSIM_IMPORT_ERROR",
    "AbstractAgent",
    "AbstractFeatureBuilder",
    "AbstractTargetBuilder",
    "AgentInput",
    "Annotations",
    "Camera",
    "Cameras",
    "EgoStatus",
    "Frame",
    "Lidar",
    "Point2D",
    "Scene",
    "SceneMetadata",
    "SemanticMapLayer",
    "SensorConfig",
    "StateSE2",
    "Trajectory",
    "TrajectorySampling",
    "backend",
    "init_abstract_agent",
]
