"""Train CoPhy on a synthetic world and measure it as `cophy demo` measures CoPhy IL: open-loop metrics, proxy PDMS /
EPDMS, the world model's foresight (``eval.imagination``) and the intent commands' report.

The runs of docs/results.md's "Agent foresight" tables are this script on 500-scene
worlds (``cophy synth --out W --scenes 500 --seed S --split-fractions 0.8,0.1,0.1 --camera-hw 270x480``):

    python scripts/measure_foresight.py W RUN                              # the tiny preset
    python scripts/measure_foresight.py W RUN --set agent_forecast=false   # its control

``--agent transfuser_style`` (or ``ego_status_mlp``) trains and measures that baseline instead, as `cophy demo` does
with the same config and seed (its open-loop metrics and proxy scores; it has no world model to measure).
``--set`` takes YAML values as ``cophy train --set`` does; ``--eval-only`` measures RUN's finished checkpoint
again (e.g. after a change of the evaluation; ``--set`` then changes inference settings of the trained model, such
as ``command_min_gap=5``, and ``--out`` names another result file).  Writes RUN/result.json and prints a summary.
"""

from __future__ import annotations

import argparse
import json
import os
import sys

os.environ.setdefault("HF_HUB_OFFLINE", "1")

import torch  # noqa: E402

from cophy_agent.baseline_agents import TRAINABLE_AGENTS  # noqa: E402
from cophy_agent.cli_common import parse_overrides  # noqa: E402
from cophy_agent.config import CoPhyConfig  # noqa: E402
from cophy_agent.data.dataset import cached_dataset  # noqa: E402
from cophy_agent.eval.imagination import imagination_markdown, imagination_metrics  # noqa: E402
from cophy_agent.eval.intent_eval import command_report  # noqa: E402
from cophy_agent.eval.shortlist import shortlist_recall  # noqa: E402
from cophy_agent.io_utils import atomic_write_text  # noqa: E402
from cophy_agent.synthetic.storage import SyntheticDataset  # noqa: E402
from cophy_agent.training.pipeline import evaluate_agent, load_trained_agent, prepare, train_planner  # noqa: E402


def main(argv=None) -> int:
    p = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0], formatter_class=argparse.ArgumentDefaultsHelpFormatter
    )
    p.add_argument("world", help="a dataset folder written by `cophy synth --out`")
    p.add_argument("run", help="the run folder (checkpoints, result.json)")
    p.add_argument("--agent", default="cophy", choices=TRAINABLE_AGENTS, help="planner to train")
    p.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE", help="CoPhyConfig overrides of the tiny preset")
    p.add_argument("--epochs", type=int, default=8, help="IL epochs")
    p.add_argument("--threads", type=int, default=2, help="torch threads")
    p.add_argument(
        "--seed", type=int, default=0, help="training seed (initial weights, batches); `cophy demo --seed S` uses S"
    )
    p.add_argument("--eval-only", action="store_true", help="measure RUN's finished checkpoint, do not train")
    p.add_argument("--no-intent", action="store_true", help="skip the intent commands' report")
    p.add_argument("--out", default="result.json", help="the result file's name inside RUN")
    args = p.parse_args(argv)
    torch.set_num_threads(args.threads)
    cfg = CoPhyConfig.tiny(max_epochs=args.epochs, **parse_overrides(args.set))
    data = SyntheticDataset(args.world)
    prepared = prepare(data, cfg, ["train", "val", "test"], progress=False)
    if args.eval_only:
        agent = load_trained_agent(os.path.join(args.run, "checkpoints", "last.ckpt"))
        if args.set:  # inference settings (selection, commands) on the trained weights
            agent._config = agent.config.replace(**parse_overrides(args.set))
            agent.model.cfg = agent._config
        info = {"epochs": None, "train_seconds": None}
    else:
        info = train_planner(args.agent, data, cfg, args.run, prepared, seed=args.seed, progress=False)
        agent = info["agent"]
    metrics = evaluate_agent(agent, data, "test", prepared["cache_dir"])
    result = {
        "agent": args.agent,
        "epochs": info.get("epochs"),
        "max_epochs": cfg.max_epochs,
        "train_seconds": info.get("train_seconds"),
        "metrics": metrics,
    }
    if args.agent == "cophy":  # a baseline has no world model, shortlist or commands to measure
        test_set = cached_dataset(agent, prepared["cache_dir"], data.tokens("test"), in_memory=True)
        result["world_model"] = imagination_metrics(agent, test_set, scene_loader=data.loader("test"))
        if agent.config.shortlist_size > 0:  # how often the full rollout's choice is on the shortlist
            result["shortlist"] = shortlist_recall(agent, test_set)
        if not args.no_intent:
            result["intent"] = command_report(agent, test_set, data.loader("test"))
    result["settings"] = parse_overrides(args.set)
    atomic_write_text(os.path.join(args.run, args.out), json.dumps(result, indent=1, default=str))
    proxy = metrics["proxy"]
    print(f"{args.agent}: epochs {result['epochs']} of {cfg.max_epochs}, {result['train_seconds']} s of training")
    print(
        f"collision {metrics['collision']:.3f}, off-road {metrics['off_road']:.3f}, "
        f"proxy PDMS / EPDMS {proxy['pdms']:.3f} / {proxy['epdms']:.3f}"
    )
    if "world_model" in result:
        print(imagination_markdown(result["world_model"]))
    if "shortlist" in result:
        print("shortlist:", json.dumps(result["shortlist"]))
    for command, row in result.get("intent", {}).items():
        print(
            f"{command}: collisions {row['collision_with']:.2f} (none {row['collision_without']:.2f}), "
            f"compliance {row['compliance_with']:.2f} (none {row['compliance_without']:.2f})"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
