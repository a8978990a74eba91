"""GRPO from a finished CoPhy IL run, measured as `cophy demo` measures it: the ground-truth raster reward (R_phy and
the raster PDMS on ground-truth maps), the proxy PDMS / EPDMS and collision / off-road of the test split, before
(the IL checkpoint) and after the RL stage.

    python scripts/measure_foresight.py W IL_RUN                   # the IL run first (or any run folder of it)
    python scripts/measure_grpo.py W IL_RUN RL_RUN                 # cophy demo's RL settings (DEMO_RL)
    python scripts/measure_grpo.py W IL_RUN RL_RUN --set rl_lr=1e-3 rl_max_epochs=4
    python scripts/measure_grpo.py W IL_RUN RL_RUN --set rl_reward_maps=log     # rewards on the logged maps
    python scripts/measure_grpo.py W IL_RUN RL_RUN --agreement-only              # the signal, no training

The IL run's config is read from its checkpoint, so ``--set`` changes only the RL stage.  Before training, the
signal GRPO would follow is measured on the test split (``eval.rewards_eval.group_agreement``: groups sampled
as the RL stage samples them, imagined vs ground-truth rewards within each group) and what is within reach
(``grpo_room``: the ground-truth reward of the plan, the logged expert, the best candidate and the best sample
of a group around the plan).  Writes RL_RUN/result.json
(the epochs the RL stage finished beside its figures) and prints the deltas.
"""

from __future__ import annotations

import argparse
import json
import os
import sys

os.environ.setdefault("HF_HUB_OFFLINE", "1")

import torch  # noqa: E402

from cophy_agent.cli_common import parse_overrides  # noqa: E402
from cophy_agent.data.dataset import cached_dataset  # noqa: E402
from cophy_agent.demo import DEMO_RL  # noqa: E402
from cophy_agent.eval.rewards_eval import group_agreement, grpo_room  # noqa: E402
from cophy_agent.io_utils import atomic_write_text  # noqa: E402
from cophy_agent.synthetic.storage import SyntheticDataset  # noqa: E402
from cophy_agent.training.pipeline import evaluate_agent, load_trained_agent, prepare, train_planner  # noqa: E402


def summary(metrics) -> dict:
    """The figures GRPO is judged by, from ``evaluate_agent``'s result."""
    reward = metrics["gt_reward"]
    return {
        "gt_phy": reward["phy"],
        "gt_raster_pdms": reward["pdms"],
        **{f"gt_{k}": reward[k] for k in ("nc", "dac", "ep", "ttc", "comf")},
        "proxy_pdms": metrics["proxy"]["pdms"],
        "proxy_epdms": metrics["proxy"]["epdms"],
        "collision": metrics["collision"],
        "off_road": metrics["off_road"],
    }


def print_agreement(agreement) -> None:
    """One line per reward term of ``group_agreement``."""
    print(f"group signal at the IL checkpoint ({agreement['groups']} test groups): imagined vs ground truth")
    print(f"{'term':8s} {'spearman':>9s} {'same best':>9s} {'GT gain':>8s} {'best':>8s} {'std im':>7s} {'std GT':>7s}")
    for key, row in agreement.items():
        if isinstance(row, dict):
            print(
                f"{key:8s} {row['spearman']:9.3f} {row['same_best']:9.3f} {row['gt_gain_imagined']:+8.4f} "
                f"{row['gt_gain_ground_truth']:+8.4f} {row['std_imagined']:7.4f} {row['std_ground_truth']:7.4f}"
            )


def print_room(room) -> None:
    """The ground-truth reward within reach (``eval.rewards_eval.grpo_room``), one row per plan."""
    keys = ("phy", "nc", "dac", "ep", "ttc", "comf")
    print("ground-truth reward within reach (test split): " + "  ".join(f"{k:>6s}" for k in keys))
    for name, terms in room.items():
        print(f"  {name:14s} " + "  ".join(f"{terms[k]:6.3f}" for k in keys))


def main(argv=None) -> int:
    p = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0], formatter_class=argparse.ArgumentDefaultsHelpFormatter
    )
    p.add_argument("world", help="a dataset folder written by `cophy synth --out`")
    p.add_argument("il_run", help="a finished CoPhy IL run folder (checkpoints/last.ckpt)")
    p.add_argument("rl_run", help="the RL run folder (checkpoints, result.json)")
    p.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE", help="RL-stage overrides (rl_lr=1e-3 ...)")
    p.add_argument("--threads", type=int, default=2, help="torch threads")
    p.add_argument("--seed", type=int, default=0, help="the RL stage's seed")
    p.add_argument("--agreement-only", action="store_true", help="measure the group signal, do not train")
    args = p.parse_args(argv)
    torch.set_num_threads(args.threads)
    checkpoint = os.path.join(args.il_run, "checkpoints", "last.ckpt")
    il_agent = load_trained_agent(checkpoint)
    cfg = il_agent.config.replace(stage="il", rl_init_checkpoint="")
    data = SyntheticDataset(args.world)
    prepared = prepare(data, cfg, ["train", "val", "test"], progress=False)
    rl_values = {**DEMO_RL, **parse_overrides(args.set)}
    rl_cfg = cfg.replace(stage="rl", rl_init_checkpoint=checkpoint, **rl_values)
    test_set = cached_dataset(il_agent, prepared["cache_dir"], data.tokens("test"), in_memory=True)
    agreement = group_agreement(il_agent, test_set, rl_cfg)
    print_agreement(agreement)
    room = grpo_room(il_agent, test_set, rl_cfg)
    print_room(room)
    os.makedirs(args.rl_run, exist_ok=True)
    if args.agreement_only:
        signal = {"rl": rl_values, "agreement": agreement, "room": room}
        atomic_write_text(os.path.join(args.rl_run, "agreement.json"), json.dumps(signal, indent=1))
        return 0
    info = train_planner("cophy", data, rl_cfg, args.rl_run, prepared, seed=args.seed, progress=False)
    before = summary(evaluate_agent(il_agent, data, "test", prepared["cache_dir"]))
    after = summary(evaluate_agent(info["agent"], data, "test", prepared["cache_dir"]))
    result = {
        "rl": rl_values,
        "epochs": info.get("epochs"),
        "max_epochs": rl_cfg.rl_max_epochs,
        "train_seconds": info.get("train_seconds"),
        "group_agreement": agreement,
        "room": room,
        "il": before,
        "rl_after": after,
        "delta": {k: after[k] - before[k] for k in before},
    }
    atomic_write_text(os.path.join(args.rl_run, "result.json"), json.dumps(result, indent=1, default=str))
    print(f"RL {rl_values}: epochs {result['epochs']} of {rl_cfg.rl_max_epochs}, {result['train_seconds']} s")
    for key in before:
        print(f"{key:16s} {before[key]:.4f} -> {after[key]:.4f} ({result['delta'][key]:+.4f})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
