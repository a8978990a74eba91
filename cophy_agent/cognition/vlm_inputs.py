"""VLM inputs: the chat prompt, prompt+answer token ids with prompt tokens masked (-100), padding into batches."""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Dict, List, Optional, Sequence

import numpy as np
import torch

IGNORE_INDEX = -100


@dataclass
class ImageSettings:
    """How images are cut into tiles: InternVL's dynamic tiling (``crop_to_patches``) up to ``max_patches``."""

    crop_to_patches: bool = True
    max_patches: int = 6

    def kwargs(self) -> Dict:
        return {"crop_to_patches": self.crop_to_patches, "max_patches": self.max_patches}


def load_image(path: str):
    """An RGB PIL image from a file (clear error when missing)."""
    from PIL import Image

    if not os.path.isfile(path):
        raise FileNotFoundError(f"image {path!r} not found (check the dataset's image root)")
    with Image.open(path) as image:
        return image.convert("RGB")


def as_pil(image):
    """A PIL image from a path, a PIL image or an (H, W, 3) uint8 RGB array."""
    from PIL import Image

    if isinstance(image, str):
        return load_image(image)
    if isinstance(image, np.ndarray):
        if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
            raise ValueError(f"camera images must be (H, W, 3) uint8 RGB arrays, got {image.shape} {image.dtype}")
        return Image.fromarray(image)
    return image


def chat_prompt(processor, question: str, num_images: int) -> str:
    """The rendered user turn (``num_images`` image slots, then the question) and the assistant header."""
    if not getattr(processor, "chat_template", None):
        raise ValueError("the VLM processor has no chat_template; load a processor folder that ships one")
    content = [{"type": "image"} for _ in range(num_images)] + [{"type": "text", "text": question}]
    messages = [{"role": "user", "content": content}]
    return processor.apply_chat_template(messages, add_generation_prompt=True, tokenize=False)


def encode_prompt(processor, images: Sequence, question: str, settings: ImageSettings) -> Dict[str, torch.Tensor]:
    """Processor outputs of one prompt: input_ids (1, L), attention_mask (1, L), pixel_values (P, 3, H, W)."""
    pil = [as_pil(i) for i in images]
    text = chat_prompt(processor, question, len(pil))
    if pil:
        return dict(processor(images=pil, text=[text], return_tensors="pt", **settings.kwargs()))
    return dict(processor(text=[text], return_tensors="pt"))


def answer_suffix(processor) -> str:
    """The end-of-turn token the answer ends with (the tokenizer's eos, ``<|im_end|>`` for InternVL3)."""
    eos = processor.tokenizer.eos_token
    if not eos:
        raise ValueError("the VLM tokenizer has no eos_token; the answer's end of turn cannot be marked")
    return eos


def encode_example(
    processor, images: Sequence, question: str, answer: str, settings: ImageSettings, max_length: int
) -> Dict[str, torch.Tensor]:
    """One training example: input_ids (L,), attention_mask (L,), labels (L,) = -100 on the prompt, and
    pixel_values (P, 3, H, W) or None.  Answer tokens are cut (never the prompt) to fit ``max_length``."""
    prompt = encode_prompt(processor, images, question, settings)
    prompt_ids = prompt["input_ids"][0]  # (Lp,)
    answer_ids = processor.tokenizer(answer + answer_suffix(processor), add_special_tokens=False)["input_ids"]
    room = max_length - len(prompt_ids)
    if room < 1:
        raise ValueError(
            f"the prompt alone is {len(prompt_ids)} tokens (images included) but max_length is {max_length}; "
            "raise max_length or lower max_patches"
        )
    answer_ids = torch.tensor(answer_ids[:room], dtype=prompt_ids.dtype)  # (La,)
    input_ids = torch.cat([prompt_ids, answer_ids])  # (L,)
    labels = torch.cat([torch.full_like(prompt_ids, IGNORE_INDEX), answer_ids])  # (L,)
    return {
        "input_ids": input_ids,
        "attention_mask": torch.ones_like(input_ids),
        "labels": labels,
        "pixel_values": prompt.get("pixel_values"),
    }


def collate(examples: List[Dict[str, torch.Tensor]], pad_id: int) -> Dict[str, torch.Tensor]:
    """Right-padded batch: input_ids / attention_mask / labels (B, L); pixel_values (sum P, 3, H, W) if any."""
    length = max(len(e["input_ids"]) for e in examples)

    def pad(key, value):
        return torch.stack([torch.nn.functional.pad(e[key], (0, length - len(e[key])), value=value) for e in examples])

    batch = {"input_ids": pad("input_ids", pad_id), "attention_mask": pad("attention_mask", 0)}
    batch["labels"] = pad("labels", IGNORE_INDEX)
    pixels = [e["pixel_values"] for e in examples if e.get("pixel_values") is not None]
    if pixels:
        batch["pixel_values"] = torch.cat(pixels)
    return batch


def pad_token_id(processor) -> int:
    tok = processor.tokenizer
    pad = tok.pad_token_id if tok.pad_token_id is not None else tok.eos_token_id
    if pad is None:
        raise ValueError("the VLM tokenizer has neither pad_token nor eos_token; set tokenizer.pad_token")
    return int(pad)


def to_device(batch: Dict[str, torch.Tensor], device, dtype: Optional[torch.dtype] = None) -> Dict[str, torch.Tensor]:
    """The batch on ``device``; pixel_values cast to the model's floating dtype."""
    out = {k: v.to(device) for k, v in batch.items()}
    if dtype is not None and "pixel_values" in out:
        out["pixel_values"] = out["pixel_values"].to(dtype)
    return out
