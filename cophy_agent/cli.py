"""The ``cophy`` command line: synth, cache, vocab, viz, train, eval, demo, vlm-train, priors, info."""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from typing import Optional, Sequence

from cophy_agent.cli_common import add_scene_arguments, parse_camera_hw, parse_overrides, parse_split_fractions
from cophy_agent.synthetic.scene_items import one_per_family, scene_items
from cophy_agent.synthetic.splits import split_counts
from cophy_agent.workers import default_workers

DEFAULT_OUT = os.path.join("outputs", "demo")


def _sensor_config(kind: str, cophy_cfg):
    from cophy_agent import navsim_api as nav
    from cophy_agent.data.features import CoPhyFeatureBuilder

    if kind == "agent":  # what either preset reads: the tiny one reads two LiDAR sweeps (agent_forecast)
        return CoPhyFeatureBuilder(type(cophy_cfg).tiny()).sensor_config()
    if kind == "all":
        return nav.SensorConfig.build_all_sensors(include=list(range(cophy_cfg.num_history_frames)))
    if kind == "none":
        return nav.SensorConfig.build_no_sensors()
    raise ValueError(f"--sensors must be agent, all or none, got {kind!r}")


# ----------------------------------------------------------------------------- verbs
def cmd_synth(args) -> int:
    from cophy_agent.config import CoPhyConfig, SyntheticWorldConfig
    from cophy_agent.synthetic.storage import write_dataset

    world = SyntheticWorldConfig(camera_hw=args.camera_hw)
    counts = split_counts(args.scenes, args.split_fractions)
    if args.out is None and args.navsim_out is None:
        raise ValueError("give --out DIR (cophy's format), --navsim-out DIR (OpenScene / nuPlan format) or both")
    if args.navsim_out is not None:
        from cophy_agent.synthetic.openscene_export import export_openscene

        sensor_config = _sensor_config(args.sensors, CoPhyConfig())
        summary = export_openscene(
            args.navsim_out, world, args.seed, counts, sensor_config, not args.quiet, two_stage=not args.no_two_stage
        )
        print(json.dumps({"navsim_out": args.navsim_out, "counts": counts, "env": summary["env"]}, indent=2))
        if args.out is None:
            return 0
    stats = write_dataset(
        args.out,
        world,
        args.seed,
        counts,
        _sensor_config(args.sensors, CoPhyConfig()),
        progress=not args.quiet,
        workers=args.workers,
    )
    print(json.dumps({"out": args.out, "counts": counts, **{k: round(v, 3) for k, v in stats.items()}}, indent=2))
    return 0


def _builders(cfg):
    from cophy_agent.data.features import CoPhyFeatureBuilder
    from cophy_agent.data.targets import CoPhyTargetBuilder

    return [CoPhyFeatureBuilder(cfg)], [CoPhyTargetBuilder(cfg)]


def cmd_cache(args) -> int:
    from cophy_agent.config import CoPhyConfig
    from cophy_agent.data.cache import cache_scenes
    from cophy_agent.synthetic.storage import SyntheticDataset

    cfg = CoPhyConfig()
    data = SyntheticDataset(args.data)
    fb, tb = _builders(cfg)
    splits = args.split or data.splits
    out = {}
    for split in splits:
        loader = data.loader(split, fb[0].sensor_config())
        t0 = time.perf_counter()
        stats = cache_scenes(loader, fb, tb, args.cache_dir, force=args.force, progress=not args.quiet)
        stats["seconds"] = round(time.perf_counter() - t0, 3)
        out[split] = stats
    print(json.dumps({"cache_dir": args.cache_dir, **out}, indent=2))
    return 0


def cmd_vocab(args) -> int:
    from cophy_agent.config import CoPhyConfig
    from cophy_agent.data.vocabulary import build_vocabulary, save_vocabulary, trajectories_from_cache

    cfg = CoPhyConfig()
    num = args.num or cfg.num_prototypes
    if sum(x is not None for x in (args.data, args.cache, args.navsim_split)) != 1:
        raise SystemExit(
            "cophy vocab: give exactly one of --navsim-split NAME (NAVSIM logs), --data DIR (synthetic dataset) "
            "or --cache DIR (feature cache)"
        )
    if args.navsim_split is not None:
        from cophy_agent.cli_common import navsim_scene_overrides
        from cophy_agent.navsim_api.training_scenes import expert_trajectories, training_scene_loader

        overrides = navsim_scene_overrides(args.navsim_split, args.navsim_logs, args.navsim_override, "cophy vocab")
        loader = training_scene_loader(args.navsim_split, args.navsim_logs, overrides)
        trajs = expert_trajectories(loader, cfg.num_poses)
        source = {
            "source": "navsim",
            "train_test_split": args.navsim_split,
            "logs": args.navsim_logs,
            "overrides": overrides,
        }
    elif args.data is not None:
        from cophy_agent.synthetic.storage import SyntheticDataset

        trajs = SyntheticDataset(args.data).expert_trajectories(args.split, cfg.num_poses)
        source = {"source": "synthetic", "data": args.data, "split": args.split}
    else:
        trajs = trajectories_from_cache(args.cache, args.target_name)
        source = {"source": "cache", "cache": args.cache, "target": args.target_name}
    vocab = build_vocabulary(trajs, num, seed=args.seed)
    paths = save_vocabulary(args.out, vocab, dict(source, seed=args.seed, count=int(len(trajs))))
    print(
        json.dumps(
            {
                "vocabulary": paths[0],
                "provenance": paths[1],
                "shape": list(vocab.shape),
                "trajectories": int(len(trajs)),
            },
            indent=2,
        )
    )
    return 0


def cmd_viz(args) -> int:
    from cophy_agent import viz
    from cophy_agent.config import CoPhyConfig
    from cophy_agent.data.vocabulary import load_vocabulary
    from cophy_agent.synthetic.storage import SyntheticDataset

    cfg = CoPhyConfig()
    data = SyntheticDataset(args.data)
    vocab = load_vocabulary(args.vocab) if args.vocab else None
    os.makedirs(args.out, exist_ok=True)
    written = []
    records = data.records(args.split)  # loaded once for the families and the named scenes
    if args.families:
        items = scene_items(data, one_per_family(records), cfg)
        written.append(viz.save(viz.families_figure(items, cfg), os.path.join(args.out, "families.png")))
    by_token = {r.token: r for r in records}
    tokens = list(args.token or []) + [records[i].token for i in args.index or []]
    missing = [t for t in tokens if t not in by_token]
    if missing:
        raise KeyError(f"tokens {missing} are not in split {args.split} of {data.root}")
    for item in scene_items(data, [by_token[t] for t in tokens], cfg):
        fig = viz.scene_figure(
            item["targets"],
            item["features"],
            cfg,
            title=item["title"],
            vocabulary=vocab,
            description=item["description"],
        )
        written.append(viz.save(fig, os.path.join(args.out, f"scene_{item['record'].token}.png")))
    if vocab is not None:
        written.append(viz.save(viz.vocabulary_figure(vocab, cfg), os.path.join(args.out, "vocabulary.png")))
    if not written:
        raise SystemExit("cophy viz: nothing to draw; pass --families, --token T, --index I or --vocab FILE")
    print("\n".join(written))
    return 0


def cmd_train(args) -> int:
    from cophy_agent.config import CoPhyConfig
    from cophy_agent.synthetic.storage import SyntheticDataset
    from cophy_agent.training.pipeline import prepare, train_planner

    overrides = parse_overrides(args.set)
    if args.epochs is not None:
        overrides["max_epochs"] = args.epochs
    if args.batch_size is not None:
        overrides["batch_size"] = args.batch_size
    cfg = CoPhyConfig.preset(args.preset, **overrides)
    data = SyntheticDataset(args.data)
    prepared = prepare(data, cfg, data.splits, progress=not args.quiet)
    info = train_planner(
        args.agent,
        data,
        cfg,
        args.out,
        prepared,
        max_time_s=args.max_minutes * 60 if args.max_minutes else None,
        resume=not args.no_resume,
        seed=args.seed,
        progress=not args.quiet,
    )
    info.pop("agent")
    print(json.dumps(info, indent=2, default=str))
    return 0


def cmd_eval(args) -> int:
    from cophy_agent.config import CoPhyConfig
    from cophy_agent.synthetic.storage import SyntheticDataset
    from cophy_agent.training.pipeline import build_agent, evaluate_agent, expert_metrics, load_trained_agent, prepare

    data = SyntheticDataset(args.data)
    results = {}
    agents = [load_trained_agent(path) for path in args.checkpoint or []]
    base = agents[0].config if agents else CoPhyConfig()  # one cache for all: the first checkpoint's features
    for kind in args.agent or []:
        agents.append(build_agent(kind, base))  # untrained kinds only (constant_velocity)
    if not agents and not args.expert:
        raise ValueError("cophy eval: give --checkpoint CKPT (repeatable), --agent constant_velocity or --expert")
    cfg = agents[0].config if agents else CoPhyConfig()
    prepared = prepare(data, cfg, [args.split], progress=not args.quiet)
    for agent in agents:
        # one planning pass: the local PDMS / EPDMS proxy (ground-truth geometry, not the official NAVSIM score)
        # is computed from the same predictions, with its per-family breakdown under --proxy
        results[agent.name()] = evaluate_agent(
            agent, data, args.split, prepared["cache_dir"], proxy_per_family=args.proxy
        )
    if args.expert:
        results["expert"] = expert_metrics(data, args.split, cfg)
    if args.proxy and args.expert:
        from cophy_agent.eval.proxy_score import dataset_proxy_scores

        results["expert"]["proxy"] = dataset_proxy_scores(data, args.split, cfg)
    if args.json:
        print(json.dumps(results, indent=2))
    else:
        from cophy_agent.eval.report import metrics_table

        print(metrics_table(results))
        if args.proxy:
            from cophy_agent.eval.proxy_score import proxy_table

            print("\n" + proxy_table(results))
    return 0


def cmd_demo(args) -> int:
    from cophy_agent.demo import run_demo

    summary = run_demo(
        args.out,
        scenes=args.scenes,
        seed=args.seed,
        camera_hw=args.camera_hw,
        minutes=args.minutes,
        rl_minutes=args.rl_minutes,
        quiet=args.quiet,
        wm_candidates=args.wm_candidates,
        workers=args.workers,
    )
    print(json.dumps(summary, indent=2))
    return 0


def cmd_bench(args) -> int:
    from cophy_agent.bench.ablation import run_ablation

    if args.what != "ablation":
        raise ValueError(f"unknown benchmark {args.what!r}; use ablation")
    result = run_ablation(
        args.out,
        scenes=args.scenes,
        seeds=args.seeds,
        epochs=args.epochs,
        rl_epochs=args.rl_epochs,
        batch_size=args.batch_size,
        rows=args.rows,
        progress=not args.quiet,
        overrides=parse_overrides(args.set),
        workers=args.workers,
        world_seed=args.world_seed,
    )
    print(json.dumps(result["meta"], indent=2))
    print(open(os.path.join(args.out, "results.md")).read())
    return 0


def cmd_info(args) -> int:
    from cophy_agent import __version__
    from cophy_agent import navsim_api as nav

    info = {
        "cophy_agent": __version__,
        "navsim_backend": nav.backend(),
        "navsim_import_error": nav.NAVSIM_IMPORT_ERROR or None,
        "agent_init_takes_trajectory_sampling": nav.AGENT_TAKES_TRAJECTORY_SAMPLING,
    }
    print(json.dumps(info, indent=2))
    return 0


class _DefaultsFormatter(argparse.ArgumentDefaultsHelpFormatter):
    """Appends ``(default: ...)`` where there is a default to tell (not None / False, not said in the help)."""

    def _get_help_string(self, action):
        text = action.help or ""
        if action.default in (None, False) or "default" in text:
            return text
        return super()._get_help_string(action)


class _SubcommandParser(argparse.ArgumentParser):
    """A subcommand's parser: ``--help`` shows the arguments' defaults."""

    def __init__(self, *args, **kwargs):
        kwargs.setdefault("formatter_class", _DefaultsFormatter)
        super().__init__(*args, **kwargs)


def _add_workers_argument(p, what: str) -> None:
    """``--workers``: the processes writing ``what`` (``write_dataset``'s workers), one per CPU core by default."""
    p.add_argument(
        "--workers",
        type=int,
        default=default_workers(),
        help=f"processes writing {what} (default: one per CPU core, here %(default)s; 1: this process)",
    )


def _add_synth_parser(sub) -> None:
    """``cophy synth``: write a synthetic world's scenes (cophy's format and / or NAVSIM's)."""
    p = sub.add_parser("synth", help="write a synthetic NAVSIM-shaped dataset to disk")
    p.add_argument("--out", help="output folder (cophy's format)")
    p.add_argument(
        "--navsim-out",
        help="also/instead write the scenes in NAVSIM's official format (OpenScene logs, sensor blobs, nuPlan maps)",
    )
    p.add_argument("--scenes", type=int, required=True, help="total number of scenes over the splits")
    p.add_argument("--seed", type=int, default=0, help="world seed: the same seed gives the same scenes")
    p.add_argument("--split-fractions", type=parse_split_fractions, default=(0.8, 0.1, 0.1), help="train,val,test")
    p.add_argument(
        "--camera-hw", type=parse_camera_hw, default=(1080, 1920), help="camera size HxW (OpenScene: 1080x1920)"
    )
    p.add_argument(
        "--sensors",
        default="agent",
        choices=["agent", "all", "none"],
        help="sensors written: what the CoPhy agent reads (default; either preset: front cameras of the current "
        "frame, LiDAR of the last two), all 8 cameras + LiDAR, or none",
    )
    p.add_argument(
        "--no-two-stage",
        action="store_true",
        help="--navsim-out: skip the second-stage scenes of NAVSIM v2's two-stage split of the test logs "
        "(train_test_split=synthetic_two_stage; written by default)",
    )
    _add_workers_argument(p, "--out's scenes")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    p.set_defaults(func=cmd_synth)


def _add_cache_parser(sub) -> None:
    """``cophy cache``: the feature / target cache of a synthetic dataset."""
    p = sub.add_parser("cache", help="build the feature/target cache (NAVSIM layout) of a synthetic dataset")
    p.add_argument("--data", required=True, help="synthetic dataset folder from `cophy synth`")
    p.add_argument(
        "--cache",
        "--cache-dir",
        dest="cache_dir",
        required=True,
        help="cache folder to write (NAVSIM layout: <log>/<token>/<builder>.gz); --cache as in cophy vocab",
    )
    p.add_argument("--split", action="append", help="split(s) to cache (default: all)")
    p.add_argument("--force", action="store_true", help="recompute tokens that are already cached")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    p.set_defaults(func=cmd_cache)


def _add_vocab_parser(sub) -> None:
    """``cophy vocab``: the k-means trajectory vocabulary."""
    p = sub.add_parser(
        "vocab", help="k-means trajectory vocabulary (N, 8, 3) from NAVSIM logs, a synthetic dataset or a cache"
    )
    p.add_argument("--data", help="synthetic dataset folder")
    p.add_argument("--split", default="train", help="the synthetic dataset's split (with --data)")
    add_scene_arguments(p, "the logged human's trajectories", logs_default="train")
    p.add_argument("--cache", help="NAVSIM-layout feature cache folder")
    p.add_argument(
        "--target-name",
        default=None,
        help="target builder file name in the cache (default: ours, cophy_target or cophy_target_H)",
    )
    p.add_argument("--num", type=int, default=None, help="number of prototypes N (default: config num_prototypes)")
    p.add_argument("--seed", type=int, default=0, help="k-means seed")
    p.add_argument("--out", required=True, help="output .npy (a .json with provenance is written beside it)")
    p.set_defaults(func=cmd_vocab)


def _add_viz_parser(sub) -> None:
    """``cophy viz``: pictures of scenes and of a vocabulary."""
    p = sub.add_parser("viz", help="PNG pictures of scenes (BEV now/future, expert, cameras) and the vocabulary")
    p.add_argument("--data", required=True, help="synthetic dataset folder from `cophy synth`")
    p.add_argument("--split", default="test", help="split the scenes come from")
    p.add_argument("--token", action="append", help="scene token(s) to draw")
    p.add_argument("--index", type=int, action="append", help="scene index(es) in the split to draw")
    p.add_argument("--families", action="store_true", help="one row per scenario family")
    p.add_argument("--vocab", help="vocabulary .npy to overlay and draw")
    p.add_argument("--out", required=True, help="output folder")
    p.set_defaults(func=cmd_viz)


def _add_train_parser(sub) -> None:
    """``cophy train``: train a planner on a synthetic dataset."""
    p = sub.add_parser("train", help="train a planner (CoPhy or a baseline) on a synthetic dataset")
    p.add_argument("--data", required=True, help="dataset folder from `cophy synth`")
    p.add_argument("--out", required=True, help="run folder: config.json, checkpoints/, tensorboard/")
    p.add_argument(
        "--agent", default="cophy", choices=["cophy", "transfuser_style", "ego_status_mlp"], help="planner to train"
    )
    p.add_argument(
        "--preset", default="tiny", choices=["tiny", "paper"], help="CoPhyConfig preset (paper: ResNet-34, N = 256)"
    )
    p.add_argument("--epochs", type=int, default=None, help="IL epochs (default: the preset's max_epochs)")
    p.add_argument("--batch-size", type=int, default=None, help="default: the preset's batch_size")
    p.add_argument("--max-minutes", type=float, default=None, help="stop training after this wall time")
    p.add_argument("--set", action="append", metavar="KEY=VALUE", help="override a CoPhyConfig field")
    p.add_argument("--seed", type=int, default=0, help="training seed (initialisation, batches)")
    p.add_argument(
        "--no-resume",
        action="store_true",
        help="start over: delete RUN/checkpoints (the old run) instead of resuming its last.ckpt",
    )
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    p.set_defaults(func=cmd_train)


def _add_eval_parser(sub) -> None:
    """``cophy eval``: open-loop metrics (and the proxy) of checkpoints, untrained planners, the expert."""
    p = sub.add_parser("eval", help="open-loop metrics (L2 1/2/3 s, collision, off-road) on a split")
    p.add_argument("--data", required=True, help="synthetic dataset folder from `cophy synth`")
    p.add_argument("--split", default="test", help="split to evaluate on")
    p.add_argument("--checkpoint", action="append", help="checkpoint written by `cophy train` (repeatable)")
    p.add_argument("--agent", action="append", choices=["constant_velocity"], help="an untrained planner")
    p.add_argument("--expert", action="store_true", help="also score the logged expert")
    p.add_argument(
        "--proxy",
        action="store_true",
        help="add a local PDMS / EPDMS proxy (ground-truth geometry, not the official NAVSIM score) under 'proxy'",
    )
    p.add_argument("--json", action="store_true", help="print JSON instead of a table")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    p.set_defaults(func=cmd_eval)


def _add_demo_parser(sub) -> None:
    """``cophy demo``: the main job on the embedded synthetic world."""
    from cophy_agent.demo import DEMO_WM_CANDIDATES

    p = sub.add_parser("demo", help="the main job on the embedded synthetic world")
    p.add_argument("--out", default=DEFAULT_OUT, help="output folder: data, runs, results.json, report.md, figures")
    p.add_argument("--scenes", type=int, default=500, help="scenes over train / val / test (80 / 10 / 10 %%)")
    p.add_argument(
        "--max-minutes",
        "--minutes",
        dest="minutes",
        type=float,
        default=35.0,
        help="IL training budget for all planners together (as cophy train --max-minutes)",
    )
    p.add_argument(
        "--rl-max-minutes",
        "--rl-minutes",
        dest="rl_minutes",
        type=float,
        default=6.0,
        help="budget of the GRPO stage after CoPhy's IL",
    )
    p.add_argument("--seed", type=int, default=0, help="world and training seed")
    p.add_argument("--camera-hw", type=parse_camera_hw, default=(270, 480), help="camera size HxW for the demo world")
    p.add_argument(
        "--wm-candidates",
        type=int,
        default=DEMO_WM_CANDIDATES,
        help="CoPhy's world model rolls out the pre-score's best N candidates (N / 2 random ones beside them in "
        "training); 0 rolls out every candidate, as the tiny preset does",
    )
    _add_workers_argument(p, "the world's scenes")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    p.set_defaults(func=cmd_demo)


def _add_bench_parser(sub) -> None:
    """``cophy bench``: experiments on the synthetic world."""
    p = sub.add_parser("bench", help="experiments on the synthetic world: the paper's ablation table")
    p.add_argument("what", choices=["ablation"], help="the experiment (the paper's ablation table)")
    p.add_argument("--out", default=os.path.join("outputs", "ablation"), help="output folder (resumable)")
    # defaults: the budget of docs/results.md (3 seeds in under an hour on 2 CPU cores)
    p.add_argument("--scenes", type=int, default=200, help="scenes of the world")
    p.add_argument(
        "--world-seed",
        type=int,
        default=0,
        help="the world's seed (the same seed, the same scenes); another one checks a claim on a second world",
    )
    p.add_argument(
        "--seeds",
        type=int,
        nargs="+",
        default=[0, 1, 2],
        help="training seeds (initialisation and batches) on the one world, one run of every row each",
    )
    p.add_argument("--epochs", type=int, default=3, help="IL epochs per run")
    p.add_argument("--rl-epochs", type=int, default=1, help="GRPO epochs of the B rows")
    p.add_argument("--batch-size", type=int, default=4, help="IL and RL batch size of every row")
    p.add_argument("--rows", nargs="+", default=None, help="a subset of A0 A1 A2 B1 B2 B3 K1 K4")
    p.add_argument("--set", action="append", metavar="KEY=VALUE", help="a CoPhyConfig field of every row")
    _add_workers_argument(p, "the world's scenes")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    p.set_defaults(func=cmd_bench)


def _add_info_parser(sub) -> None:
    """``cophy info``: versions and the NAVSIM backend."""
    p = sub.add_parser("info", help="versions and which NAVSIM backend is active")
    p.set_defaults(func=cmd_info)


def build_parser() -> argparse.ArgumentParser:
    """The ``cophy`` parser: one subcommand per verb, each with ``func`` set to the verb's ``cmd_*``."""
    from cophy_agent.cognition.vlm_cli import add_priors_parser, add_vlm_train_parser

    parser = argparse.ArgumentParser(prog="cophy", description="CoPhy agent for NAVSIM: data, training, evaluation")
    sub = parser.add_subparsers(dest="verb", required=True, parser_class=_SubcommandParser)
    for add in (
        _add_synth_parser,
        _add_cache_parser,
        _add_vocab_parser,
        _add_viz_parser,
        _add_train_parser,
        _add_eval_parser,
        _add_demo_parser,
    ):
        add(sub)
    add_vlm_train_parser(sub)  # cophy vlm-train
    add_priors_parser(sub)  # cophy priors
    _add_bench_parser(sub)
    _add_info_parser(sub)
    return parser


def main(argv: Optional[Sequence[str]] = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except (ValueError, FileNotFoundError, KeyError) as error:
        print(f"cophy {args.verb}: error: {error}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
