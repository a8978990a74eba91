"""Torch datasets for standalone training: from a NAVSIM-layout cache, or computed on the fly."""

from __future__ import annotations

import os
from typing import Dict, NamedTuple, Optional, Sequence, Tuple

import torch

from cophy_agent.data.cache import cache_fix, cached_tokens, load_cached


def _shapes(sample: Dict) -> Dict[str, Tuple[int, ...]]:
    return {k: tuple(v.shape) for k, v in sample.items() if isinstance(v, torch.Tensor)}


class CachedFeatureTargetDataset(torch.utils.data.Dataset):
    """(features, targets) pairs read from ``<cache>/<log>/<token>/<builder>.gz`` (like NAVSIM's CacheOnlyDataset)."""

    def __init__(
        self,
        cache_root: str,
        feature_builders: Sequence,
        target_builders: Sequence,
        log_names: Optional[Sequence[str]] = None,
        tokens: Optional[Sequence[str]] = None,
    ):
        self.cache_root = cache_root
        self.feature_builders = list(feature_builders)
        self.target_builders = list(target_builders)
        pairs = cached_tokens(cache_root, self.feature_builders + self.target_builders, log_names)
        if tokens is not None:
            wanted = set(tokens)
            pairs = [p for p in pairs if p[1] in wanted]
            missing = wanted - {t for _, t in pairs}
            if missing:
                raise KeyError(
                    f"{len(missing)} requested tokens are not cached in {cache_root}, e.g. {sorted(missing)[:3]}"
                )
        if not pairs:
            raise ValueError(
                f"no fully cached token in {cache_root} for builders "
                f"{[b.get_unique_name() for b in self.feature_builders + self.target_builders]}"
            )
        self.pairs = pairs
        self._first: Optional[Tuple[str, Dict]] = None  # the first entry read: its folder, key -> shape

    @property
    def tokens(self):
        return [t for _, t in self.pairs]

    def __len__(self) -> int:
        return len(self.pairs)

    def __getitem__(self, idx: int) -> Tuple[Dict, Dict]:
        log, token = self.pairs[idx]
        features = load_cached(self.cache_root, log, token, self.feature_builders)
        targets = load_cached(self.cache_root, log, token, self.target_builders)
        self._check_shapes(os.path.join(self.cache_root, log, token), {**_shapes(features), **_shapes(targets)})
        return features, targets

    def _check_shapes(self, folder: str, shapes: Dict) -> None:
        """Every entry of a cache has the keys and tensor shapes of the first one read: a cache that mixes entries
        of two configs or versions (a resumed ``cophy cache`` after a change) is refused, naming both folders."""
        if self._first is None:
            self._first = (folder, shapes)
            return
        first, expected = self._first
        if shapes != expected:
            key = sorted(k for k in set(shapes) | set(expected) if shapes.get(k) != expected.get(k))[0]
            raise ValueError(
                f"cache entry {folder} has {key}: {shapes.get(key, 'missing')} but {first} has "
                f"{expected.get(key, 'missing')}: {self.cache_root} mixes entries of two configs or versions; "
                f"delete it and {cache_fix(self.cache_root)}"
            )


class SceneFeatureTargetDataset(torch.utils.data.Dataset):
    """(features, targets) computed on the fly from a scene loader (no cache)."""

    def __init__(self, scene_loader, feature_builders: Sequence, target_builders: Sequence):
        self.scene_loader = scene_loader
        self.feature_builders = list(feature_builders)
        self.target_builders = list(target_builders)
        self.tokens = list(scene_loader.tokens)

    def __len__(self) -> int:
        return len(self.tokens)

    def __getitem__(self, idx: int) -> Tuple[Dict, Dict]:
        scene = self.scene_loader.get_scene_from_token(self.tokens[idx])
        agent_input = scene.get_agent_input()
        features, targets = {}, {}
        for b in self.feature_builders:
            features.update(b.compute_features(agent_input))
        for b in self.target_builders:
            targets.update(b.compute_targets(scene))
        return features, targets


class InMemoryDataset(torch.utils.data.Dataset):
    """All samples of a dataset loaded once (small synthetic sets: no gzip decoding per step).  A float tensor
    that holds 8-bit values (the camera feature: pixels / 255) is kept as uint8 and given back as the identical
    float tensor: a quarter of the memory (the camera is ~80 % of a sample)."""

    def __init__(self, dataset: torch.utils.data.Dataset):
        self.samples = [tuple(_pack(part) for part in dataset[i]) for i in range(len(dataset))]
        self.tokens = list(getattr(dataset, "tokens", []))

    def __len__(self) -> int:
        return len(self.samples)

    def __getitem__(self, idx):
        return tuple(_unpack(part) for part in self.samples[idx])

    def nbytes(self) -> int:
        """The bytes the samples' tensors hold."""
        tensors = [v.k if isinstance(v, _Bytes) else v for s in self.samples for p in s for v in p.values()]
        return sum(v.numel() * v.element_size() for v in tensors if torch.is_tensor(v))


class _Bytes(NamedTuple):
    """A float tensor of k / 255 values, stored as its k (uint8)."""

    k: torch.Tensor


_PACK_MIN = 4096  # smaller tensors are not worth the check


def _pack(part: Dict) -> Dict:
    out = {}
    for key, value in part.items():
        if torch.is_tensor(value) and value.dtype == torch.float32 and value.numel() >= _PACK_MIN:
            k = value.mul(255.0).round_()
            if k.min() >= 0 and k.max() <= 255:
                k = k.to(torch.uint8)
                if torch.equal(k.float().div_(255.0), value):  # exactly what the builder computed
                    out[key] = _Bytes(k)
                    continue
        out[key] = value
    return out


def _unpack(part: Dict) -> Dict:
    return {key: value.k.float().div_(255.0) if isinstance(value, _Bytes) else value for key, value in part.items()}


def cached_dataset(agent, cache_dir: str, tokens: Sequence[str], in_memory: bool = False) -> torch.utils.data.Dataset:
    """The (features, targets) of ``tokens`` read from the NAVSIM-layout cache ``cache_dir`` with ``agent``'s
    feature and target builders; loaded once into memory with ``in_memory``."""
    ds = CachedFeatureTargetDataset(cache_dir, agent.get_feature_builders(), agent.get_target_builders(), tokens=tokens)
    return InMemoryDataset(ds) if in_memory else ds
