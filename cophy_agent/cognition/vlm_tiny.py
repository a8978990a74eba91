"""A tiny random InternVL (vision tower, Qwen2 LLM, word-level tokenizer, processor) built offline.

For tests and smoke runs of the VLM code paths without weights: same classes as InternVL3-8B-hf, random
weights, a few thousand parameters.  It says nothing meaningful; it only runs.
"""

from __future__ import annotations

import os
import re
from typing import Iterable, Tuple

SPECIAL = ("<unk>", "<|endoftext|>", "<|im_start|>", "<|im_end|>", "<img>", "</img>", "<IMG_CONTEXT>", "<video>")
IMAGE_TOKENS = {
    "start_image_token": "<img>",
    "end_image_token": "</img>",
    "context_image_token": "<IMG_CONTEXT>",
    "video_token": "<video>",
}
# Qwen-style turns, tokens separated by spaces (the word-level tokenizer splits on whitespace and punctuation).
CHAT_TEMPLATE = (
    "{% for m in messages %}<|im_start|> {{ m['role'] }} "
    "{% if m['content'] is string %}{{ m['content'] }}{% else %}{% for c in m['content'] %}"
    "{% if c['type'] == 'image' %}<IMG_CONTEXT> {% elif c['type'] == 'text' %}{{ c['text'] }}{% endif %}"
    "{% endfor %}{% endif %} <|im_end|> {% endfor %}{% if add_generation_prompt %}<|im_start|> assistant {% endif %}"
)
BASE_WORDS = "user assistant system the a an and of to is in on at ego car vehicle road lane light sign".split()


def words_of(texts: Iterable[str]) -> list:
    """The word and punctuation pieces of ``texts`` (what the word-level tokenizer will see)."""
    seen = dict.fromkeys(BASE_WORDS)
    for text in texts:
        for piece in re.findall(r"\w+|[^\w\s]", text.lower() + " " + text):
            seen.setdefault(piece)
    return list(seen)


def build_tiny_internvl(corpus: Iterable[str] = (), image_size: int = 28, seed: int = 0) -> Tuple[object, object]:
    """(model, processor): a random InternVLForConditionalGeneration and an InternVLProcessor for it.

    ``corpus`` texts (prompts, answers) go into the vocabulary; other words map to ``<unk>``.  Images are
    resized to ``image_size`` (patch 14, pixel shuffle 0.5): ``(image_size / 28) ** 2`` tokens per tile.
    """
    import torch
    from tokenizers import Tokenizer, models, pre_tokenizers

    from cophy_agent.cognition.vlm_load import require_internvl

    require_internvl()
    from transformers import (
        GotOcr2ImageProcessor,
        InternVLConfig,
        InternVLForConditionalGeneration,
        InternVLProcessor,
        PreTrainedTokenizerFast,
    )
    from transformers.models.internvl.video_processing_internvl import InternVLVideoProcessor

    if image_size % 28:
        raise ValueError(f"image_size must be a multiple of 28 (patch 14 and pixel shuffle 0.5), got {image_size}")
    vocab = {w: i for i, w in enumerate(list(SPECIAL) + [w for w in words_of(corpus) if w not in SPECIAL])}
    backend = Tokenizer(models.WordLevel(vocab=vocab, unk_token="<unk>"))
    backend.pre_tokenizer = pre_tokenizers.Whitespace()
    backend.add_special_tokens(list(SPECIAL))  # matched whole, before the whitespace/punctuation split
    tokenizer = PreTrainedTokenizerFast(
        tokenizer_object=backend,
        unk_token="<unk>",
        eos_token="<|im_end|>",
        pad_token="<|endoftext|>",
        extra_special_tokens=dict(IMAGE_TOKENS),
    )
    size = {"height": image_size, "width": image_size}
    seq = (image_size // 28) ** 2
    processor = InternVLProcessor(
        image_processor=GotOcr2ImageProcessor(size=size, image_mean=[0.5] * 3, image_std=[0.5] * 3),
        tokenizer=tokenizer,
        video_processor=InternVLVideoProcessor(size=size),
        image_seq_length=seq,
        chat_template=CHAT_TEMPLATE,
    )
    config = InternVLConfig(
        vision_config=dict(
            hidden_size=16,
            num_hidden_layers=1,
            num_attention_heads=2,
            intermediate_size=32,
            image_size=image_size,
            patch_size=14,
        ),
        text_config=dict(
            model_type="qwen2",
            hidden_size=32,
            num_hidden_layers=2,
            num_attention_heads=2,
            num_key_value_heads=1,
            intermediate_size=64,
            vocab_size=len(tokenizer),
            max_position_embeddings=512,
            initializer_range=0.5,  # larger logits: a frozen lm_head of std 0.02 caps how far LoRA can fit
            eos_token_id=tokenizer.eos_token_id,
            pad_token_id=tokenizer.pad_token_id,
        ),
        image_token_id=tokenizer.context_image_token_id,
        image_seq_length=seq,
        downsample_ratio=0.5,
    )
    torch.manual_seed(seed)
    model = InternVLForConditionalGeneration(config).eval()
    model.generation_config.eos_token_id = tokenizer.eos_token_id
    model.generation_config.pad_token_id = tokenizer.pad_token_id
    return model, processor


def save_tiny_internvl(folder: str, corpus: Iterable[str] = (), image_size: int = 28, seed: int = 0) -> str:
    """Write a tiny InternVL model + processor folder (loadable with :func:`vlm_load.load_vlm`)."""
    model, processor = build_tiny_internvl(corpus, image_size, seed)
    os.makedirs(folder, exist_ok=True)
    model.save_pretrained(folder)
    processor.save_pretrained(folder)
    return folder
