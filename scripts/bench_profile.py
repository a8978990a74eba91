"""Profiles of the paper-preset CoPhy forward (inference) and of one tiny-preset GRPO step (CPU).

Prints torch.profiler tables (operators by total / self CPU time, and by module via ``record_function``
labels) and, with ``--cprofile``, the Python functions with the largest cumulative time.

    python scripts/bench_profile.py [--what forward grpo] [--batch 1] [--grpo-batch 4] [--rows 25] [--threads 2]
"""

from __future__ import annotations

import argparse
import cProfile
import os
import pstats
import sys
import tempfile

import torch
from torch.profiler import ProfilerActivity, profile, record_function

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

from bench_common import load_line, random_features, random_prototypes, random_targets, random_vocab_file  # noqa: E402

from cophy_agent.config import CoPhyConfig  # noqa: E402
from cophy_agent.model.cophy import CoPhyModel  # noqa: E402


def labelled_forward(model: CoPhyModel, features):
    """CoPhyModel.forward split into ``record_function`` regions, one per module."""
    with record_function("## encoder"):
        bev, status = model.encoder(features)
    with record_function("## BE"):
        c = model.tokenizer(bev)
    encoded = {"bev_tokens": bev, "status_token": status, "ego_status": features["status_feature"]}
    if model.cfg.decoder_lidar_skip:
        with record_function("## decoder LiDAR skip"):
            encoded["bev_skip"] = model.decoder.skip_features(features)
    if model.agent_detector is not None:
        with record_function("## agent detector + forecast"):
            encoded.update(model.agent_detector(features["lidar_feature"]), lidar_feature=features["lidar_feature"])
            model.forecast(encoded)
    with record_function("## current-map decoder"):
        encoded["bev_semantic_map"] = model.decoder(bev, encoded.get("bev_skip"))
    with record_function("## refiner (+TE)"):
        kinematic = model.kinematic_prior(encoded)  # T_kin (B, T, 3) or None, as in plan()
        cands = model.refine(encoded, c, kinematic)
    with record_function("## world model (+TE)"):
        e0 = model.traj_encoder(cands)  # (B, N, d): once, for the WM and the physical score, as in plan()
        maps, egos = model.world_model(bev, e0, c)
    with record_function("## physical score"):
        s_phy = model.physical_head(maps, egos, status, e0, model.kinematic_offset(cands, kinematic))
    with record_function("## cognitive score"):
        s_co = model.cognitive_scorer(cands, c)
    plan = {"candidates": cands, "wm_states": maps, "s_phy": s_phy.softmax(-1), "s_co": s_co}
    with record_function("## selection (+ safety check)"):
        index, _ = model.select(encoded, plan)
    with record_function("## imagined-map decoder (selected)"):
        model.decode_candidates(maps, index, encoded.get("bev_skip"))


def profile_forward(args) -> None:
    cfg = CoPhyConfig.paper()
    model = CoPhyModel(cfg, random_prototypes(cfg)).eval()
    features = random_features(cfg, args.batch)
    with torch.no_grad():
        model(features, decode_imagined=True)  # warm-up
        with profile(activities=[ProfilerActivity.CPU], record_shapes=False) as prof:
            labelled_forward(model, features)
    print(f"== paper forward, batch {args.batch}  [{load_line()}]")
    table = prof.key_averages()
    print(table.table(sort_by="cpu_time_total", row_limit=args.rows, max_name_column_width=60))
    if args.cprofile:
        with torch.no_grad():
            run_cprofile(lambda: model(features, decode_imagined=True), args.rows)


def grpo_agent(batch: int):
    """A tiny-preset CoPhyAgent in the RL stage (from a freshly initialised IL state dict) and its inputs."""
    from cophy_agent.agent import CoPhyAgent

    cfg = CoPhyConfig.tiny(vocab_path=random_vocab_file(CoPhyConfig.tiny()))
    il = CoPhyAgent(cfg)
    ckpt = os.path.join(tempfile.mkdtemp(prefix="cophy_bench_"), "il.ckpt")
    torch.save({"state_dict": {f"agent.{k}": v for k, v in il.state_dict().items()}}, ckpt)
    agent = CoPhyAgent(cfg.replace(stage="rl", rl_init_checkpoint=ckpt, vocab_path=""))
    agent.train()
    return agent, random_features(cfg, batch), random_targets(cfg, batch)


def grpo_step(agent, optimizer, features, targets) -> None:
    predictions = agent.forward(features)
    loss = agent.compute_loss(features, targets, predictions)
    optimizer.zero_grad()
    loss.backward()
    optimizer.step()


def profile_grpo(args) -> None:
    agent, features, targets = grpo_agent(args.grpo_batch)
    optimizer = agent.get_optimizers()["optimizer"]
    for _ in range(2):  # warm-up; fills the E-batch FIFO
        grpo_step(agent, optimizer, features, targets)
    with profile(activities=[ProfilerActivity.CPU]) as prof:
        grpo_step(agent, optimizer, features, targets)
    print(f"== tiny GRPO step, batch {args.grpo_batch}, G={agent.config.rl_group_size}  [{load_line()}]")
    print(prof.key_averages().table(sort_by="cpu_time_total", row_limit=args.rows, max_name_column_width=60))
    if args.cprofile:
        run_cprofile(lambda: grpo_step(agent, optimizer, features, targets), args.rows)


def run_cprofile(fn, rows: int) -> None:
    prof = cProfile.Profile()
    prof.enable()
    fn()
    prof.disable()
    stats = pstats.Stats(prof)
    stats.sort_stats("cumulative").print_stats(rows)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--what", nargs="+", default=["forward", "grpo"], choices=["forward", "grpo"])
    parser.add_argument("--batch", type=int, default=1, help="paper forward batch")
    parser.add_argument("--grpo-batch", type=int, default=4, help="tiny GRPO batch")
    parser.add_argument("--rows", type=int, default=25)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--cprofile", action="store_true")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    print(f"torch {torch.__version__}, {args.threads} CPU threads")
    if "forward" in args.what:
        profile_forward(args)
    if "grpo" in args.what:
        profile_grpo(args)


if __name__ == "__main__":
    main()
