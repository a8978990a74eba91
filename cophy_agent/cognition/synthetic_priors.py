"""The embedded teacher: the synthetic world's ground-truth scene descriptions stand in for the VLM captions."""

from __future__ import annotations

import os
from typing import Sequence

from cophy_agent.cognition.prior_store import PriorStore, write_prior_store
from cophy_agent.cognition.text_encoder import TextEncoder


def build_caption_priors(dataset, splits: Sequence[str], encoder: TextEncoder, out_dir: str) -> PriorStore:
    """Encode every scene description of ``splits`` into a prior store at ``out_dir`` (skipped when complete)."""
    tokens, texts = [], []
    for split in splits:
        for record in dataset.records(split):
            tokens.append(record.token)
            texts.append(record.description)
    if os.path.isfile(os.path.join(out_dir, "index.json")):
        store = PriorStore(out_dir, expected_encoder=encoder.encoder_id)
        if not store.missing(tokens):
            return store
    write_prior_store(out_dir, tokens, texts, encoder.encode(texts), encoder.encoder_id)
    return PriorStore(out_dir, expected_encoder=encoder.encoder_id)
