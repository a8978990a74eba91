"""Inference latency on the CPU: CoPhy vs the TransFuser-style baseline with the same encoder, side by side.

For each preset (paper, tiny), batch size and thread count, times the full VLM-free forward of CoPhy (with the
selected candidate's imagined maps decoded) and of the TransFuser-style planner (the model of
``cophy_agent.baseline_agents.TransFuserStyleAgent``: the same encoder, direct regression) in one table, and with
``--breakdown`` CoPhy module by module (encoder, BE, refiner, pre-score, world model, physical score, cognitive
score, decoders).  The machine's
load (``uptime``) is printed beside each table: on a shared machine only the side-by-side ratios carry over.

    python scripts/bench_latency.py [--presets paper tiny] [--batches 1 8] [--threads 1 2] [--wm-candidates 0 32]

CoPhy is timed once per ``--wm-candidates`` (0: every candidate rolled out, the model before the shortlist),
and NAVSIM's own ``TransfuserModel`` beside them where NAVSIM is importable.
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
from cophy_agent.model.cophy import CoPhyModel, gather_candidates
from cophy_agent.model.selection import spread_over_candidates

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

from bench_common import load_line, navsim_transfuser, random_features, random_prototypes, timed  # noqa: E402


def stages(model: CoPhyModel, features: Dict[str, torch.Tensor]) -> Dict:
    """The inputs and outputs of every module of one VLM-free CoPhy forward, computed as ``plan()`` does
    (tests/test_benchmarks.py checks that the scores equal plan()'s), with the shortlist where ``wm_candidates``
    asks for one."""
    encoded = model.encode(features)  # B0, status token, c_hat, current map (and the decoder's skip)
    enc_bev, enc_status, c = encoded["bev_tokens"], encoded["status_token"], encoded["cognitive_vector"]
    kinematic = model.kinematic_prior(encoded)  # T_kin (B, T, 3) or None
    cands = model.refine(encoded, c, kinematic)  # (B, N, T, 3)
    e0 = model.traj_encoder(cands)  # (B, N, d): shared by the WM and the physical score, as in plan()
    offset = model.kinematic_offset(cands, kinematic)  # (B, N, T, 3) or None
    s_co = model.cognitive_scorer(cands, c)  # (B, N)
    rolled = None
    if model.pre_score is not None:  # the shortlist: only its R candidates are rolled out and scored
        _, rolled = model.make_shortlist(encoded, e0, offset, s_co)  # (B, R)
        e0, offset = gather_candidates(e0, rolled), gather_candidates(offset, rolled)
    maps, egos = model.world_model(enc_bev, e0, c)  # (B, R, K, L, d), (B, R, K, d); R = N without a shortlist
    s_phy_logits = model.physical_head(maps, egos, enc_status, e0, offset)  # (B, R)
    if rolled is not None:
        s_phy_logits = spread_over_candidates(s_phy_logits, rolled, cands.shape[1])  # (B, N)
    plan = {"candidates": cands, "wm_states": maps, "s_phy": s_phy_logits.softmax(-1), "s_co": s_co}
    if rolled is not None:
        plan["rolled"] = rolled
    order = model.selection_order(plan)  # (B, N)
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
        "plan": plan,
        "s_phy_logits": s_phy_logits,
        "s_co": s_co,
        "index": index,
        "top": top,
    }


def breakdown(model: CoPhyModel, features: Dict[str, torch.Tensor], repeats: int) -> Dict[str, float]:
    """Seconds per module of one CoPhy forward (each stage timed on the previous stage's cached outputs)."""
    st = stages(model, features)
    bev, c, encoded, maps, plan = st["enc_bev"], st["c"], st["encoded"], st["maps"], st["plan"]
    skip = encoded.get("bev_skip")
    out = {
        "encoder": timed(lambda: model.encoder(features), repeats),
        "BE": timed(lambda: model.tokenizer(bev), repeats),
        "refiner (+TE)": timed(lambda: model.refine(encoded, c, model.kinematic_prior(encoded)), repeats),
    }
    if model.pre_score is not None:
        full_e0 = model.traj_encoder(st["cands"])  # (B, N, d): the pre-score reads every candidate
        offset = model.kinematic_offset(st["cands"], model.kinematic_prior(encoded))  # (B, N, T, 3) or None
        out["pre-score"] = timed(lambda: model.pre_score(full_e0, st["enc_status"], bev, offset), repeats)
    rolled_e0 = st["e0"]  # (B, R, d): the rolled-out candidates' (all N without a shortlist)
    out["world model"] = timed(lambda: model.world_model(bev, rolled_e0, c), repeats)
    out["physical score"] = timed(
        lambda: model.physical_head(maps, st["egos"], st["enc_status"], st["e0"], st["offset"]), repeats
    )
    out["cognitive score"] = timed(lambda: model.cognitive_scorer(st["cands"], c), repeats)
    out["current-map decoder"] = timed(lambda: model.decoder(bev, skip), repeats)
    slots = model.slots(plan, st["index"])
    out["imagined-map decoder (selected)"] = timed(lambda: model.decode_candidates(maps, slots, skip), repeats)
    if skip is not None:
        out["decoder LiDAR skip"] = timed(lambda: model.decoder.skip_features(features), repeats)
    if model.cfg.safety_top_k > 0:
        out[f"safety check (top {st['top'].shape[1]})"] = timed(
            lambda: model.imagined_hazard(encoded, plan, st["top"]), repeats
        )
    return out


def navsim_forward(b: int):
    """NAVSIM's own ``TransfuserModel`` forward at batch ``b`` as a callable (``bench_common.navsim_transfuser``);
    None where NAVSIM is not importable."""
    built = navsim_transfuser(b)
    if built is None:
        return None
    model, _, features = built
    return partial(model.eval(), features)


def planners(preset: str, shortlists) -> Dict[str, torch.nn.Module]:
    """The TransFuser-style baseline and CoPhy once per shortlist size (0: every candidate rolled out, the model
    before ``wm_candidates``), all of one preset, in eval mode."""
    cfg = CoPhyConfig.preset(preset)
    out = {"TransFuser-style baseline": TransFuserStyleAgent(cfg).model.eval()}
    for r in shortlists:
        variant = cfg.with_shortlist(r)
        name = f"CoPhy, all {cfg.num_prototypes} rolled out" if r == 0 else f"CoPhy, shortlist of {r}"
        out[name] = CoPhyModel(variant, random_prototypes(variant)).eval()
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--presets", nargs="+", default=["paper"], help="model presets (paper, tiny)")
    parser.add_argument("--batches", nargs="+", type=int, default=[1, 8], help="scenes per forward")
    parser.add_argument("--threads", nargs="+", type=int, default=[1, 2], help="torch CPU threads")
    parser.add_argument("--repeats", type=int, default=3, help="timed runs per cell (the median is shown)")
    parser.add_argument(
        "--wm-candidates",
        nargs="+",
        type=int,
        default=[0, 32],
        help="CoPhy's shortlist sizes timed side by side (0: all N rolled out, the settings before the shortlist)",
    )
    parser.add_argument("--breakdown", action="store_true", help="also time every CoPhy module (first cell only)")
    args = parser.parse_args()
    print(f"torch {torch.__version__}, median of {args.repeats} runs after a warm-up, imagined maps decoded\n")
    for preset in args.presets:
        models = planners(preset, args.wm_candidates)
        cfg = CoPhyConfig.preset(preset)
        cells = [(b, t) for b in args.batches for t in args.threads]
        rows: Dict[str, list] = {name: [] for name in models}
        navsim_row = []
        for b, threads in cells:
            torch.set_num_threads(threads)
            features = random_features(cfg, b)
            with torch.no_grad():
                for name, model in models.items():
                    call = (
                        partial(model, features, decode_imagined=True)
                        if isinstance(model, CoPhyModel)
                        else partial(model, features)
                    )
                    rows[name].append(timed(call, args.repeats))
                navsim = navsim_forward(b)
                navsim_row.append(timed(navsim, args.repeats) if navsim is not None else float("nan"))
        if any(v == v for v in navsim_row):
            rows["NAVSIM TransfuserModel"] = navsim_row
        base = rows["TransFuser-style baseline"]
        print(f"== preset {preset}, N={cfg.num_prototypes}, K={cfg.wm_steps}  [{load_line()}]")
        print("| ms per forward | " + " | ".join(f"b{b}, {t} thr" for b, t in cells) + " |")
        print("|---" * (len(cells) + 1) + "|")
        for name, times in rows.items():
            print(f"| {name} | " + " | ".join(f"{x * 1e3:.1f}" for x in times) + " |")
        for name, times in rows.items():
            if name.startswith("CoPhy"):
                print(f"| ratio {name} / baseline | " + " | ".join(f"{x / y:.2f}x" for x, y in zip(times, base)) + " |")
        for name, model in models.items():
            print(f"params {name}: {sum(p.numel() for p in model.parameters()) / 1e6:.2f} M")
        if args.breakdown:
            b, threads = cells[0]
            torch.set_num_threads(threads)
            features = random_features(cfg, b)
            for name, model in models.items():
                if isinstance(model, CoPhyModel):
                    with torch.no_grad():
                        parts = breakdown(model, features, args.repeats)
                    total = rows[name][0]
                    print(f"\n{name}, batch {b}, {threads} threads: modules")
                    for part, sec in parts.items():
                        print(f"  {part:38s} {sec * 1e3:9.1f} ms  {sec / total * 100:5.1f} %")
                    print(f"  {'sum of the modules':38s} {sum(parts.values()) * 1e3:9.1f} ms")
        print(f"[{load_line()}]\n")


if __name__ == "__main__":
    main()
