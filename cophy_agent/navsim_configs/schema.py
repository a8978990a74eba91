"""CoPhyConfig's presets as Hydra structured configs, so that the agent yamls hold a preset's name and the fields a
user sets, and Hydra checks every override's name and type against the dataclass when it composes
(``agent.config.d_modle=64`` fails naming the key; no list of 150 fields to keep in sync).

``register()`` stores each preset in Hydra's ConfigStore as group ``cophy_config`` (options ``paper``, ``tiny``);
``agent/cophy.yaml`` takes ``/cophy_config@config: paper`` in its defaults list.  The Hydra plugin
(``hydra_plugins.cophy_searchpath``) calls it when Hydra starts, before any config is composed.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

from cophy_agent.config import CoPhyConfig

GROUP = "cophy_config"
PRESETS = ("paper", "tiny")


@dataclass
class CoPhyConfigNode(CoPhyConfig):
    """The schema of ``agent.config``: every CoPhyConfig field, typed, plus what ``hydra.utils.instantiate`` reads."""

    _target_: str = "cophy_agent.config.CoPhyConfig"
    _convert_: str = "all"


def preset_node(name: str):
    """The structured config (an OmegaConf DictConfig typed by ``CoPhyConfigNode``) of preset ``name``."""
    from omegaconf import OmegaConf

    values = dataclasses.asdict(CoPhyConfig.preset(name))
    values = {k: list(v) if isinstance(v, tuple) else v for k, v in values.items()}
    return OmegaConf.merge(OmegaConf.structured(CoPhyConfigNode), values)


def register() -> None:
    """Store every preset in Hydra's ConfigStore (idempotent)."""
    from hydra.core.config_store import ConfigStore

    store = ConfigStore.instance()
    for name in PRESETS:
        store.store(group=GROUP, name=name, node=preset_node(name), provider="cophy-agent")
