"""LingoQA (Wayve): ``train.parquet`` / ``val.parquet`` (or a CSV export) of video-segment questions.

Columns: ``question_id``, ``segment_id``, ``question``, ``answer``, ``images`` (a list of the segment's frame
paths such as ``images/train/<segment_id>/0.jpg``, relative to ``image_root``: default the table's folder).
In a CSV the ``images`` cell is a JSON list (``["images/train/a/0.jpg", ...]``) or paths joined by ``;``.
Reading parquet needs pyarrow (``pip install pyarrow``); CSV needs nothing.
"""

from __future__ import annotations

import csv
import json
import os
from typing import List, Optional

from cophy_agent.cognition.vqa.schema import (
    Conversation,
    default_image_root,
    field_of,
    require_file,
    resolve_image,
)

DATASET = "LingoQA"
EXPECTED = "LingoQA's train.parquet (or .csv) with columns question_id, segment_id, question, answer, images"
COLUMNS = ("question_id", "segment_id", "question", "answer", "images")


def _rows_parquet(path: str) -> List[dict]:
    try:
        import pyarrow.parquet as pq
    except ImportError:
        raise ImportError(f"{DATASET}: reading {path} needs pyarrow (pip install pyarrow) or a CSV export") from None
    return pq.read_table(path).to_pylist()


def _rows_csv(path: str) -> List[dict]:
    with open(path, newline="", encoding="utf-8") as handle:
        return list(csv.DictReader(handle))


def _image_list(cell, where: str) -> List[str]:
    if isinstance(cell, (list, tuple)):
        return [str(p) for p in cell]
    if hasattr(cell, "tolist"):  # numpy arrays from other parquet readers
        return [str(p) for p in cell.tolist()]
    if isinstance(cell, str):
        text = cell.strip()
        if text.startswith("["):
            try:
                return [str(p) for p in json.loads(text)]
            except json.JSONDecodeError:
                raise ValueError(f"{DATASET}: {where}: images cell {text[:60]!r} is not a JSON list") from None
        return [p for p in text.split(";") if p]
    raise ValueError(f"{DATASET}: {where}: images must be a list of paths, got {type(cell).__name__}")


def read_lingoqa(path: str, image_root: Optional[str] = None, max_images: Optional[int] = None) -> List[Conversation]:
    """One conversation per row; ``max_images`` keeps the last frames of a segment (the most recent ones)."""
    require_file(DATASET, path, EXPECTED)
    ext = os.path.splitext(path)[1].lower()
    if ext == ".parquet":
        rows = _rows_parquet(path)
    elif ext == ".csv":
        rows = _rows_csv(path)
    else:
        raise ValueError(f"{DATASET}: {path} must be a .parquet or .csv file; expected {EXPECTED}")
    root = default_image_root(path, image_root)
    out = []
    for number, row in enumerate(rows):
        where = f"row {number} of {path}"
        for column in COLUMNS:
            field_of(DATASET, row, column, where)
        images = [resolve_image(p, root) for p in _image_list(row["images"], where)]
        if max_images is not None:
            images = images[-max_images:]
        out.append(Conversation(images, str(row["question"]), str(row["answer"]), "lingoqa", str(row["question_id"])))
    return out
