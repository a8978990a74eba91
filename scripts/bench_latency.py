"""Inference latency on the CPU: CoPhy vs the TransFuser-style baseline with the same encoder, side by side.

For each preset (paper, tiny) and batch size, times the full VLM-free forward of CoPhy (with and without
decoding the selected candidate's imagined maps) and of the TransFuser-style planner (the model of
``cophy_agent.baseline_agents.TransFuserStyleAgent``: the same encoder, direct regression), and breaks CoPhy
down by module (encoder, BE, refiner, world model, physical score, cognitive score, decoders).  The machine's
load (``uptime``) is printed beside each table: on a shared machine only the side-by-side ratios carry over.

    python scripts/bench_latency.py [--presets paper tiny] [--batches 1 8] [--repeats 3] [--threads 2]
"""

from __future__ import annotations

import argparse
import os
import sys
from functools import partial
from typing import Dict

import torch

from cophy_agent.baseline_agents import TransFuserStyleAgent
from cophy_agent.config import CoPhyConfig
from cophy_agent.model.cophy import CoPhyModel

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

from bench_common import load_line, random_features, random_prototypes, timed  # noqa: E402


def stages(model: CoPhyModel, features: Dict[str, torch.Tensor]) -> Dict:
    """The inputs and outputs of every module of one VLM-free CoPhy forward, computed as ``plan()`` does
    (tests/test_benchmarks.py checks that the scores equal plan()'s)."""
    encoded = model.encode(features)  # B0, status token, c_hat, current map (and the decoder's skip)
    enc_bev, enc_status, c = encoded["bev_tokens"], encoded["status_token"], encoded["cognitive_vector"]
    kinematic = model.kinematic_prior(encoded)  # T_kin (B, T, 3) or None
    cands = model.refine(encoded, c, kinematic)  # (B, N, T, 3)
    e0 = model.traj_encoder(cands)  # (B, N, d): shared by the WM and the physical score, as in plan()
    maps, egos = model.world_model(enc_bev, e0, c)  # (B, N, K, L, d), (B, N, K, d)
    offset = model.kinematic_offset(cands, kinematic)  # (B, N, T, 3) or None
    s_phy_logits = model.physical_head(maps, egos, enc_status, e0, offset)  # (B, N)
    s_co = model.cognitive_scorer(cands, c)  # (B, N)
    order = model.selection_order({"s_phy": s_phy_logits.softmax(-1), "s_co": s_co})  # (B, N)
    index = order.argmax(dim=1)  # (B,): the selection without the safety check
    k = min(model.cfg.safety_top_k, order.shape[1])
    top = order.topk(k, dim=1).indices if k > 0 else None  # (B, k): the safety check's candidates
    return {
        "enc_bev": enc_bev,
        "enc_status": enc_status,
        "c": c,
        "encoded": encoded,
        "cands": cands,
        "e0": e0,
        "maps": maps,
        "egos": egos,
        "offset": offset,
        "s_phy_logits": s_phy_logits,
        "s_co": s_co,
        "index": index,
        "top": top,
    }


def breakdown(model: CoPhyModel, features: Dict[str, torch.Tensor], repeats: int) -> Dict[str, float]:
    """Seconds per module of one CoPhy forward (each stage timed on the previous stage's cached outputs)."""
    st = stages(model, features)
    bev, c, encoded, maps = st["enc_bev"], st["c"], st["encoded"], st["maps"]
    skip = encoded.get("bev_skip")
    out = {
        "encoder": timed(lambda: model.encoder(features), repeats),
        "BE": timed(lambda: model.tokenizer(bev), repeats),
        "refiner (+TE)": timed(lambda: model.refine(encoded, c, model.kinematic_prior(encoded)), repeats),
        "world model (+TE)": timed(lambda: model.world_model(bev, model.traj_encoder(st["cands"]), c), repeats),
        "physical score": timed(
            lambda: model.physical_head(maps, st["egos"], st["enc_status"], st["e0"], st["offset"]), repeats
        ),
        "cognitive score": timed(lambda: model.cognitive_scorer(st["cands"], c), repeats),
        "current-map decoder": timed(lambda: model.decoder(bev, skip), repeats),
        "imagined-map decoder (selected)": timed(lambda: model.decode_candidates(maps, st["index"], skip), repeats),
    }
    if skip is not None:
        out["decoder LiDAR skip"] = timed(lambda: model.decoder.skip_features(features), repeats)
    if model.cfg.safety_top_k > 0:
        plan = {"candidates": st["cands"], "wm_states": maps}
        out[f"safety check (top {st['top'].shape[1]})"] = timed(
            lambda: model.imagined_hazard(encoded, plan, st["top"]), repeats
        )
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--presets", nargs="+", default=["paper", "tiny"])
    parser.add_argument("--batches", nargs="+", type=int, default=[1, 8])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--threads", type=int, default=2)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    print(f"torch {torch.__version__}, {args.threads} CPU threads, median of {args.repeats} runs\n")
    for preset in args.presets:
        cfg = CoPhyConfig.preset(preset)
        cophy = CoPhyModel(cfg, random_prototypes(cfg)).eval()
        baseline = TransFuserStyleAgent(cfg).model.eval()  # the baseline agent's network
        for b in args.batches:
            features = random_features(cfg, b)
            with torch.no_grad():
                full = timed(partial(cophy, features, decode_imagined=True), args.repeats)
                bare = timed(partial(cophy, features, decode_imagined=False), args.repeats)
                tf = timed(partial(baseline, features), args.repeats)
                parts = breakdown(cophy, features, args.repeats)
            n_cophy = sum(p.numel() for p in cophy.parameters()) / 1e6
            n_tf = sum(p.numel() for p in baseline.parameters()) / 1e6
            print(f"== preset {preset}, batch {b}, N={cfg.num_prototypes}, K={cfg.wm_steps}  [{load_line()}]")
            print(f"{'TransFuser-style baseline':40s} {tf * 1e3:9.1f} ms   ({n_tf:.2f} M params)")
            print(f"{'CoPhy (no imagined-map decoding)':40s} {bare * 1e3:9.1f} ms   ({n_cophy:.2f} M params)")
            print(f"{'CoPhy (with imagined maps)':40s} {full * 1e3:9.1f} ms")
            print(f"{'ratio CoPhy / TransFuser-style':40s} {full / tf:9.2f} x")
            print(f"{'per scene (CoPhy with imagined maps)':40s} {full / b * 1e3:9.1f} ms")
            for name, sec in parts.items():
                print(f"  {name:38s} {sec * 1e3:9.1f} ms  {sec / full * 100:5.1f} %")
            print(f"  {'sum of the modules':38s} {sum(parts.values()) * 1e3:9.1f} ms")
            print()


if __name__ == "__main__":
    main()
