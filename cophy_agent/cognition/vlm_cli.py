"""The ``cophy vlm-train`` and ``cophy priors`` verbs (parsers and commands; cli.py only registers them)."""

from __future__ import annotations

import json
import os
from typing import Dict, List, Sequence


def _pairs(values: Sequence[str], flag: str, cast=str) -> Dict[str, object]:
    """``NAME=VALUE`` flags -> {name: cast(value)}."""
    out = {}
    for item in values or []:
        if "=" not in item:
            raise ValueError(f"{flag} expects NAME=VALUE (e.g. drivelm=...), got {item!r}")
        name, value = item.split("=", 1)
        if name in out:
            raise ValueError(f"{flag} names {name!r} twice; give each source once")
        try:
            out[name] = cast(value)
        except ValueError:
            raise ValueError(f"{flag} {name}: {value!r} is not a valid {cast.__name__}") from None
    return out


def mix_config_from_args(args):
    from cophy_agent.cognition.vqa import MixConfig, SourceSpec

    paths = _pairs(args.source, "--source")
    roots = _pairs(args.image_root, "--image-root")
    weights = _pairs(args.weight, "--weight", float)
    caps = _pairs(args.max_samples, "--max-samples", int)
    unknown = (set(roots) | set(weights) | set(caps)) - set(paths)
    if unknown:
        raise ValueError(f"--image-root/--weight/--max-samples name sources without --source: {sorted(unknown)}")
    specs = [
        SourceSpec(name, path, roots.get(name), weights.get(name, 1.0), caps.get(name)) for name, path in paths.items()
    ]
    return MixConfig(specs, seed=args.mix_seed, total=args.total)


def cmd_vlm_train(args) -> int:
    from cophy_agent.cognition.vlm_train import VLMTrainConfig, train_vlm_lora
    from cophy_agent.cognition.vqa import mix_sources, write_jsonl

    mix = mix_config_from_args(args)
    cfg = VLMTrainConfig(
        model=args.model,
        epochs=args.epochs,
        lr=args.lr,
        lora_r=args.lora_r,
        lora_alpha=args.lora_alpha,
        batch_size=args.batch_size,
        grad_accum=args.grad_accum,
        max_length=args.max_length,
        bf16=not args.no_bf16,
        gradient_checkpointing=not args.no_gradient_checkpointing,
        crop_to_patches=not args.no_tiles,
        max_patches=args.max_patches,
        seed=args.seed,
        max_steps=args.max_steps,
        device=args.device,
    )
    conversations = mix_sources(mix)
    os.makedirs(args.out, exist_ok=True)
    write_jsonl(os.path.join(args.out, "mix.jsonl"), conversations)
    info = train_vlm_lora(conversations, cfg, args.out, progress=not args.quiet)
    info.pop("model")
    losses = info.pop("losses")
    info.update(conversations=len(conversations), first_loss=losses[0], last_loss=losses[-1])
    print(json.dumps(info, indent=2))
    return 0


def add_vlm_train_parser(sub) -> None:
    from cophy_agent.cognition.vlm_load import DEFAULT_VLM
    from cophy_agent.cognition.vqa.mixing import SOURCES

    p = sub.add_parser("vlm-train", help="LoRA fine-tuning of the VLM teacher (InternVL3) on driving VQA")
    p.add_argument(
        "--source",
        action="append",
        required=True,
        metavar="NAME=PATH",
        help=f"a VQA annotation file; NAME one of {', '.join(SOURCES)} (repeatable)",
    )
    p.add_argument("--image-root", action="append", metavar="NAME=DIR", help="image folder of a source")
    p.add_argument("--weight", action="append", metavar="NAME=W", help="copies of a source in the mix (default 1)")
    p.add_argument("--max-samples", action="append", metavar="NAME=N", help="cap a source before weighting")
    p.add_argument("--total", type=int, default=None, help="cap the mixed set")
    p.add_argument("--mix-seed", type=int, default=0, help="seed of the mix's sampling and order")
    p.add_argument("--model", default=DEFAULT_VLM, help="hub id or local folder of an InternVL (-hf) model")
    p.add_argument("--out", required=True, help="run folder: adapter/, mix.jsonl, train_config.json, train_log.jsonl")
    p.add_argument("--epochs", type=int, default=5, help="passes over the mix (paper: 5)")
    p.add_argument("--lr", type=float, default=2e-4, help="AdamW learning rate of the LoRA weights")
    p.add_argument("--lora-r", type=int, default=16, help="LoRA rank")
    p.add_argument("--lora-alpha", type=int, default=32, help="LoRA alpha (scale alpha / r)")
    p.add_argument("--batch-size", type=int, default=1, help="samples per forward pass")
    p.add_argument("--grad-accum", type=int, default=8, help="forward passes per optimiser step")
    p.add_argument("--max-length", type=int, default=4096, help="tokens per sample (longer ones are refused)")
    p.add_argument("--max-patches", type=int, default=6, help="image tiles per image (InternVL dynamic tiling)")
    p.add_argument("--no-tiles", action="store_true", help="one tile per image (no dynamic tiling)")
    p.add_argument("--no-bf16", action="store_true", help="train in float32")
    p.add_argument("--no-gradient-checkpointing", action="store_true", help="faster, more memory")
    p.add_argument("--max-steps", type=int, default=None, help="stop after this many optimiser steps")
    p.add_argument("--seed", type=int, default=0, help="training seed")
    p.add_argument("--device", default="auto", help="cuda, cpu or auto")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    p.set_defaults(func=cmd_vlm_train)


def _prior_out(args, data_root: str) -> str:
    if args.out:
        return args.out
    # vlm_<encoder> / template_<encoder>: a store says whose captions it embeds
    name = args.text_encoder if args.teacher == "synthetic" else f"{args.teacher}_{args.text_encoder}"
    return os.path.join(data_root, "priors", name)


def cmd_priors(args) -> int:
    from cophy_agent.cognition.captions import (
        FRONT_CAMERAS,
        SyntheticTeacher,
        TemplateTeacher,
        build_store_from_captions,
        generate_captions,
        load_vlm_captioner,
        navsim_source,
        parse_shard,
        read_captions,
        synthetic_source,
    )
    from cophy_agent.synthetic.storage import SyntheticDataset

    shard = parse_shard(args.shard)
    if (args.data is None) == (args.navsim_split is None):
        raise SystemExit("cophy priors: give exactly one of --data DIR (synthetic dataset) or --navsim-split NAME")
    if args.navsim_split is not None:
        if args.teacher == "synthetic":
            raise SystemExit(
                "cophy priors: --teacher synthetic reads the synthetic world's descriptions; on NAVSIM data use "
                "--teacher vlm (the paper's) or --teacher template (plumbing checks, not a VLM)"
            )
        root = args.navsim_root or os.environ.get("NAVSIM_EXP_ROOT", "")
        if not root and not (args.captions_dir and (args.out or args.no_store)):
            raise SystemExit("cophy priors: set NAVSIM_EXP_ROOT (or --navsim-root) for the captions and the store")
        splits: List[str] = [args.navsim_split]
        cameras = () if args.teacher == "template" else FRONT_CAMERAS  # the template reads the ego status only
        from cophy_agent.cli_common import navsim_scene_overrides

        overrides = navsim_scene_overrides(args.navsim_split, args.navsim_logs, args.navsim_override, "cophy priors")
        source = navsim_source(args.navsim_split, args.navsim_logs, overrides, cameras)
        data_root = os.path.join(root, f"cophy_{args.navsim_split}")
    else:
        data = SyntheticDataset(args.data)
        splits = args.split or data.splits
        source = synthetic_source(data, splits)
        data_root = args.data
    captions_dir = args.captions_dir or os.path.join(data_root, "captions", args.teacher)
    if args.teacher == "synthetic":
        teacher = SyntheticTeacher()
    elif args.teacher == "template":
        teacher = TemplateTeacher()
    else:
        teacher = load_vlm_captioner(
            args.model,
            args.adapter,
            dtype=args.dtype,
            device=args.device,
            max_new_tokens=args.max_new_tokens,
            crop_to_patches=not args.no_tiles,
            max_patches=args.max_patches,
        )
    stats = generate_captions(source, teacher, captions_dir, shard, progress=not args.quiet, limit=args.limit)
    done = read_captions(captions_dir)
    missing = [t for t in source.tokens if t not in done]
    summary = {"teacher": teacher.teacher_id, "splits": splits, **stats, "tokens": len(source.tokens)}
    summary["missing_in_all_shards"] = len(missing)
    if not missing and not args.no_store:
        from cophy_agent.cognition.text_encoder import build_text_encoder

        encoder = build_text_encoder(args.text_encoder, args.text_encoder_path, args.clip_model)
        out = _prior_out(args, data_root)
        store = build_store_from_captions(captions_dir, source.tokens, encoder, out)
        summary.update(store=out, store_tokens=len(store), encoder=store.encoder_id, dim=store.dim)
    print(json.dumps(summary, indent=2))
    return 0


def add_priors_parser(sub) -> None:
    from cophy_agent.cognition.vlm_load import DEFAULT_VLM

    p = sub.add_parser("priors", help="captions of every token by a teacher, then their embeddings (prior store)")
    p.add_argument("--data", help="synthetic dataset folder from `cophy synth`")
    p.add_argument("--split", action="append", help="the synthetic dataset's split(s) to caption (default: all)")
    from cophy_agent.cli_common import add_scene_arguments

    add_scene_arguments(
        p,
        "the tokens to caption (instead of --data; captions and store under $NAVSIM_EXP_ROOT/cophy_<split>/ unless "
        "--captions-dir / --out say otherwise)",
        logs_default="all",
    )
    p.add_argument("--navsim-root", default="", help="default: $NAVSIM_EXP_ROOT (with --navsim-split)")
    p.add_argument(
        "--teacher",
        default="synthetic",
        choices=["synthetic", "vlm", "template"],
        help="synthetic: the world's ground-truth descriptions; vlm: the paper's teacher; template: a sentence from "
        "the driving command and ego status, to check the plumbing (not a VLM)",
    )
    p.add_argument("--model", default=DEFAULT_VLM, help="VLM hub id or local folder (--teacher vlm)")
    p.add_argument("--adapter", default="", help="LoRA adapter folder from `cophy vlm-train` (RUN/adapter)")
    p.add_argument("--dtype", default="bfloat16", choices=["bfloat16", "float16", "float32"], help="VLM weights' dtype")
    p.add_argument("--device", default="auto", help="cuda, cpu or auto (--teacher vlm)")
    p.add_argument("--max-new-tokens", type=int, default=160, help="caption length bound (--teacher vlm)")
    p.add_argument("--max-patches", type=int, default=6, help="image tiles per camera (InternVL dynamic tiling)")
    p.add_argument("--no-tiles", action="store_true", help="one tile per camera")
    p.add_argument("--shard", default="0/1", help="caption only shard i of n (stable token hash)")
    p.add_argument("--limit", type=int, default=None, help="caption at most this many new tokens in this run")
    p.add_argument("--captions-dir", default=None, help="default: DATA/captions/<teacher>")
    p.add_argument("--out", default=None, help="prior store (default: DATA/priors/<encoder> or <teacher>_<encoder>)")
    p.add_argument("--no-store", action="store_true", help="only write captions (e.g. on shard workers)")
    p.add_argument(
        "--text-encoder", default="minilm", choices=["minilm", "clip"], help="encoder of the captions into C"
    )
    p.add_argument("--text-encoder-path", default="", help="local weights of the text encoder")
    p.add_argument("--clip-model", default="ViT-L-14", help="open_clip model name (--text-encoder clip)")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    p.set_defaults(func=cmd_priors)
