"""Scenes of a synthetic dataset picked and prepared for pictures (``cophy viz``, ``cophy demo``'s figures)."""

from __future__ import annotations

from typing import Dict, List, Sequence


def one_per_family(records: Sequence) -> List:
    """The first record of each scenario family, in order."""
    seen, picked = set(), []
    for r in records:
        if r.family not in seen:
            seen.add(r.family)
            picked.append(r)
    return picked


def scene_items(data, records: Sequence, cfg) -> List[Dict]:
    """Features, targets, title and description of the given scene records of ``data`` (a ``SyntheticDataset``),
    for pictures: one dict per record with ``features`` and ``targets`` (the CoPhy builders' tensors of one
    sample, no batch dimension), ``title``, ``description`` and ``record``."""
    from cophy_agent.data.features import CoPhyFeatureBuilder
    from cophy_agent.data.targets import CoPhyTargetBuilder
    from cophy_agent.synthetic.storage import DiskSensorSource
    from cophy_agent.synthetic.world import record_to_scene

    feature, target = CoPhyFeatureBuilder(cfg), CoPhyTargetBuilder(cfg)
    items = []
    for record in records:
        scene = record_to_scene(record, data.world_config, feature.sensor_config(), DiskSensorSource(data.root))
        items.append(
            {
                "features": feature.compute_features(scene.get_agent_input()),
                "targets": target.compute_targets(scene),
                "title": f"{record.family} ({record.token})",
                "description": record.description,
                "record": record,
            }
        )
    return items
