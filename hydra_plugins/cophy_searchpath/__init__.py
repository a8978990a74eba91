"""Hydra search-path plugin: NAVSIM's scripts find cophy-agent's configs (``agent=cophy``) after ``pip install``."""
