"""Scene counts per split and the small-world vocabulary size (cophy_agent/synthetic/splits.py)."""

from __future__ import annotations

import pytest

from cophy_agent.config import CoPhyConfig
from cophy_agent.synthetic.splits import small_world_prototypes, split_counts


def test_split_counts_give_train_the_remainder():
    assert split_counts(1000, (0.8, 0.1, 0.1)) == {"train": 800, "val": 100, "test": 100}
    assert split_counts(30, (0.8, 0.1, 0.1)) == {"train": 24, "val": 3, "test": 3}
    assert split_counts(7, (0.8, 0.1, 0.1)) == {"train": 5, "val": 1, "test": 1}
    with pytest.raises(ValueError, match="--scenes must be positive"):
        split_counts(0, (0.8, 0.1, 0.1))


def test_small_worlds_get_fewer_prototypes():
    tiny_n = CoPhyConfig.tiny().num_prototypes
    assert small_world_prototypes(800) == tiny_n  # the demo's 1000 scenes: the tiny preset's N
    assert small_world_prototypes(160) == min(tiny_n, 40)  # the ablation's 200 scenes: one per 4 scenes
    assert small_world_prototypes(24) == 8  # never below 8
    assert small_world_prototypes(800, most=16) == 16
