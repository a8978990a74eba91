"""LoRA on the VLM's language model only (attention and MLP projections); the vision tower stays frozen."""

from __future__ import annotations

import json
import os
from dataclasses import asdict, dataclass
from typing import List, Optional, Sequence, Tuple

from cophy_agent.io_utils import read_json

LLM_PROJECTIONS = ("q_proj", "k_proj", "v_proj", "o_proj", "gate_proj", "up_proj", "down_proj")
META = "cophy_vlm.json"


@dataclass
class LoRASettings:
    """Rank, scale, dropout and which projections of the language model's blocks get adapters."""

    r: int = 16
    alpha: int = 32
    dropout: float = 0.05
    projections: Tuple[str, ...] = LLM_PROJECTIONS

    def __post_init__(self):
        if self.r <= 0:
            raise ValueError(f"LoRA rank r must be positive, got {self.r}")
        unknown = set(self.projections) - set(LLM_PROJECTIONS)
        if unknown or not self.projections:
            raise ValueError(
                f"LoRA projections must be a non-empty subset of {LLM_PROJECTIONS}, got {self.projections}"
            )


def language_model_targets(projections: Sequence[str]) -> str:
    """The peft target regex: the projections inside ``language_model`` only (not the vision tower/projector)."""
    return r".*language_model\..*\.(" + "|".join(projections) + r")$"


def _require_peft():
    try:
        import peft
    except ImportError:
        raise ImportError("VLM LoRA fine-tuning needs peft: pip install 'cophy-agent[vlm]'") from None
    return peft


def apply_lora(model, settings: LoRASettings):
    """``model`` wrapped in a PeftModel: LoRA on the LLM projections, every other weight frozen."""
    peft = _require_peft()
    config = peft.LoraConfig(
        r=settings.r,
        lora_alpha=settings.alpha,
        lora_dropout=settings.dropout,
        target_modules=language_model_targets(settings.projections),
        bias="none",
    )
    wrapped = peft.get_peft_model(model, config)
    outside = [n for n in lora_module_names(wrapped) if ".language_model." not in n]
    if outside:
        raise RuntimeError(f"LoRA reached modules outside the language model: {outside[:5]}")
    return wrapped


def lora_module_names(model) -> List[str]:
    """Names of the modules that carry a LoRA adapter."""
    return [name for name, module in model.named_modules() if hasattr(module, "lora_A") and len(module.lora_A)]


def trainable_parameter_names(model) -> List[str]:
    return [name for name, p in model.named_parameters() if p.requires_grad]


def save_adapter(model, folder: str, base_model: str, extra: Optional[dict] = None) -> str:
    """The adapter weights and config (peft format) plus which base model they belong to."""
    model.save_pretrained(folder)
    meta = {"base_model": base_model, **(extra or {})}
    with open(os.path.join(folder, META), "w") as handle:
        json.dump(meta, handle, indent=2, default=str)
    return folder


def load_adapter(base_model, folder: str, trainable: bool = False):
    """``base_model`` with the adapter saved in ``folder`` (a PeftModel; frozen unless ``trainable``)."""
    peft = _require_peft()
    if not os.path.isfile(os.path.join(folder, "adapter_config.json")):
        raise FileNotFoundError(
            f"no LoRA adapter at {folder} (adapter_config.json missing); train one with `cophy vlm-train`"
        )
    return peft.PeftModel.from_pretrained(base_model, folder, is_trainable=trainable)


def adapter_base_model(folder: str) -> str:
    """The base model id/path recorded beside an adapter by :func:`save_adapter` ("" when unknown)."""
    path = os.path.join(folder, META)
    return read_json(path).get("base_model", "") if os.path.isfile(path) else ""


def settings_dict(settings: LoRASettings) -> dict:
    return asdict(settings)
