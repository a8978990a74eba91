"""``CognitivePriorTargetBuilder``: the per-token cognitive prior C from a prior store (a training target)."""

from __future__ import annotations

from typing import Dict, Optional

import torch

from cophy_agent import navsim_api as nav
from cophy_agent.cognition.prior_store import PriorStore


class CognitivePriorTargetBuilder(nav.AbstractTargetBuilder):
    """``cognitive_prior`` (cognitive_dim,) float32 for the scene's current frame token."""

    def __init__(self, prior_store: str, expected_encoder: Optional[str] = None):
        self._folder = prior_store
        self._expected = expected_encoder
        self._store: Optional[PriorStore] = None  # opened lazily (workers, pickling)

    def get_unique_name(self) -> str:
        return "cophy_prior"

    def compute_targets(self, scene) -> Dict[str, torch.Tensor]:
        if self._store is None:
            self._store = PriorStore(self._folder, self._expected)
        token = scene.scene_metadata.initial_token
        return {"cognitive_prior": torch.from_numpy(self._store.embedding(token))}

    def __getstate__(self):
        state = dict(self.__dict__)
        state["_store"] = None
        return state
