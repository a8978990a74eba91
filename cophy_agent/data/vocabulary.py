"""Trajectory vocabulary: k-means prototypes T_p (N, 8, 3) of expert trajectories, cached to a file."""

from __future__ import annotations

import io
import json
import os
from typing import Dict, Optional, Tuple

import numpy as np
from sklearn.cluster import KMeans
from threadpoolctl import threadpool_limits

from cophy_agent.data.cache import load_entry
from cophy_agent.data.config import VocabularyFields
from cophy_agent.data.targets import COPHY_TARGET_NAMES
from cophy_agent.io_utils import atomic_write_bytes, atomic_write_text, load_npy, read_json


def build_vocabulary(
    trajectories: np.ndarray, num_prototypes: int, seed: int = 0, threads: int = VocabularyFields.vocab_threads
) -> np.ndarray:
    """Cluster expert trajectories (M, T, 3) into ``num_prototypes`` prototypes (N, T, 3) float32.

    k-means (scikit-learn, on ``threads`` threads) on the flattened poses; prototypes are the cluster centres,
    sorted by final forward distance so the order is stable across runs.
    """
    trajectories = np.asarray(trajectories, dtype=np.float64)
    if trajectories.ndim != 3 or trajectories.shape[-1] != 3:
        raise ValueError(f"trajectories must have shape (M, T, 3), got {trajectories.shape}")
    if not np.all(np.isfinite(trajectories)):
        raise ValueError("trajectories contain NaN or inf")
    m, t, _ = trajectories.shape
    distinct = len(np.unique(np.round(trajectories.reshape(m, -1), 4), axis=0))
    if distinct < num_prototypes:
        raise ValueError(
            f"num_prototypes={num_prototypes} needs at least that many distinct trajectories, got {distinct} "
            f"(of {m}); use more scenes (a larger split) or lower num_prototypes (cophy vocab --num)"
        )
    if threads < 1:
        raise ValueError(f"vocab_threads must be >= 1 (k-means' OpenMP / BLAS threads), got {threads}")
    with threadpool_limits(limits=threads):  # the same prototypes whatever the process's threads
        km = KMeans(n_clusters=num_prototypes, n_init=4, random_state=seed).fit(trajectories.reshape(m, -1))
    centres = km.cluster_centers_.reshape(num_prototypes, t, 3)
    order = np.lexsort((centres[:, -1, 1], centres[:, -1, 0]))
    return centres[order].astype(np.float32)


def save_vocabulary(path: str, vocabulary: np.ndarray, provenance: Dict) -> Tuple[str, str]:
    """Write ``path`` (.npy) and ``path`` with .json (provenance: source, N, seed, count) atomically."""
    if not path.endswith(".npy"):
        raise ValueError(f"vocabulary path must end with .npy, got {path}")
    buf = io.BytesIO()
    np.save(buf, np.asarray(vocabulary, dtype=np.float32))
    atomic_write_bytes(path, buf.getvalue())
    meta_path = path[: -len(".npy")] + ".json"
    meta = dict(provenance, num_prototypes=int(len(vocabulary)), shape=list(np.shape(vocabulary)))
    atomic_write_text(meta_path, json.dumps(meta, indent=2, sort_keys=True))
    return path, meta_path


def vocabulary_fix(path: str) -> str:
    """What rebuilds a vocabulary file: ``cophy vocab`` (``cophy train`` builds DATA/vocab_N<N>.npy when missing)."""
    return (
        f"rebuild it with `cophy vocab --out {path}` and its source (--data / --cache / --navsim-split), or delete "
        "it where `cophy train` wrote it (DATA/vocab_N<N>.npy) and rerun cophy train"
    )


def load_vocabulary(path: str, num_prototypes: Optional[int] = None, num_poses: Optional[int] = None) -> np.ndarray:
    """Load a vocabulary (N, T, 3); checks its shape against the config values given and against the provenance
    file beside it (when there is one).  A missing, truncated or mismatched file raises an error naming it and the
    command that rebuilds it."""
    if not os.path.isfile(path):
        raise FileNotFoundError(f"vocabulary file {path} does not exist; build one with `cophy vocab --out {path}`")
    fix = vocabulary_fix(path)
    vocab = load_npy(path, fix)
    if vocab.ndim != 3 or vocab.shape[-1] != 3:
        raise ValueError(f"vocabulary {path} must have shape (N, T, 3), got {vocab.shape}; {fix}")
    if not np.issubdtype(vocab.dtype, np.floating):
        raise ValueError(f"vocabulary {path} holds {vocab.dtype}, not poses in metres (float); {fix}")
    if not np.all(np.isfinite(vocab)):
        raise ValueError(f"vocabulary {path} contains NaN or inf; {fix}")
    meta_path = path[: -len(".npy")] + ".json" if path.endswith(".npy") else ""
    meta = read_json(meta_path, fix) if meta_path and os.path.isfile(meta_path) else {}
    stored = meta.get("shape") if isinstance(meta, dict) else None
    if stored is not None and list(stored) != list(vocab.shape):
        raise ValueError(
            f"vocabulary {path} has shape {list(vocab.shape)} but its provenance {meta_path} says {stored}: one "
            f"of the pair was replaced; {fix}"
        )
    if num_prototypes is not None and vocab.shape[0] != num_prototypes:
        raise ValueError(
            f"vocabulary {path} has N={vocab.shape[0]} prototypes but num_prototypes={num_prototypes}; build one "
            f"with `cophy vocab --num {num_prototypes}` or set num_prototypes={vocab.shape[0]}"
        )
    if num_poses is not None and vocab.shape[1] != num_poses:
        raise ValueError(f"vocabulary {path} has {vocab.shape[1]} poses per prototype but num_poses={num_poses}; {fix}")
    return vocab.astype(np.float32)


def trajectories_from_cache(cache_dir: str, target_name: Optional[str] = None) -> np.ndarray:
    """Expert trajectories (M, T, 3) from a NAVSIM-layout cache of our (or TransFuser's) target builder;
    ``target_name`` None: ours, under either of its names (``cophy_target``, ``cophy_target_H``)."""
    names = [target_name] if target_name else list(COPHY_TARGET_NAMES)
    out = []
    for log in sorted(os.listdir(cache_dir)):
        folder = os.path.join(cache_dir, log)
        if not os.path.isdir(folder):
            continue
        for token in sorted(os.listdir(folder)):
            paths = [os.path.join(folder, token, n + ".gz") for n in names]
            path = next((p for p in paths if os.path.isfile(p)), None)
            if path is not None:
                entry = load_entry(path, cache_dir)
                if "trajectory" not in entry:
                    raise ValueError(f"{path} has no 'trajectory' (keys {sorted(entry)}): is --target-name right?")
                out.append(np.asarray(entry["trajectory"], dtype=np.float32))
    if not out:
        raise ValueError(f"no {' or '.join(n + '.gz' for n in names)} files under {cache_dir}")
    return np.stack(out)
