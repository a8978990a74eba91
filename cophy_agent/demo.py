"""``cophy demo``: the main job on the embedded synthetic world.

World -> embedded-teacher priors, NAVSIM-layout cache, vocabulary -> train the tiny CoPhy and the baselines
(same data, same epochs) -> evaluate everything on the test split -> ``results.json``, ``report.md`` and
pictures in ``figures/``.
"""

from __future__ import annotations

import collections
import json
import os
import time
from typing import Dict, Tuple

import torch

from cophy_agent import navsim_api as nav
from cophy_agent.config import CoPhyConfig, SyntheticWorldConfig
from cophy_agent.io_utils import atomic_write_text

# share of the training budget per planner (all train the same number of epochs; the budget is a safety stop)
BUDGET_SHARES = {"cophy": 0.65, "transfuser_style": 0.3, "ego_status_mlp": 0.05}


def run_demo(
    out: str,
    scenes: int = 1000,
    seed: int = 0,
    camera_hw: Tuple[int, int] = (270, 480),
    minutes: float = 25.0,
    quiet: bool = False,
) -> Dict:
    from cophy_agent import viz
    from cophy_agent.cli import one_per_family, scene_items, split_counts
    from cophy_agent.data.features import CoPhyFeatureBuilder
    from cophy_agent.data.vocabulary import load_vocabulary
    from cophy_agent.eval.report import family_table, metrics_table
    from cophy_agent.synthetic.storage import SyntheticDataset, write_dataset
    from cophy_agent.synthetic.world import generate_record
    from cophy_agent.training.pipeline import evaluate_agent, expert_metrics, prepare, train_planner

    progress = not quiet
    counts = split_counts(scenes, (0.8, 0.1, 0.1))
    # the tiny preset's N = 64 prototypes, fewer for small worlds (k-means needs several trajectories per cluster)
    num_prototypes = min(CoPhyConfig.tiny().num_prototypes, max(8, counts["train"] // 4))
    cfg = CoPhyConfig.tiny(num_prototypes=num_prototypes)
    world = SyntheticWorldConfig(camera_hw=camera_hw)
    fig_dir = os.path.join(out, "figures")

    # 1. the world
    t0 = time.perf_counter()
    probe = min(100, scenes)
    for i in range(probe):
        generate_record(world, seed + 1_000_003, "train", i)  # another seed: timing only
    sim_rate = probe / (time.perf_counter() - t0)
    synth = write_dataset(
        os.path.join(out, "data"), world, seed, counts, CoPhyFeatureBuilder(cfg).sensor_config(), progress=progress
    )
    data = SyntheticDataset(os.path.join(out, "data"))

    # 2. priors, cache, vocabulary
    prepared = prepare(data, cfg, data.splits, progress=progress)
    vocab = load_vocabulary(prepared["vocab_path"])

    # 3. train the planners on the same data for the same number of epochs
    torch.manual_seed(seed)
    runs = {}
    for kind, share in BUDGET_SHARES.items():
        runs[kind] = train_planner(
            kind,
            data,
            cfg,
            os.path.join(out, "runs", kind),
            prepared,
            max_time_s=share * minutes * 60,
            seed=seed,
            progress=progress,
        )
    runs["constant_velocity"] = train_planner(
        "constant_velocity", data, cfg, os.path.join(out, "runs", "cv"), prepared, seed=seed, progress=progress
    )

    # 4. evaluate on the test split
    results = {"expert": expert_metrics(data, "test", cfg)}
    for kind in ("constant_velocity", "ego_status_mlp", "transfuser_style", "cophy"):
        metrics = evaluate_agent(runs[kind]["agent"], data, "test", prepared["cache_dir"])
        info = runs[kind]
        metrics["training"] = {
            "trained": info["trained"],
            "epochs": info.get("epochs", 0),
            "max_epochs": cfg.max_epochs,
            "seconds": round(info.get("train_seconds", 0.0), 1),
            "parameters": info.get("parameters", 0),
        }
        results[kind] = metrics
    atomic_write_text(os.path.join(out, "results.json"), json.dumps(results, indent=2))

    # 5. pictures
    test_records = data.records("test")
    pictures = {}
    items = scene_items(data, one_per_family(test_records), cfg)
    pictures["families"] = viz.save(viz.families_figure(items, cfg), os.path.join(fig_dir, "families.png"))
    pictures["vocabulary"] = viz.save(viz.vocabulary_figure(vocab, cfg), os.path.join(fig_dir, "vocabulary.png"))
    cophy = runs["cophy"]["agent"].eval()
    for item in items:
        features = {k: v[None] for k, v in item["features"].items()}
        targets = {k: (v[None] if torch.is_tensor(v) else [v]) for k, v in item["targets"].items()}
        with torch.no_grad():
            prediction = cophy(features)
        fig = viz.prediction_figure(prediction, targets, cfg, title=item["title"])
        pictures[f"cophy_{item['record'].family}"] = viz.save(
            fig, os.path.join(fig_dir, f"cophy_{item['record'].family}.png")
        )

    families = collections.Counter(r.family for split in data.splits for r in data.records(split))
    summary = {
        "navsim_backend": nav.backend(),
        "seed": seed,
        "scenes": counts,
        "families": dict(sorted(families.items())),
        "camera_hw": list(camera_hw),
        "simulation_scenes_per_second": round(sim_rate, 1),
        "dataset_scenes_per_second": round(synth["scenes_per_second"], 1),
        "prepare_seconds": {k: round(v, 1) for k, v in prepared["timings"].items()},
        "vocabulary_shape": list(vocab.shape),
        "pictures": {k: os.path.relpath(v, out) for k, v in pictures.items()},
    }
    atomic_write_text(os.path.join(out, "summary.json"), json.dumps(summary, indent=2))
    atomic_write_text(os.path.join(out, "report.md"), _report(summary, results, metrics_table, family_table))
    return {
        "results": {k: {m: v for m, v in r.items() if m != "per_family"} for k, r in results.items()},
        "summary": summary,
    }


def _report(s: Dict, results: Dict, metrics_table, family_table) -> str:
    lines = [
        "# cophy-agent demo report",
        "",
        f"Synthetic world, seed {s['seed']}: {s['scenes']['train']} train / {s['scenes']['val']} val / "
        f"{s['scenes']['test']} test scenes, cameras {s['camera_hw'][0]}x{s['camera_hw'][1]}; NAVSIM backend "
        f"`{s['navsim_backend']}`. Simulation {s['simulation_scenes_per_second']} scenes/s, with sensors "
        f"{s['dataset_scenes_per_second']} scenes/s.",
        "",
        "## Open-loop metrics on the test split",
        "",
        "Tiny presets, trained on the same cached data for the same number of epochs. L2 is the distance to the",
        "expert at 1, 2 and 3 s; collision and off-road rates are the fractions of planned trajectories whose ego",
        "footprint touches an annotated agent at the matching future frame, or leaves the drivable polygons.",
        "",
        metrics_table(results),
        "",
        "| planner | epochs | parameters | training seconds |",
        "|---|---|---|---|",
    ]
    for name, r in results.items():
        t = r.get("training")
        if t:
            lines.append(f"| {name} | {t['epochs']} / {t['max_epochs']} | {t['parameters']} | {t['seconds']} |")
    lines += [
        "",
        "### L2 at 3 s per scenario family",
        "",
        family_table(results, "l2_3s"),
        "",
        "### Collision rate per scenario family",
        "",
        family_table(results, "collision"),
        "",
        "## Pictures",
        "",
    ]
    for k, v in s["pictures"].items():
        lines += [f"![{k}]({v})", ""]
    return "\n".join(lines) + "\n"
