"""Feature/target caching in NAVSIM's layout: ``<cache>/<log_name>/<token>/<builder>.gz``.

Files are gzip pickles (compresslevel 1, like NAVSIM's ``dump_feature_target_to_pickle``)
written atomically, so an interrupted run never leaves a half-written file and a rerun
only computes the tokens still missing.
"""

from __future__ import annotations

import os
from typing import Dict, Iterable, List, Optional, Sequence

from tqdm import tqdm

from cophy_agent.io_utils import dump_gzip_pickle, load_gzip_pickle


def builder_file(cache_root: str, log_name: str, token: str, builder_name: str) -> str:
    return os.path.join(cache_root, log_name, token, builder_name + ".gz")


def is_cached(cache_root: str, log_name: str, token: str, builders: Sequence) -> bool:
    return all(os.path.isfile(builder_file(cache_root, log_name, token, b.get_unique_name())) for b in builders)


def cache_scenes(
    scene_loader,
    feature_builders: Sequence,
    target_builders: Sequence,
    cache_root: str,
    force: bool = False,
    progress: bool = True,
    tokens: Optional[Iterable[str]] = None,
) -> Dict[str, int]:
    """Run every builder once per token of ``scene_loader`` and write the results.

    ``scene_loader`` needs ``tokens``, ``get_scene_from_token`` and ``get_tokens_list_per_log``
    (NAVSIM's ``SceneLoader`` and ``SyntheticSceneLoader`` both have them).
    Returns counts of tokens ``computed`` and ``skipped`` (already cached).
    """
    builders = list(feature_builders) + list(target_builders)
    log_of = {t: log for log, toks in scene_loader.get_tokens_list_per_log().items() for t in toks}
    todo = list(tokens) if tokens is not None else list(scene_loader.tokens)
    computed = skipped = 0
    for token in tqdm(todo, desc="caching features/targets", unit="scene", disable=not progress):
        log_name = log_of[token]
        if not force and is_cached(cache_root, log_name, token, builders):
            skipped += 1
            continue
        scene = scene_loader.get_scene_from_token(token)
        agent_input = scene.get_agent_input()
        for builder in feature_builders:
            dump_gzip_pickle(
                builder_file(cache_root, log_name, token, builder.get_unique_name()),
                builder.compute_features(agent_input),
            )
        for builder in target_builders:
            dump_gzip_pickle(
                builder_file(cache_root, log_name, token, builder.get_unique_name()), builder.compute_targets(scene)
            )
        computed += 1
    return {"computed": computed, "skipped": skipped}


def cached_tokens(cache_root: str, builders: Sequence, log_names: Optional[Sequence[str]] = None) -> List[tuple]:
    """(log_name, token) pairs for which every builder's file exists, sorted."""
    if not os.path.isdir(cache_root):
        raise FileNotFoundError(f"cache folder {cache_root} does not exist; build it with `cophy cache`")
    pairs = []
    logs = sorted(log_names) if log_names is not None else sorted(os.listdir(cache_root))
    for log in logs:
        folder = os.path.join(cache_root, log)
        if not os.path.isdir(folder):
            continue
        for token in sorted(os.listdir(folder)):
            if is_cached(cache_root, log, token, builders):
                pairs.append((log, token))
    return pairs


def cache_fix(cache_root: str) -> str:
    """What rewrites the missing entries of a cache: ``cophy cache`` (or ``cophy train``) is resumable."""
    return (
        f"rerun `cophy cache --data DATA --cache {cache_root}` (`cophy train` fills DATA/cache itself; "
        "NAVSIM's run_dataset_caching.py a NAVSIM cache): it computes the missing entries again"
    )


def load_entry(path: str, cache_root: str) -> Dict:
    """One builder's cached dict; a missing, truncated or foreign file raises an error naming it and the fix."""
    entry = load_gzip_pickle(path, cache_fix(cache_root))
    if not isinstance(entry, dict):
        raise ValueError(
            f"{path} holds a {type(entry).__name__}, not a builder's dict of features / targets (another format?); "
            f"delete it and {cache_fix(cache_root)}"
        )
    return entry


def load_cached(cache_root: str, log_name: str, token: str, builders: Sequence) -> Dict:
    """Merge the cached dicts of ``builders`` for one token."""
    out: Dict = {}
    for b in builders:
        out.update(load_entry(builder_file(cache_root, log_name, token, b.get_unique_name()), cache_root))
    return out
