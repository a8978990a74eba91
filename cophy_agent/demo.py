"""``cophy demo``: the main job on the embedded synthetic world.

World -> embedded-teacher priors, NAVSIM-layout cache, vocabulary -> train the tiny CoPhy and the baselines
(same data, same epochs) -> a short GRPO stage from the CoPhy IL checkpoint (``cophy_rl``) -> evaluate
everything on the test split (open-loop metrics, the raster driving score on ground-truth maps, the local
PDMS / EPDMS proxy), the imagined-vs-ground-truth reward agreement and the intent-command compliance report
-> ``results.json``, ``report.md`` and pictures in ``figures/``.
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
from cophy_agent.io_utils import atomic_write_text, max_rss_mib, rss_mib

# share of the training budget per planner (all train the same number of epochs; the budget is a safety stop)
BUDGET_SHARES = {"cophy": 0.7, "transfuser_style": 0.25, "ego_status_mlp": 0.05}
# the demo's GRPO stage on the tiny preset (the paper's lr 1e-5 over 10 epochs is for the full model)
DEMO_RL = {"rl_lr": 3e-4, "rl_max_epochs": 2}
# the demo's CoPhy rolls out the pre-score's best 16 of its 64 candidates (8 random ones beside them in training),
# the paper preset's cost choice at the tiny size (config.PAPER_COST): on the demo's route of many small steps it
# matched every candidate rolled out on three seeds (docs/results.md, "Foresight on a shortlist").  The tiny preset
# itself rolls out every candidate because NAVSIM's run_training.py gives its pre-score a few dozen steps only.
# ``cophy demo --wm-candidates 0`` rolls out every candidate.
DEMO_WM_CANDIDATES = 16


def run_demo(
    out: str,
    scenes: int = 500,
    seed: int = 0,
    camera_hw: Tuple[int, int] = (270, 480),
    minutes: float = 35.0,
    rl_minutes: float = 6.0,
    quiet: bool = False,
    wm_candidates: int = DEMO_WM_CANDIDATES,
    workers: int = 1,
) -> Dict:
    """The demo's steps in order (see the module docstring); returns the results without per-family rows and
    the summary.  ``wm_candidates``: CoPhy's world model rolls out the pre-score's best ``wm_candidates``
    (``CoPhyConfig.wm_candidates``, with ``wm_explore`` = half as many random ones beside them in training); 0 rolls
    out every candidate.  ``workers``: processes writing the world (the same scenes whatever the number)."""
    from cophy_agent.data.vocabulary import load_vocabulary
    from cophy_agent.synthetic.splits import small_world_prototypes, split_counts
    from cophy_agent.training.pipeline import prepare

    progress = not quiet
    counts = split_counts(scenes, (0.8, 0.1, 0.1))
    # the tiny preset's N = 64 prototypes, fewer for small worlds (k-means needs several trajectories per cluster)
    cfg = CoPhyConfig.tiny(num_prototypes=small_world_prototypes(counts["train"]))
    if wm_candidates:
        cfg = cfg.replace(wm_candidates=wm_candidates, wm_explore=wm_candidates // 2)
    world = SyntheticWorldConfig(camera_hw=camera_hw)

    phases, memory, clock = {}, {}, time.perf_counter()

    def lap(name: str) -> None:
        nonlocal clock
        phases[name] = round(time.perf_counter() - clock, 1)
        memory[name] = {"peak_mib": round(max_rss_mib())}
        now = rss_mib()
        if now is not None:  # Linux
            memory[name]["rss_mib"] = round(now)
        clock = time.perf_counter()

    # 1. the world
    data, synth, sim_rate = _write_world(out, world, seed, counts, cfg, progress, workers)
    lap("world")
    # 2. priors, cache, vocabulary
    prepared = prepare(data, cfg, data.splits, progress=progress)
    vocab = load_vocabulary(prepared["vocab_path"])
    lap("priors_cache_vocabulary")
    # 3. train the planners on the same data for the same number of epochs, then GRPO from CoPhy's IL checkpoint
    runs = _train_planners(data, cfg, prepared, out, seed, minutes, rl_minutes, progress)
    lap("training")
    # 4. evaluate on the test split
    results, predictions, test_set, evaluation_seconds = _evaluate(runs, data, cfg, prepared, progress)
    atomic_write_text(os.path.join(out, "results.json"), json.dumps(results, indent=2))
    lap("evaluation")
    # 5. pictures
    pictures = _pictures(runs, data, cfg, vocab, test_set, predictions, os.path.join(out, "figures"))
    lap("pictures")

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
        "wall_seconds": dict(phases, total=round(sum(phases.values()), 1)),
        "evaluation_seconds": evaluation_seconds,  # the evaluation phase by part
        "peak_memory_mib": round(max_rss_mib()),  # VmHWM: this process, every phase
        "memory_after_phase": memory,  # resident now (VmRSS) and the peak so far, at the end of each phase
        "torch_threads": torch.get_num_threads(),
        # what a figure's last digits can depend on besides the seed and the thread count: the CPU kernels
        # (AVX2 / AVX512) and the library versions take other floating-point paths
        "cpu_capability": torch.backends.cpu.get_cpu_capability(),
        "versions": library_versions(),
        "world_workers": workers,
        "cpu_count": os.cpu_count(),
        "budget_minutes": {"il": minutes, "rl": rl_minutes},
        "wm_candidates": cfg.shortlist_size,  # 0: every candidate rolled out
        "wm_explore": cfg.wm_explore,
    }
    atomic_write_text(os.path.join(out, "summary.json"), json.dumps(summary, indent=2))
    atomic_write_text(os.path.join(out, "report.md"), _report(summary, results))
    return {
        "results": {k: {m: v for m, v in r.items() if m != "per_family"} for k, r in results.items()},
        "summary": summary,
    }


def library_versions() -> Dict[str, str]:
    """The versions of the libraries whose numerics the figures depend on (those installed)."""
    from importlib.metadata import PackageNotFoundError, version

    out = {}
    for name in ("torch", "numpy", "pytorch-lightning", "scikit-learn", "shapely"):
        try:
            out[name] = version(name)
        except PackageNotFoundError:
            continue
    return out


def _write_world(
    out: str, world: SyntheticWorldConfig, seed: int, counts: Dict, cfg: CoPhyConfig, progress: bool, workers: int
):
    """The simulation rate (scenes per second, timed on another seed) and the dataset written to ``out/data``:
    returns (the SyntheticDataset, write_dataset's statistics, the simulation rate)."""
    from cophy_agent.data.features import CoPhyFeatureBuilder
    from cophy_agent.synthetic.storage import SyntheticDataset, write_dataset
    from cophy_agent.synthetic.world import generate_record

    t0 = time.perf_counter()
    probe = min(100, sum(counts.values()))
    for i in range(probe):
        generate_record(world, seed + 1_000_003, "train", i)  # another seed: timing only
    sim_rate = probe / (time.perf_counter() - t0)
    synth = write_dataset(
        os.path.join(out, "data"),
        world,
        seed,
        counts,
        CoPhyFeatureBuilder(cfg).sensor_config(),
        progress=progress,
        workers=workers,
    )
    return SyntheticDataset(os.path.join(out, "data")), synth, sim_rate


def _train_planners(
    data, cfg: CoPhyConfig, prepared: Dict, out: str, seed: int, minutes: float, rl_minutes: float, progress: bool
) -> Dict[str, Dict]:
    """Every planner trained on the same data for the same number of epochs (``BUDGET_SHARES`` of ``minutes``
    as a safety stop), constant velocity, and ``cophy_rl``: GRPO of the refiner from the CoPhy IL checkpoint
    (frozen encoder, world model, decoder and scorers).  Returns kind -> train_planner's info."""
    from cophy_agent.training.pipeline import train_planner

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
    rl_cfg = cfg.replace(stage="rl", rl_init_checkpoint=runs["cophy"]["last_checkpoint"], **DEMO_RL)
    runs["cophy_rl"] = train_planner(
        "cophy",
        data,
        rl_cfg,
        os.path.join(out, "runs", "cophy_rl"),
        prepared,
        max_time_s=rl_minutes * 60,
        seed=seed,
        progress=progress,
    )
    return runs


def _evaluate(runs: Dict[str, Dict], data, cfg: CoPhyConfig, prepared: Dict, progress: bool):
    """Every planner and the expert on the test split (open-loop metrics, raster driving score, proxy, training
    facts), the imagined-vs-ground-truth reward agreement, CoPhy IL's world-model metrics and the intent report.
    Returns (results, predictions: kind -> token -> (8, 3) poses, the in-memory test set, wall seconds per part:
    ``planners`` (every planner's metrics), ``reward_agreement``, ``world_model``, ``intent``))."""
    from cophy_agent.data.dataset import cached_dataset
    from cophy_agent.eval.imagination import imagination_metrics
    from cophy_agent.eval.intent_eval import command_report
    from cophy_agent.eval.rewards_eval import reward_agreement
    from cophy_agent.training.pipeline import evaluate_agent, expert_metrics

    seconds, clock = {}, time.perf_counter()

    def lap(name: str) -> None:
        nonlocal clock
        seconds[name] = round(time.perf_counter() - clock, 1)
        clock = time.perf_counter()

    results = {"expert": expert_metrics(data, "test", cfg)}
    predictions = {}
    for kind in ("constant_velocity", "ego_status_mlp", "transfuser_style", "cophy", "cophy_rl"):
        predictions[kind] = {}
        agent = runs[kind]["agent"]
        metrics = evaluate_agent(agent, data, "test", prepared["cache_dir"], predictions_out=predictions[kind])
        info = runs[kind]
        metrics["training"] = {
            "trained": info["trained"],
            "epochs": info.get("epochs", 0),
            "max_epochs": agent.config.rl_max_epochs if agent.config.stage == "rl" else cfg.max_epochs,
            "seconds": round(info.get("train_seconds", 0.0), 1),
            "parameters": info.get("parameters", 0),
        }
        results[kind] = metrics
    lap("planners")
    test_set = cached_dataset(runs["cophy"]["agent"], prepared["cache_dir"], data.tokens("test"), in_memory=True)
    results["cophy"]["reward_agreement"] = reward_agreement(runs["cophy"]["agent"], test_set)
    results["cophy_rl"]["reward_agreement"] = reward_agreement(runs["cophy_rl"]["agent"], test_set)
    lap("reward_agreement")
    results["cophy"]["world_model"] = imagination_metrics(
        runs["cophy"]["agent"], test_set, progress=progress, scene_loader=data.loader("test")
    )
    lap("world_model")
    results["intent"] = command_report(runs["cophy"]["agent"], test_set, data.loader("test"), progress=progress)
    lap("intent")
    return results, predictions, test_set, seconds


def _pictures(runs, data, cfg: CoPhyConfig, vocab, test_set, predictions: Dict, fig_dir: str) -> Dict[str, str]:
    """The demo's figures in ``fig_dir``: families, vocabulary, CoPhy IL's plan per family, the world model's
    imagination and the three test scenes whose plan GRPO moved most.  Returns name -> file."""
    from cophy_agent import viz
    from cophy_agent.eval.imagination import example_scene
    from cophy_agent.synthetic.scene_items import one_per_family, scene_items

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

    # the world model's imagination: a few candidates of the first test scene that has a colliding candidate
    scene = example_scene(cophy, test_set)
    fig = viz.imagination_figure(scene["truth"], scene["imagined"], scene["trajectories"], scene["labels"], cfg)
    pictures["imagination"] = viz.save(fig, os.path.join(fig_dir, "imagination.png"))
    pictures.update(_rl_changed_pictures(data, cfg, predictions, {r.token: r for r in test_records}, fig_dir))
    return pictures


def _rl_changed_pictures(data, cfg: CoPhyConfig, predictions: Dict, by_token: Dict, fig_dir: str) -> Dict[str, str]:
    """Expert, CoPhy IL and CoPhy IL+RL on the three test scenes whose last planned pose GRPO moved most:
    ``rl_changed_<i>`` -> file."""
    from cophy_agent import viz
    from cophy_agent.synthetic.scene_items import scene_items

    changed = sorted(
        predictions["cophy"],
        key=lambda t: -float(abs(predictions["cophy"][t][-1, :2] - predictions["cophy_rl"][t][-1, :2]).sum()),
    )[:3]
    pictures = {}
    for item in scene_items(data, [by_token[t] for t in changed], cfg):
        token = item["record"].token
        fig = viz.comparison_figure(
            item["targets"]["bev_semantic_map"].numpy(),
            {
                "expert": item["targets"]["trajectory"].numpy(),
                "CoPhy IL": predictions["cophy"][token],
                "CoPhy IL+RL": predictions["cophy_rl"][token],
            },
            cfg,
            title=f"{item['record'].family}: IL vs IL+RL",
        )
        pictures[f"rl_changed_{len(pictures)}"] = viz.save(fig, os.path.join(fig_dir, f"rl_changed_{token[:8]}.png"))
    return pictures


def budget_stops(planners: Dict) -> Dict[str, str]:
    """The planners whose training the time budget stopped before their epochs: name -> "done / max"."""
    out = {}
    for name, r in planners.items():
        t = r.get("training") or {}
        if t.get("trained") and t.get("epochs", 0) < t.get("max_epochs", 0):
            out[name] = f"{t['epochs']} / {t['max_epochs']}"
    return out


def _cost_lines(s: Dict, planners: Dict) -> list:
    """The run's wall time per phase and peak memory, and a warning when the budget cut a training short."""
    wall, memory = s.get("wall_seconds", {}), s.get("memory_after_phase", {})
    cost = (
        f"Wall time {wall.get('total', 0) / 60:.1f} min ("
        + ", ".join(f"{k.replace('_', ' ')} {v:.0f} s" for k, v in wall.items() if k != "total")
        + f"); peak resident memory {s.get('peak_memory_mib', 0) / 1024:.1f} GiB; {s.get('torch_threads')} torch "
        f"threads on {s.get('cpu_count')} CPUs"
        + (f" ({s['cpu_capability']} kernels)" if s.get("cpu_capability") else "")
        + "."
    )
    if s.get("versions"):
        cost += " Libraries: " + ", ".join(f"{k} {v}" for k, v in s["versions"].items()) + "."
    parts = s.get("evaluation_seconds", {})
    if parts:
        cost += " The evaluation by part: " + ", ".join(f"{k.replace('_', ' ')} {v:.0f} s" for k, v in parts.items())
        cost += "."
    if memory:
        by_phase = ", ".join(f"{k.replace('_', ' ')} {v['peak_mib'] / 1024:.1f} GiB" for k, v in memory.items())
        cost += f" Peak resident memory by the end of each phase: {by_phase}."
    lines = [cost, ""]
    stops = budget_stops(planners)
    if stops:
        budget = s.get("budget_minutes", {})
        lines += [
            f"**The time budget cut training short** (IL {budget.get('il')} min, RL {budget.get('rl')} min: a safety "
            "stop): "
            + ", ".join(f"{k} finished {v} epochs" for k, v in stops.items())
            + ". The planners below are not compared at equal epochs; rerun with a larger `--max-minutes` / "
            "`--rl-max-minutes` (the runs resume).",
            "",
        ]
    return lines


def _shortlist_line(s: Dict) -> str:
    """What CoPhy's world model rolled out (the summary's ``wm_candidates`` / ``wm_explore``)."""
    if not s.get("wm_candidates"):
        return "CoPhy's world model rolls out every candidate."
    return (
        f"CoPhy's world model rolls out the pre-score's best {s['wm_candidates']} candidates ({s['wm_explore']} random "
        "ones beside them in training; `--wm-candidates 0`: every candidate)."
    )


def _report(s: Dict, results: Dict) -> str:
    from cophy_agent.eval.imagination import imagination_markdown
    from cophy_agent.eval.proxy_score import proxy_table
    from cophy_agent.eval.report import agreement_table, family_table, intent_table, metrics_table, reward_table

    planners = {k: v for k, v in results.items() if k != "intent"}
    lines = [
        "# cophy-agent demo report",
        "",
        f"Synthetic world, seed {s['seed']}: {s['scenes']['train']} train / {s['scenes']['val']} val / "
        f"{s['scenes']['test']} test scenes, cameras {s['camera_hw'][0]}x{s['camera_hw'][1]}; NAVSIM backend "
        f"`{s['navsim_backend']}`. Simulation {s['simulation_scenes_per_second']} scenes/s, with sensors "
        f"{s['dataset_scenes_per_second']} scenes/s. " + _shortlist_line(s),
        "",
        *_cost_lines(s, planners),
        "## Open-loop metrics on the test split",
        "",
        "Tiny presets, trained on the same cached data for the same number of epochs. L2 is the distance to the",
        "expert at 1, 2 and 3 s; collision and off-road rates are the fractions of planned trajectories whose ego",
        "footprint touches an annotated agent at the matching future frame, or leaves the drivable polygons.",
        "",
        metrics_table(planners),
        "",
        "## Raster driving score: the RL rewards on ground-truth maps",
        "",
        "R_NC, R_DAC, R_EP, R_TTC, R_comf of the planned trajectory on the ground-truth current and future BEV",
        "maps (the same functions the GRPO stage applies to imagined maps; docs/rl.md); raster PDMS =",
        "NC x DAC x (5 EP + 5 TTC + 2 C) / 12. `cophy_rl` is the IL checkpoint after the short GRPO stage.",
        "",
        reward_table(planners),
        "",
        "## Local PDMS / EPDMS proxy",
        "",
        proxy_table(planners),
        "",
        "## Do the imagined rewards agree with ground truth?",
        "",
        "Per test scene, the selected candidate and 15 random others: rewards on the world model's imagined maps",
        "against the same rewards on ground-truth maps.",
        "",
        agreement_table(planners),
        "",
        "## The world model's foresight (CoPhy IL)",
        "",
        "Per test scene, the selected candidate and 15 random others: IoU of the imagined maps with the",
        "ground-truth M_k^j, the imagined collision / off-road scores against ground-truth NC / DAC (AUROC), and",
        "the within-scene rank agreement of imagined and ground-truth R_phy (cophy_agent/eval/imagination.py).",
        "",
        imagination_markdown(results["cophy"]["world_model"]) if "world_model" in results.get("cophy", {}) else "",
        "",
        "## Intent commands (CoPhy IL, C = text encoder(command))",
        "",
        "Compliance is judged against the logged expert at the last pose (docs/rl.md#intent); *without* is the",
        "same check applied to the plan made without any command. Collisions count against ground-truth boxes.",
        "",
        intent_table(results.get("intent", {})),
        "",
        "| planner | epochs | parameters | training seconds |",
        "|---|---|---|---|",
    ]
    for name, r in planners.items():
        t = r.get("training")
        if t:
            lines.append(f"| {name} | {t['epochs']} / {t['max_epochs']} | {t['parameters']} | {t['seconds']} |")
    lines += [
        "",
        "### L2 at 3 s per scenario family",
        "",
        family_table(planners, "l2_3s"),
        "",
        "### Collision rate per scenario family",
        "",
        family_table(planners, "collision"),
        "",
        "## Pictures",
        "",
    ]
    for k, v in s["pictures"].items():
        lines += [f"![{k}]({v})", ""]
    return "\n".join(lines) + "\n"
