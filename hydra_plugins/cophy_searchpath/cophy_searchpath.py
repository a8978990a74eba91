"""Adds ``pkg://cophy_agent.navsim_configs`` to Hydra's config search path.

Hydra imports every module under the ``hydra_plugins`` namespace package and registers the
``SearchPathPlugin`` subclasses it finds.  Appending our config package means NAVSIM's own scripts
(``run_training.py``, ``run_pdm_score.py``, ...) resolve ``agent=cophy`` and
``train_test_split=synthetic_*`` from this package, with no edit to NAVSIM and no extra flag.
It is appended, so NAVSIM's own configs (its ``hydra.searchpath`` entries) keep priority.  Importing it also
registers CoPhyConfig's presets as structured configs (``cophy_agent.navsim_configs.schema``), which the agent
yamls' defaults lists name.

An export of the synthetic world (``cophy synth --navsim-out DIR``) writes the tokens of its two-stage split to
``DIR/cophy_navsim_configs/train_test_split/synthetic_two_stage_tokens/export.yaml``; when ``OPENSCENE_DATA_ROOT``
points at such an export, that folder is appended too, so the packaged ``train_test_split=synthetic_two_stage``
finds the export's tokens.
"""

from __future__ import annotations

import os

from hydra.core.config_search_path import ConfigSearchPath
from hydra.plugins.search_path_plugin import SearchPathPlugin

from cophy_agent.navsim_configs import EXPORT_CONFIG_FOLDER  # a light import: no torch, no NAVSIM
from cophy_agent.navsim_configs.schema import register

register()

COPHY_CONFIG_PACKAGE = "pkg://cophy_agent.navsim_configs"


def export_config_dir():
    """``$OPENSCENE_DATA_ROOT/cophy_navsim_configs`` when it exists (an export of the synthetic world), else None."""
    root = os.environ.get("OPENSCENE_DATA_ROOT")
    if not root:
        return None
    folder = os.path.join(os.path.abspath(root), EXPORT_CONFIG_FOLDER)
    return folder if os.path.isdir(folder) else None


class CoPhySearchPathPlugin(SearchPathPlugin):
    """Appends cophy-agent's NAVSIM config directory to every Hydra app's search path."""

    def manipulate_search_path(self, search_path: ConfigSearchPath) -> None:
        search_path.append(provider="cophy-agent", path=COPHY_CONFIG_PACKAGE)
        folder = export_config_dir()
        if folder is not None:
            search_path.append(provider="cophy-agent-export", path=f"file://{folder}")
