"""The prior store: token -> (text, embedding C, encoder id), one memory-mappable array plus an index."""

from __future__ import annotations

import io
import json
import os
from typing import Dict, List, Optional, Sequence

import numpy as np

from cophy_agent.io_utils import atomic_write_bytes, atomic_write_text, json_fields, load_npy, read_json

EMBEDDINGS = "embeddings.npy"
INDEX = "index.json"
INDEX_FIELDS = ("encoder", "dim", "tokens", "texts")


def store_fix(folder: str) -> str:
    """What rebuilds a damaged store: ``cophy priors`` (``cophy train`` rebuilds DATA/priors/<encoder> itself)."""
    return (
        f"delete {folder} and rebuild it with `cophy priors --out {folder}` and the --data / --navsim-split and "
        "--teacher it was built from (one that `cophy train` wrote, DATA/priors/<encoder>, by rerunning cophy train)"
    )


def write_prior_store(
    folder: str, tokens: Sequence[str], texts: Sequence[str], embeddings: np.ndarray, encoder_id: str
) -> str:
    """Write a store atomically (array first, index last: a store without its index does not exist)."""
    embeddings = np.asarray(embeddings, dtype=np.float32)
    if embeddings.ndim != 2 or len(embeddings) != len(tokens) or len(texts) != len(tokens):
        raise ValueError(
            f"need one text and one embedding row per token: {len(tokens)} tokens, {len(texts)} texts, "
            f"embeddings {embeddings.shape}"
        )
    if len(set(tokens)) != len(tokens):
        raise ValueError("tokens in a prior store must be unique")
    if not np.all(np.isfinite(embeddings)):
        raise ValueError("prior embeddings contain NaN or inf")
    buf = io.BytesIO()
    np.save(buf, embeddings)
    atomic_write_bytes(os.path.join(folder, EMBEDDINGS), buf.getvalue())
    index = {"encoder": encoder_id, "dim": int(embeddings.shape[1]), "tokens": list(tokens), "texts": list(texts)}
    atomic_write_text(os.path.join(folder, INDEX), json.dumps(index))
    return folder


class PriorStore:
    """Read access to a store; ``expected_encoder`` refuses a store written by another encoder."""

    def __init__(self, folder: str, expected_encoder: Optional[str] = None):
        index_path = os.path.join(folder, INDEX)
        if not os.path.isfile(index_path):
            raise FileNotFoundError(f"no prior store at {folder} ({INDEX} missing); build one with `cophy priors`")
        fix = store_fix(folder)
        index = json_fields(read_json(index_path, fix), index_path, INDEX_FIELDS, fix)
        if len(index["texts"]) != len(index["tokens"]):
            raise ValueError(f"{index_path} lists {len(index['tokens'])} tokens but {len(index['texts'])} texts; {fix}")
        self.folder = folder
        self.encoder_id: str = index["encoder"]
        if expected_encoder is not None and expected_encoder != self.encoder_id:
            raise ValueError(
                f"prior store {folder} was written with encoder {self.encoder_id!r}, not "
                f"{expected_encoder!r}; rebuild it or use the matching text encoder"
            )
        self.tokens: List[str] = index["tokens"]
        self.texts: List[str] = index["texts"]
        self.dim = int(index["dim"])
        self._row: Dict[str, int] = {t: i for i, t in enumerate(self.tokens)}
        self.embeddings = load_npy(os.path.join(folder, EMBEDDINGS), fix, mmap_mode="r")  # (M, D)
        if self.embeddings.shape != (len(self.tokens), self.dim):
            raise ValueError(
                f"prior store {folder}: embeddings {self.embeddings.shape} do not match the index "
                f"({len(self.tokens)} tokens, dim {self.dim}); {fix}"
            )

    def __len__(self) -> int:
        return len(self.tokens)

    def __contains__(self, token: str) -> bool:
        return token in self._row

    def _index(self, token: str) -> int:
        if token not in self._row:
            raise KeyError(
                f"token {token} has no prior in {self.folder} ({len(self)} tokens); "
                "generate captions for it with `cophy priors`"
            )
        return self._row[token]

    def embedding(self, token: str) -> np.ndarray:
        return np.array(self.embeddings[self._index(token)], dtype=np.float32)

    def text(self, token: str) -> str:
        return self.texts[self._index(token)]

    def missing(self, tokens: Sequence[str]) -> List[str]:
        return [t for t in tokens if t not in self._row]
