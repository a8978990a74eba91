"""DRAMA (Honda Research Institute): ``integrated_output_v2.json``, a list of annotated risk frames.

Each record has ``s3_fileUrl`` (the frame, ``.../drama/combined/<clip>/frame_<n>.png``), ``Risk`` (Yes/No),
``Caption`` (the risk description), ``Suggestions (to the ego car)`` and ``Intention of Ego-vehicle``.
The image is looked up locally as ``<image_root>/combined/<clip>/frame_<n>.png`` (``image_root`` defaults to the
JSON file's folder, where the released zip puts ``combined/``).  One conversation per filled field.
"""

from __future__ import annotations

import os
from typing import List, Optional

from cophy_agent.cognition.vqa.schema import (
    Conversation,
    default_image_root,
    field_of,
    load_json,
    nonempty,
    resolve_image,
)

DATASET = "DRAMA"
EXPECTED = "DRAMA's integrated_output_v2.json: a list of {s3_fileUrl, Risk, Caption, Suggestions (to the ego car)}"
FRAMES_DIR = "combined"

QUESTIONS = (
    ("Caption", "What is the most important risk for the ego car in this scene, and where is it?"),
    ("Suggestions (to the ego car)", "What should the ego car do to avoid the risk?"),
    ("Intention of Ego-vehicle", "What is the intention of the ego car?"),
)


def local_frame_path(url: str, image_root: str) -> str:
    """The local file of a DRAMA frame URL: the part from ``combined/`` on, under ``image_root``."""
    marker = "/" + FRAMES_DIR + "/"
    normalised = "/" + url.replace("\\", "/").lstrip("/")
    if marker in normalised:
        return resolve_image(FRAMES_DIR + "/" + normalised.split(marker, 1)[1], image_root)
    return resolve_image(os.path.join(FRAMES_DIR, *normalised.strip("/").split("/")[-2:]), image_root)


def read_drama(path: str, image_root: Optional[str] = None, risky_only: bool = True) -> List[Conversation]:
    """Conversations about each frame's risk; ``risky_only`` drops frames whose ``Risk`` is not Yes."""
    data = load_json(DATASET, path, EXPECTED)
    if not isinstance(data, list):
        raise ValueError(f"{DATASET}: {path} must hold a JSON list of frames; expected {EXPECTED}")
    root = default_image_root(path, image_root)
    out = []
    for number, item in enumerate(data):
        where = f"record {number}"
        url = field_of(DATASET, item, "s3_fileUrl", where)
        if risky_only and str(item.get("Risk", "")).strip().lower() != "yes":
            continue
        image = local_frame_path(url, root)
        field_of(DATASET, item, "Caption", where)
        for key, question in QUESTIONS:
            answer = item.get(key)
            if nonempty(answer):
                out.append(Conversation([image], question, answer.strip(), "drama", f"{number}/{key}"))
    return out
