"""Adds ``pkg://cophy_agent.navsim_configs`` to Hydra's config search path.

Hydra imports every module under the ``hydra_plugins`` namespace package and registers the
``SearchPathPlugin`` subclasses it finds.  Appending our config package means NAVSIM's own scripts
(``run_training.py``, ``run_pdm_score.py``, ...) resolve ``agent=cophy`` and
``train_test_split=synthetic_*`` from this package, with no edit to NAVSIM and no extra flag.
It is appended, so NAVSIM's own configs (its ``hydra.searchpath`` entries) keep priority.  Importing it also
registers CoPhyConfig's presets as structured configs (``cophy_agent.navsim_configs.schema``), which the agent
yamls' defaults lists name.
"""

from __future__ import annotations

from hydra.core.config_search_path import ConfigSearchPath
from hydra.plugins.search_path_plugin import SearchPathPlugin

from cophy_agent.navsim_configs.schema import register

register()

COPHY_CONFIG_PACKAGE = "pkg://cophy_agent.navsim_configs"


class CoPhySearchPathPlugin(SearchPathPlugin):
    """Appends cophy-agent's NAVSIM config directory to every Hydra app's search path."""

    def manipulate_search_path(self, search_path: ConfigSearchPath) -> None:
        search_path.append(provider="cophy-agent", path=COPHY_CONFIG_PACKAGE)
