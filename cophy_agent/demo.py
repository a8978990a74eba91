"""``cophy demo``: the main job on the embedded synthetic world.

Generates the synthetic world, caches features and targets in NAVSIM's layout,
builds the trajectory vocabulary and writes pictures, a ``summary.json`` with
counts and timings and a ``report.md`` that shows them.
"""

from __future__ import annotations

import collections
import json
import os
import time
from typing import Dict, Tuple

from cophy_agent import navsim_api as nav
from cophy_agent.config import CoPhyConfig, SyntheticWorldConfig
from cophy_agent.io_utils import atomic_write_text


def run_demo(
    out: str, scenes: int = 600, seed: int = 0, camera_hw: Tuple[int, int] = (270, 480), quiet: bool = False
) -> Dict:
    from cophy_agent import viz
    from cophy_agent.cli import one_per_family, scene_items, split_counts, trajectories_from_dataset
    from cophy_agent.data.cache import cache_scenes
    from cophy_agent.data.features import CoPhyFeatureBuilder
    from cophy_agent.data.targets import CoPhyTargetBuilder
    from cophy_agent.data.vocabulary import build_vocabulary, save_vocabulary
    from cophy_agent.synthetic.storage import SyntheticDataset, write_dataset

    cfg = CoPhyConfig()
    world = SyntheticWorldConfig(camera_hw=camera_hw)
    fb, tb = CoPhyFeatureBuilder(cfg), CoPhyTargetBuilder(cfg)
    data_dir, cache_dir, fig_dir = (os.path.join(out, d) for d in ("data", "cache", "figures"))
    counts = split_counts(scenes, (0.8, 0.1, 0.1))
    progress = not quiet

    # 1. the world: records only (simulation speed), then the dataset with the agent's sensors
    from cophy_agent.synthetic.world import generate_record

    t0 = time.perf_counter()
    probe = min(100, scenes)
    for i in range(probe):
        generate_record(world, seed + 1_000_003, "train", i)  # a different seed: timing only
    sim_rate = probe / (time.perf_counter() - t0)
    synth = write_dataset(data_dir, world, seed, counts, fb.sensor_config(), progress=progress)
    data = SyntheticDataset(data_dir)

    # 2. features and targets, cached in NAVSIM's layout
    cache_stats = {}
    for split in data.splits:
        t0 = time.perf_counter()
        stats = cache_scenes(data.loader(split, fb.sensor_config()), [fb], [tb], cache_dir, progress=progress)
        stats["seconds"] = time.perf_counter() - t0
        cache_stats[split] = stats

    # 3. the vocabulary from the training split
    trajs = trajectories_from_dataset(data, "train")
    num = min(cfg.num_prototypes, max(8, len(trajs) // 4))
    vocab = build_vocabulary(trajs, num, seed=seed)
    vocab_path = os.path.join(out, "vocabulary.npy")
    save_vocabulary(
        vocab_path,
        vocab,
        {"source": "synthetic", "data": data_dir, "split": "train", "seed": seed, "count": int(len(trajs))},
    )

    # 4. pictures
    test_records = data.records("test")
    items = scene_items(data, "test", one_per_family(test_records), cfg)
    pictures = {
        "families": viz.save(viz.families_figure(items, cfg), os.path.join(fig_dir, "families.png")),
        "vocabulary": viz.save(viz.vocabulary_figure(vocab, cfg), os.path.join(fig_dir, "vocabulary.png")),
    }
    for item in items[:3]:
        name = f"scene_{item['record'].family}.png"
        fig = viz.scene_figure(
            item["targets"],
            item["features"],
            cfg,
            title=item["title"],
            vocabulary=vocab,
            description=item["description"],
        )
        pictures[item["record"].family] = viz.save(fig, os.path.join(fig_dir, name))

    families = collections.Counter(r.family for split in data.splits for r in data.records(split))
    summary = {
        "navsim_backend": nav.backend(),
        "seed": seed,
        "scenes": counts,
        "families": dict(sorted(families.items())),
        "camera_hw": list(camera_hw),
        "simulation_scenes_per_second": round(sim_rate, 1),
        "dataset_scenes_per_second": round(synth["scenes_per_second"], 1),
        "cache": {
            k: {"computed": v["computed"], "skipped": v["skipped"], "seconds": round(v["seconds"], 2)}
            for k, v in cache_stats.items()
        },
        "vocabulary": {"path": vocab_path, "shape": list(vocab.shape), "trajectories": int(len(trajs))},
        "pictures": {k: os.path.relpath(v, out) for k, v in pictures.items()},
    }
    atomic_write_text(os.path.join(out, "summary.json"), json.dumps(summary, indent=2))
    atomic_write_text(os.path.join(out, "report.md"), _report(summary))
    return summary


def _report(s: Dict) -> str:
    lines = [
        "# cophy-agent demo report",
        "",
        f"NAVSIM backend: `{s['navsim_backend']}`; seed {s['seed']}; cameras {s['camera_hw'][0]}x{s['camera_hw'][1]}.",
        "",
        "| split | scenes | cached now | already cached | seconds |",
        "|---|---|---|---|---|",
    ]
    for split, n in s["scenes"].items():
        c = s["cache"].get(split, {"computed": 0, "skipped": 0, "seconds": 0.0})
        lines.append(f"| {split} | {n} | {c['computed']} | {c['skipped']} | {c['seconds']} |")
    lines += [
        "",
        f"Simulation: {s['simulation_scenes_per_second']} scenes/s (records only); dataset with sensors: "
        f"{s['dataset_scenes_per_second']} scenes/s.",
        "",
        "Scenario families: " + ", ".join(f"{k} {v}" for k, v in s["families"].items()) + ".",
        "",
        f"Vocabulary: {s['vocabulary']['shape']} from {s['vocabulary']['trajectories']} expert trajectories.",
        "",
        "![families](" + s["pictures"]["families"] + ")",
        "",
        "![vocabulary](" + s["pictures"]["vocabulary"] + ")",
    ]
    for k, v in s["pictures"].items():
        if k not in ("families", "vocabulary"):
            lines += ["", f"![{k}]({v})"]
    return "\n".join(lines) + "\n"
