"""The standalone pipeline on a synthetic dataset: priors -> cache -> vocabulary -> train -> evaluate.

Derived artefacts live beside the dataset: ``<data>/cache`` (NAVSIM layout), ``<data>/priors/<encoder>``
(embedded-teacher priors) and ``<data>/vocab_N<N>.npy``.  Every step is skipped when its output exists.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import time
from typing import Dict, Optional, Sequence, Tuple

import numpy as np
import torch

from cophy_agent.baseline_agents import agent_class
from cophy_agent.cognition.synthetic_priors import build_caption_priors
from cophy_agent.cognition.text_encoder import encoder_for_config
from cophy_agent.config import CoPhyConfig, drop_retired
from cophy_agent.data.cache import cache_scenes
from cophy_agent.data.config import BEVFields, SensorFields
from cophy_agent.data.dataset import cached_dataset
from cophy_agent.data.features import CoPhyFeatureBuilder
from cophy_agent.data.prior_target import CognitivePriorTargetBuilder
from cophy_agent.data.targets import CoPhyTargetBuilder
from cophy_agent.data.vocabulary import build_vocabulary, save_vocabulary
from cophy_agent.eval.metrics import evaluate, predict
from cophy_agent.eval.proxy_score import proxy_scores
from cophy_agent.eval.rewards_eval import gt_reward_metrics
from cophy_agent.io_utils import atomic_write_text, json_fields, load_torch, read_json
from cophy_agent.synthetic.storage import SyntheticDataset
from cophy_agent.training.calibrate import apply_threshold, calibrate_threshold, save_selection
from cophy_agent.training.train import fit


def config_from_dict(values: Dict) -> CoPhyConfig:
    values = drop_retired(values)
    names = {f.name for f in dataclasses.fields(CoPhyConfig)}
    unknown = set(values) - names
    if unknown:
        raise ValueError(f"unknown CoPhyConfig fields {sorted(unknown)}")
    return CoPhyConfig(**values)


def prior_dir(data_dir: str, cfg: CoPhyConfig) -> str:
    return os.path.join(data_dir, "priors", cfg.text_encoder)


# the fields cache_dir_for names one by one (together when any of a group differs), each group's folder suffix;
# any other builder field that differs gets the folder a hash
NAMED_CACHE_FIELDS = (
    (("wm_steps",), lambda c: f"_K{c.wm_steps}"),
    (("lidar_history_frames",), lambda c: f"_L{c.lidar_history_frames}"),
    (("lidar_min_x", "lidar_max_x"), lambda c: f"_X{c.lidar_min_x:g}to{c.lidar_max_x:g}"),
    (("lidar_min_y", "lidar_max_y"), lambda c: f"_Y{c.lidar_min_y:g}to{c.lidar_max_y:g}"),
    (("lidar_pixels_per_meter",), lambda c: f"_P{c.lidar_pixels_per_meter:g}"),
    (
        ("bev_pixel_height", "bev_pixel_width", "bev_pixel_size"),
        lambda c: f"_B{c.bev_pixel_height}x{c.bev_pixel_width}at{c.bev_pixel_size:g}",
    ),
)


def cache_fields() -> Tuple[str, ...]:
    """Every config field the feature and target builders read: the sensor and BEV sections, and ``wm_steps``
    (with ``interval_length`` and the horizon, the times of the targets' future maps)."""
    sections = (SensorFields, BEVFields)
    return ("wm_steps", "wm_horizon") + tuple(f.name for cls in sections for f in dataclasses.fields(cls))


def cache_dir_for(data_dir: str, cfg: CoPhyConfig) -> str:
    """``<data>/cache``, with ``_K<K>`` when the world model has another number of steps than the default (the
    targets hold one future map per step), ``_L<F>`` with another ``lidar_history_frames`` (the LiDAR feature
    holds one histogram per sweep), and ``_X<min>to<max>`` / ``_Y<min>to<max>`` / ``_P<pixels per m>`` /
    ``_B<H>x<W>at<size>`` with another LiDAR window or BEV grid (the features and maps cover another area).  Any
    other field of ``cache_fields`` off its default (a camera size, a crop, the agent classes) adds ``_c`` and
    8 hex digits of a hash of those fields' values, so that no two configs whose cached arrays differ share a
    folder (a cache is resumed scene by scene and would otherwise mix the two)."""
    default = {name: f.default for name, f in CoPhyConfig.__dataclass_fields__.items()}
    differs = lambda *names: any(getattr(cfg, n) != default[n] for n in names)  # noqa: E731
    name = "cache" + "".join(suffix(cfg) for names, suffix in NAMED_CACHE_FIELDS if differs(*names))
    named = {n for names, _ in NAMED_CACHE_FIELDS for n in names}
    others = {n: getattr(cfg, n) for n in cache_fields() if n not in named and differs(n)}
    if others:
        digest = hashlib.sha1(json.dumps(others, sort_keys=True, default=str).encode()).hexdigest()
        name += f"_c{digest[:8]}"
    return os.path.join(data_dir, name)


def prepare(data: SyntheticDataset, cfg: CoPhyConfig, splits: Sequence[str], progress: bool = True) -> Dict:
    """Priors (embedded teacher), feature/target cache and the vocabulary; returns paths and timings."""
    timings = {}
    t0 = time.perf_counter()
    priors = prior_dir(data.root, cfg)
    build_caption_priors(data, data.splits, encoder_for_config(cfg), priors)
    timings["priors_s"] = time.perf_counter() - t0
    cache_dir = cache_dir_for(data.root, cfg)
    feature, target = CoPhyFeatureBuilder(cfg), CoPhyTargetBuilder(cfg)
    prior_builder = CognitivePriorTargetBuilder(priors)
    t0 = time.perf_counter()
    for split in splits:
        cache_scenes(
            data.loader(split, feature.sensor_config()),
            [feature],
            [target, prior_builder],
            cache_dir,
            progress=progress,
        )
    timings["cache_s"] = time.perf_counter() - t0
    vocab_path = os.path.join(data.root, f"vocab_N{cfg.num_prototypes}.npy")
    if not os.path.isfile(vocab_path):
        trajs = data.expert_trajectories("train", cfg.num_poses)
        save_vocabulary(
            vocab_path,
            build_vocabulary(trajs, cfg.num_prototypes, cfg.vocab_seed, cfg.vocab_threads),
            {
                "source": "synthetic",
                "data": data.root,
                "split": "train",
                "seed": cfg.vocab_seed,
                "count": int(len(trajs)),
            },
        )
    return {"cache_dir": cache_dir, "prior_dir": priors, "vocab_path": vocab_path, "timings": timings}


def build_agent(
    kind: str,
    cfg: CoPhyConfig,
    prior_store: str = "",
    checkpoint_path: Optional[str] = None,
    seed: Optional[int] = None,
):
    """The agent of ``kind``; with ``seed``, torch's random stream is seeded first, so that its initial weights are
    a function of the seed (torch seeds a fresh process from the OS, so unseeded builds differ run to run)."""
    cls = agent_class(kind)
    if seed is not None:
        torch.manual_seed(seed)
    if kind == "cophy":
        return cls(cfg, checkpoint_path=checkpoint_path, prior_store=prior_store)
    return cls(cfg, checkpoint_path=checkpoint_path)


def train_planner(
    kind: str,
    data: SyntheticDataset,
    cfg: CoPhyConfig,
    out_dir: str,
    prepared: Dict,
    max_time_s: Optional[float] = None,
    resume: bool = True,
    seed: int = 0,
    progress: bool = True,
    in_memory: bool = True,
    calibrate: bool = True,
) -> Dict:
    """Train one planner on the train split (validated on val); writes ``out_dir/config.json``.  For CoPhy,
    psi is then calibrated on val (``calibrate``) and stored in ``out_dir/selection.json``.  ``seed`` gives the
    initial weights and the training's random stream (the batch order, the random candidates), so that a rerun
    of one config reproduces its run."""
    os.makedirs(out_dir, exist_ok=True)
    cfg = cfg.replace(vocab_path=prepared["vocab_path"])
    if cfg.stage == "rl":  # rollouts select like the IL agent: its calibrated psi
        psi_file = run_selection_file(cfg.rl_init_checkpoint)
        if os.path.isfile(psi_file):
            cfg = cfg.replace(selection_threshold=read_selection(psi_file))
    atomic_write_text(
        os.path.join(out_dir, "config.json"), json.dumps({"agent": kind, "config": dataclasses.asdict(cfg)}, indent=2)
    )
    agent = build_agent(kind, cfg, prior_store=prepared["prior_dir"], seed=seed)
    if kind == "constant_velocity":
        return {"agent": agent, "trained": False}
    train_set = cached_dataset(agent, prepared["cache_dir"], data.tokens("train"), in_memory)
    val_set = (
        cached_dataset(agent, prepared["cache_dir"], data.tokens("val"), in_memory) if data.tokens("val") else None
    )
    t0 = time.perf_counter()
    info = fit(
        agent,
        train_set,
        val_set,
        out_dir,
        cfg.rl_max_epochs if cfg.stage == "rl" else cfg.max_epochs,
        cfg.batch_size,
        max_time_s=max_time_s,
        resume=resume,
        seed=seed,
        progress=progress,
    )
    info["train_seconds"] = record_train_seconds(out_dir, time.perf_counter() - t0)
    info["parameters"] = int(sum(p.numel() for p in agent.parameters()))
    if kind == "cophy" and val_set is not None and calibrate:
        selection = calibrate_threshold(agent, val_set)
        apply_threshold(agent, selection["selection_threshold"])
        save_selection(out_dir, selection)
        info["selection"] = selection
    info["agent"] = agent
    info["trained"] = True
    return info


def record_train_seconds(out_dir: str, seconds: float) -> float:
    """Add this call's training time to ``out_dir/train_seconds.json`` and return the run's total: a resumed
    run reports all its training, not the few seconds a finished run takes to reload."""
    path = os.path.join(out_dir, "train_seconds.json")
    total = seconds
    if os.path.isfile(path):
        fix = "delete it (the run's reported training time then counts from this call) and rerun"
        total += json_fields(read_json(path, fix), path, ("seconds",), fix)["seconds"]
    atomic_write_text(path, json.dumps({"seconds": round(total, 3)}))
    return total


def run_selection_file(checkpoint_path: str) -> str:
    """``<run>/selection.json`` (psi calibrated on validation) for ``<run>/checkpoints/<name>.ckpt``."""
    return os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(checkpoint_path))), "selection.json")


def read_selection(path: str) -> float:
    """psi from a run's ``selection.json``; a truncated or foreign file raises an error naming it and the fix."""
    fix = f"delete it and rerun `cophy train --out {os.path.dirname(os.path.abspath(path))}` (it calibrates psi again)"
    value = json_fields(read_json(path, fix), path, ("selection_threshold",), fix)["selection_threshold"]
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ValueError(f"{path}: selection_threshold is {value!r}, not a number; {fix}")
    return float(value)


def load_trained_agent(checkpoint_path: str, kind: Optional[str] = None):
    """Rebuild an agent from a checkpoint written by ``cophy train`` (config and kind stored inside)."""
    fix = "use a checkpoint written by `cophy train` (RUN/checkpoints/last.ckpt); a damaged one: train it again"
    ckpt = load_torch(checkpoint_path, fix)
    if not isinstance(ckpt, dict):
        raise ValueError(f"{checkpoint_path} holds a {type(ckpt).__name__}, not a Lightning checkpoint; {fix}")
    values = dict(ckpt.get("cophy_config") or {})
    kind = kind or ckpt.get("cophy_agent")
    if not values or not kind:
        raise ValueError(
            f"{checkpoint_path} has no cophy_config / cophy_agent entry: pass --agent and use a "
            "checkpoint written by `cophy train`"
        )
    values["vocab_path"] = ""  # the prototypes come from the checkpoint
    try:
        cfg = config_from_dict(values)
    except (TypeError, ValueError) as err:  # fields of another version, or values this version refuses
        raise ValueError(
            f"{checkpoint_path} was written by another version of cophy_agent: {err}; retrain it with this "
            "version (`cophy train`)"
        ) from err
    agent = build_agent(kind, cfg, checkpoint_path=checkpoint_path)
    agent.initialize()
    selection = run_selection_file(checkpoint_path)
    if kind == "cophy" and os.path.isfile(selection):  # psi calibrated on validation by train_planner
        apply_threshold(agent, read_selection(selection))
    return agent


def evaluate_agent(
    agent,
    data: SyntheticDataset,
    split: str,
    cache_dir: str,
    progress: bool = False,
    rewards: bool = True,
    proxy: bool = True,
    predictions_out: Optional[Dict] = None,
    proxy_per_family: bool = False,
) -> Dict:
    """Open-loop metrics of ``agent`` on a split (features from the cache, geometry from the scenes), the raster
    driving score (``gt_reward``: the RL rewards on ground-truth maps) and the local PDMS / EPDMS proxy
    (``proxy``, with its ``per_family`` breakdown when ``proxy_per_family``).  ``predictions_out``, when given,
    receives token -> planned trajectory."""
    dataset = cached_dataset(agent, cache_dir, data.tokens(split), in_memory=True)
    predictions = predict(agent, dataset, progress=progress)
    if predictions_out is not None:
        predictions_out.update(predictions)
    loader = data.loader(split)
    families = {r.token: r.family for r in loader.records.values()}
    result = evaluate(predictions, loader, agent.config, families)
    if rewards:
        result["gt_reward"] = gt_reward_metrics(agent, dataset, progress=progress, predictions=predictions)
    if proxy:
        scores = proxy_scores(
            predictions, loader, agent.config, progress=progress, families=families if proxy_per_family else None
        )
        result["proxy"] = scores
    return result


def expert_metrics(data: SyntheticDataset, split: str, cfg: CoPhyConfig) -> Dict:
    """The same metrics for the logged expert (a sanity reference: 0 L2, its own collision / off-road rate and
    proxy score)."""
    loader = data.loader(split)
    predictions = {
        t: np.asarray(loader.get_scene_from_token(t).get_future_trajectory(cfg.num_poses).poses) for t in loader.tokens
    }
    result = evaluate(predictions, loader, cfg, {r.token: r.family for r in loader.records.values()})
    result["proxy"] = {k: v for k, v in proxy_scores(predictions, loader, cfg).items() if k != "per_family"}
    return result
