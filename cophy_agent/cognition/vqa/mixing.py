"""Deterministic, seeded mixing of the driving VQA sources into one training list.

Per source: read, shuffle with a seed derived from (``seed``, source name), keep at most ``max_samples``, then
take ``weight`` copies (2.0 repeats the source twice, 0.5 keeps a seeded half).  The union is shuffled with
``seed`` and cut to ``total`` if given.  Same config, same files -> same list, on any machine.
"""

from __future__ import annotations

import hashlib
import random
from dataclasses import dataclass, field
from typing import Dict, List, Optional

from cophy_agent.cognition.vqa.readers import READERS
from cophy_agent.cognition.vqa.schema import Conversation

SOURCES = ("drivelm", "nuscenes_qa", "drama", "lingoqa", "drivegpt4")


@dataclass
class SourceSpec:
    """One VQA source: its reader ``name`` (one of SOURCES), annotation file, image root and mixing knobs."""

    name: str
    path: str
    image_root: Optional[str] = None
    weight: float = 1.0
    max_samples: Optional[int] = None

    def __post_init__(self):
        if self.name not in SOURCES:
            raise ValueError(f"SourceSpec.name {self.name!r} is not a known VQA source; choose from {list(SOURCES)}")
        if not (self.weight >= 0):
            raise ValueError(f"SourceSpec.weight of {self.name} must be >= 0, got {self.weight}")
        if self.max_samples is not None and self.max_samples < 0:
            raise ValueError(f"SourceSpec.max_samples of {self.name} must be >= 0, got {self.max_samples}")


@dataclass
class MixConfig:
    """The mix: sources, a seed, and an optional cap on the total number of conversations."""

    sources: List[SourceSpec] = field(default_factory=list)
    seed: int = 0
    total: Optional[int] = None

    def __post_init__(self):
        names = [s.name for s in self.sources]
        if len(set(names)) != len(names):
            raise ValueError(f"MixConfig.sources names each source once; got {names}")
        if self.total is not None and self.total < 0:
            raise ValueError(f"MixConfig.total must be >= 0, got {self.total}")


def _rng(seed: int, name: str) -> random.Random:
    digest = hashlib.sha256(f"{seed}:{name}".encode()).hexdigest()
    return random.Random(int(digest[:16], 16))


def _take(conversations: List[Conversation], spec: SourceSpec, seed: int) -> List[Conversation]:
    rng = _rng(seed, spec.name)
    pool = list(conversations)
    rng.shuffle(pool)
    if spec.max_samples is not None:
        pool = pool[: spec.max_samples]
    whole, fraction = int(spec.weight), spec.weight - int(spec.weight)
    out = pool * whole
    out += rng.sample(pool, int(round(fraction * len(pool))))
    return out


def mix_conversations(per_source: Dict[str, List[Conversation]], config: MixConfig) -> List[Conversation]:
    """The mixed list from conversations already read (keyed by source name, one entry per config source)."""
    missing = [s.name for s in config.sources if s.name not in per_source]
    if missing:
        raise KeyError(f"no conversations given for mix sources {missing}")
    mixed: List[Conversation] = []
    for spec in config.sources:
        mixed += _take(per_source[spec.name], spec, config.seed)
    _rng(config.seed, "__mix__").shuffle(mixed)
    return mixed[: config.total] if config.total is not None else mixed


def read_source(spec: SourceSpec) -> List[Conversation]:
    """The conversations of one source through its reader."""
    reader = READERS[spec.name]
    if spec.name == "nuscenes_qa":
        return reader(spec.path)
    return reader(spec.path, image_root=spec.image_root)


def mix_sources(config: MixConfig) -> List[Conversation]:
    """Read every source of ``config`` and mix them."""
    if not config.sources:
        raise ValueError("MixConfig.sources is empty: give at least one source (e.g. --source drivelm=PATH)")
    return mix_conversations({s.name: read_source(s) for s in config.sources}, config)
