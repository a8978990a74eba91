"""Hydra configs for NAVSIM's scripts (``agent=cophy``, ``train_test_split=synthetic_*``).

Found through ``hydra_plugins.cophy_searchpath`` (``pkg://cophy_agent.navsim_configs``).
"""
