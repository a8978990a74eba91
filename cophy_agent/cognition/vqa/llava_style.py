"""DriveGPT4 / BDD-X instruction data in LLaVA's conversation layout.

Layout (a JSON list)::

    [{"id": "...", "video": "<clip path>" | "image": "<path>" | ["<path>", ...],
      "conversations": [{"from": "human", "value": "<video>\\nWhat is the ego car doing?"},
                        {"from": "gpt", "value": "The car slows down ..."}, ...]}]

Every human turn followed by a gpt turn is one conversation (multi-turn samples give several).  The media
placeholders ``<image>`` / ``<video>`` are removed from the question (the VLM inserts its own image tokens).
A ``video`` entry is a folder of frames or a video file; it is passed on as one path (``frames_of`` can expand
it into frame paths).
"""

from __future__ import annotations

import re
from typing import Callable, List, Optional

from cophy_agent.cognition.vqa.schema import (
    Conversation,
    default_image_root,
    field_of,
    load_json,
    nonempty,
    resolve_image,
)

DATASET = "DriveGPT4"
EXPECTED = 'DriveGPT4 / BDD-X LLaVA-style JSON: [{"id", "video" or "image", "conversations": [{"from", "value"}]}]'
PLACEHOLDER = re.compile(r"<(image|video)>\s*")
HUMAN, ASSISTANT = ("human", "user"), ("gpt", "assistant")


def strip_placeholders(text: str) -> str:
    return PLACEHOLDER.sub("", text).strip()


def read_drivegpt4(
    path: str,
    image_root: Optional[str] = None,
    frames_of: Optional[Callable[[str], List[str]]] = None,
    source: str = "drivegpt4",
) -> List[Conversation]:
    """Conversations of a LLaVA-style file; ``frames_of`` turns a resolved video path into its frame paths."""
    data = load_json(DATASET, path, EXPECTED)
    if not isinstance(data, list):
        raise ValueError(f"{DATASET}: {path} must hold a JSON list of samples; expected {EXPECTED}")
    root = default_image_root(path, image_root)
    out = []
    for number, sample in enumerate(data):
        where = f"sample {number}"
        sample_id = str(sample.get("id", number)) if isinstance(sample, dict) else str(number)
        turns = field_of(DATASET, sample, "conversations", where)
        if "video" in sample:
            video = resolve_image(sample["video"], root)
            images = list(frames_of(video)) if frames_of is not None else [video]
        elif "image" in sample:
            media = sample["image"] if isinstance(sample["image"], list) else [sample["image"]]
            images = [resolve_image(p, root) for p in media]
        else:
            images = []
        for turn_index in range(len(turns) - 1):
            asker, answerer = turns[turn_index], turns[turn_index + 1]
            who = field_of(DATASET, asker, "from", f"turn {turn_index} of {where}")
            if who not in HUMAN or field_of(DATASET, answerer, "from", f"turn {turn_index + 1} of {where}") not in (
                ASSISTANT
            ):
                continue
            question = strip_placeholders(field_of(DATASET, asker, "value", f"turn {turn_index} of {where}"))
            answer = field_of(DATASET, answerer, "value", f"turn {turn_index + 1} of {where}").strip()
            if nonempty(question) and nonempty(answer):
                out.append(Conversation(list(images), question, answer, source, f"{sample_id}/{turn_index}"))
    return out
