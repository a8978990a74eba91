"""LoRA fine-tuning of the VLM teacher on driving VQA conversations (paper: 5 epochs, lr 2e-4).

The loss is the token-level negative log-likelihood of the answer only: prompt and image tokens carry label
-100.  Only the LoRA parameters of the language model train; the adapter is saved after every epoch and at
the end (``<out>/adapter``), with the losses in ``<out>/train_log.jsonl``.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import random
import time
from contextlib import nullcontext
from dataclasses import dataclass
from typing import Dict, List, Optional, Sequence, Tuple

import torch
from tqdm import tqdm

from cophy_agent.cognition.vlm_inputs import ImageSettings, collate, encode_example, pad_token_id, to_device
from cophy_agent.cognition.vlm_load import DEFAULT_VLM, load_vlm, pick_device
from cophy_agent.cognition.vlm_lora import LLM_PROJECTIONS, LoRASettings, apply_lora, save_adapter
from cophy_agent.cognition.vqa.schema import Conversation
from cophy_agent.io_utils import atomic_write_text


@dataclass
class VLMTrainConfig:
    """Every knob of the fine-tuning; epochs and lr are the paper's, the rest are this project's choices."""

    model: str = DEFAULT_VLM
    epochs: int = 5
    lr: float = 2e-4
    lora_r: int = 16
    lora_alpha: int = 32
    lora_dropout: float = 0.05
    lora_projections: Tuple[str, ...] = LLM_PROJECTIONS
    batch_size: int = 1
    grad_accum: int = 8
    weight_decay: float = 0.0
    warmup_ratio: float = 0.03
    max_grad_norm: float = 1.0
    max_length: int = 4096
    bf16: bool = True
    gradient_checkpointing: bool = True
    crop_to_patches: bool = True
    max_patches: int = 6
    seed: int = 0
    max_steps: Optional[int] = None  # optimiser steps; None = all epochs
    device: str = "auto"

    def __post_init__(self):
        for name in ("epochs", "batch_size", "grad_accum", "max_length", "max_patches"):
            if getattr(self, name) <= 0:
                raise ValueError(f"VLMTrainConfig.{name} must be positive, got {getattr(self, name)}")
        if not self.lr > 0:
            raise ValueError(f"VLMTrainConfig.lr must be positive, got {self.lr}")
        self.lora_projections = tuple(self.lora_projections)

    def lora(self) -> LoRASettings:
        return LoRASettings(self.lora_r, self.lora_alpha, self.lora_dropout, self.lora_projections)

    def images(self) -> ImageSettings:
        return ImageSettings(self.crop_to_patches, self.max_patches)


def _autocast(device: str, enabled: bool):
    return torch.autocast(device_type=device.split(":")[0], dtype=torch.bfloat16) if enabled else nullcontext()


def _float_dtype(model) -> torch.dtype:
    return next(p.dtype for p in model.parameters() if p.is_floating_point())


def prepare_for_training(model, cfg: VLMTrainConfig):
    """bf16 weights and gradient checkpointing as configured, then LoRA on the language model."""
    if cfg.bf16:
        model = model.to(torch.bfloat16)
    if cfg.gradient_checkpointing:
        model.config.use_cache = False
        model.config.get_text_config().use_cache = False
        if hasattr(model, "activation_checkpointing_enable"):  # transformers >= 5.x name
            model.activation_checkpointing_enable({"use_reentrant": False})
        else:
            model.gradient_checkpointing_enable(gradient_checkpointing_kwargs={"use_reentrant": False})
    return apply_lora(model, cfg.lora())


def answer_loss(model, batch: Dict[str, torch.Tensor], bf16: bool = False) -> torch.Tensor:
    """Mean NLL of the answer tokens of ``batch`` (labels -100 elsewhere)."""
    device = next(model.parameters()).device
    batch = to_device(batch, device, _float_dtype(model))
    with _autocast(str(device), bf16):
        return model(**batch).loss


def _examples(conversations: Sequence[Conversation], processor, cfg: VLMTrainConfig):
    for conv in conversations:
        yield encode_example(processor, conv.images, conv.question, conv.answer, cfg.images(), cfg.max_length)


def train_vlm_lora(
    conversations: Sequence[Conversation],
    cfg: VLMTrainConfig,
    out_dir: str,
    model=None,
    processor=None,
    progress: bool = True,
) -> Dict:
    """Fine-tune LoRA adapters on ``conversations``; returns the losses and where the adapter went.

    ``model``/``processor`` default to ``load_vlm(cfg.model)``; pass them to train an already loaded model.
    """
    if not conversations:
        raise ValueError("no conversations to train on (check the VQA sources and the mix)")
    device = pick_device(cfg.device)
    if model is None or processor is None:
        model, processor = load_vlm(cfg.model, "bfloat16" if cfg.bf16 else "float32", device)
    torch.manual_seed(cfg.seed)
    model = prepare_for_training(model.to(device), cfg)
    model.train()
    params = [p for p in model.parameters() if p.requires_grad]
    optimiser = torch.optim.AdamW(params, lr=cfg.lr, weight_decay=cfg.weight_decay)
    steps_per_epoch = math.ceil(len(conversations) / (cfg.batch_size * cfg.grad_accum))
    total_steps = min(cfg.max_steps or steps_per_epoch * cfg.epochs, steps_per_epoch * cfg.epochs)
    warmup = int(cfg.warmup_ratio * total_steps)

    def lr_factor(step: int) -> float:  # linear warm-up, cosine decay to 0
        if step < warmup:
            return (step + 1) / max(1, warmup)
        return 0.5 * (1 + math.cos(math.pi * (step - warmup) / max(1, total_steps - warmup)))

    scheduler = torch.optim.lr_scheduler.LambdaLR(optimiser, lr_factor)
    os.makedirs(out_dir, exist_ok=True)
    atomic_write_text(os.path.join(out_dir, "train_config.json"), json.dumps(dataclasses.asdict(cfg), indent=2))
    log_path = os.path.join(out_dir, "train_log.jsonl")
    adapter_dir = os.path.join(out_dir, "adapter")
    pad = pad_token_id(processor)
    order = list(range(len(conversations)))
    losses: List[float] = []
    step, t0 = 0, time.perf_counter()
    bar = tqdm(total=total_steps, desc="vlm lora", unit="step", disable=not progress)
    with open(log_path, "a") as log:
        for epoch in range(cfg.epochs):
            random.Random(cfg.seed * 1000 + epoch).shuffle(order)
            batches = [order[i : i + cfg.batch_size] for i in range(0, len(order), cfg.batch_size)]
            for start in range(0, len(batches), cfg.grad_accum):
                if step >= total_steps:
                    break
                group = batches[start : start + cfg.grad_accum]
                step_loss = 0.0
                for indices in group:
                    examples = list(_examples([conversations[i] for i in indices], processor, cfg))
                    loss = answer_loss(model, collate(examples, pad), cfg.bf16) / len(group)
                    loss.backward()
                    step_loss += float(loss.detach())
                torch.nn.utils.clip_grad_norm_(params, cfg.max_grad_norm)
                optimiser.step()
                scheduler.step()
                optimiser.zero_grad(set_to_none=True)
                losses.append(step_loss)
                step += 1
                bar.update(1)
                bar.set_postfix(loss=f"{step_loss:.4f}", epoch=epoch)
                log.write(
                    json.dumps({"step": step, "epoch": epoch, "loss": step_loss, "lr": scheduler.get_last_lr()[0]})
                )
                log.write("\n")
                log.flush()
            save_adapter(model, adapter_dir, cfg.model, {"epoch": epoch, "step": step})
            if step >= total_steps:
                break
    bar.close()
    return {
        "adapter": adapter_dir,
        "steps": step,
        "losses": losses,
        "seconds": time.perf_counter() - t0,
        "trainable_parameters": int(sum(p.numel() for p in params)),
        "model": model,
    }
