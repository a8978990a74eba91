"""How a synthetic world's scenes are divided: scene counts per split, and the vocabulary size N they allow."""

from __future__ import annotations

from typing import Dict, Optional, Sequence

# a small world's vocabulary: at least this many prototypes, and about this many training scenes per prototype
# (k-means needs several trajectories per cluster)
MIN_PROTOTYPES = 8
SCENES_PER_PROTOTYPE = 4


def split_counts(total: int, fractions: Sequence[float]) -> Dict[str, int]:
    """Scene counts per split from ``total`` scenes and (train, val, test) ``fractions`` (train gets the rounding
    remainder)."""
    if total <= 0:
        raise ValueError(f"--scenes must be positive, got {total}")
    val = int(round(total * fractions[1]))
    test = int(round(total * fractions[2]))
    return {"train": total - val - test, "val": val, "test": test}


def small_world_prototypes(train_scenes: int, most: Optional[int] = None) -> int:
    """The number of prototypes N for a world of ``train_scenes`` training scenes: ``most`` (default: the tiny
    preset's N), fewer for small worlds (one per ``SCENES_PER_PROTOTYPE`` scenes, at least ``MIN_PROTOTYPES``).
    ``cophy demo`` and ``cophy bench ablation`` size their vocabulary with it."""
    if most is None:
        from cophy_agent.config import CoPhyConfig

        most = CoPhyConfig.tiny().num_prototypes
    return min(most, max(MIN_PROTOTYPES, train_scenes // SCENES_PER_PROTOTYPE))
