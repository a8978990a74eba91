"""Hydra configs for NAVSIM's scripts (``agent=cophy``, ``train_test_split=synthetic_*``).

Found through ``hydra_plugins.cophy_searchpath`` (``pkg://cophy_agent.navsim_configs``).
"""

# The folder under an export's root (``cophy synth --navsim-out DIR``) with the configs the export writes (the
# two-stage split's tokens); the search-path plugin appends ``$OPENSCENE_DATA_ROOT/<this>`` when it exists.
EXPORT_CONFIG_FOLDER = "cophy_navsim_configs"
