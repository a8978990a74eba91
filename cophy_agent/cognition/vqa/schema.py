"""The one conversation schema every driving VQA reader produces, and the shared file checks."""

from __future__ import annotations

import dataclasses
import json
import os
from dataclasses import dataclass
from typing import Iterable, List, Optional

from cophy_agent.io_utils import atomic_write_text


@dataclass
class Conversation:
    """One question about zero or more images and its reference answer.

    ``images`` are file paths (already resolved against the dataset's image root), ``source`` the dataset name
    (``drivelm``, ``nuscenes_qa``, ...), ``sample_id`` the dataset's own id of the sample (for provenance).
    """

    images: List[str]
    question: str
    answer: str
    source: str
    sample_id: str = ""

    def __post_init__(self):
        if not isinstance(self.images, list) or not all(isinstance(p, str) for p in self.images):
            raise TypeError(f"Conversation.images must be a list of path strings, got {self.images!r}")
        for name in ("question", "answer", "source"):
            value = getattr(self, name)
            if not isinstance(value, str) or not value.strip():
                raise ValueError(f"Conversation.{name} must be a non-empty string (sample {self.sample_id!r})")

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> Conversation:
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = set(d) - names
        if unknown:
            raise ValueError(f"conversation record has unknown fields {sorted(unknown)}; expected {sorted(names)}")
        return cls(**d)


def require_file(dataset: str, path: str, expected: str) -> str:
    """``path`` if it is a file, else a FileNotFoundError naming the dataset and its expected layout."""
    if not os.path.isfile(path):
        raise FileNotFoundError(f"{dataset}: annotation file {path!r} not found; expected {expected}")
    return path


def load_json(dataset: str, path: str, expected: str):
    """The parsed JSON of a dataset's annotation file (clear errors for a missing or broken file)."""
    require_file(dataset, path, expected)
    with open(path, encoding="utf-8") as handle:
        try:
            return json.load(handle)
        except json.JSONDecodeError as error:
            raise ValueError(f"{dataset}: {path} is not valid JSON ({error}); expected {expected}") from None


def resolve_image(path: str, image_root: str) -> str:
    """An image path made absolute against ``image_root`` (absolute paths are kept); normalised."""
    if not isinstance(path, str) or not path:
        raise ValueError(f"image path must be a non-empty string, got {path!r}")
    return os.path.normpath(path if os.path.isabs(path) else os.path.join(image_root, path))


def default_image_root(annotation_path: str, image_root: Optional[str]) -> str:
    """The explicit image root, or the folder of the annotation file."""
    return image_root if image_root else os.path.dirname(os.path.abspath(annotation_path))


def write_jsonl(path: str, conversations: Iterable[Conversation]) -> str:
    """Conversations as JSON lines, written atomically."""
    text = "".join(json.dumps(c.to_dict()) + "\n" for c in conversations)
    return atomic_write_text(path, text)


def read_jsonl(path: str) -> List[Conversation]:
    """Conversations written by :func:`write_jsonl` (the converted, mixed training set)."""
    require_file("conversations", path, "a JSONL file written by write_jsonl / `cophy vlm-train --export`")
    out = []
    with open(path, encoding="utf-8") as handle:
        for number, line in enumerate(handle, 1):
            if line.strip():
                try:
                    out.append(Conversation.from_dict(json.loads(line)))
                except (json.JSONDecodeError, TypeError, ValueError) as error:
                    raise ValueError(f"{path}:{number}: not a conversation record ({error})") from None
    return out


def field_of(dataset: str, record: dict, key: str, where: str):
    """``record[key]`` or a KeyError naming the dataset, the record and the missing field."""
    if not isinstance(record, dict) or key not in record:
        have = sorted(record) if isinstance(record, dict) else type(record).__name__
        raise KeyError(f"{dataset}: {where} has no field {key!r} (has {have})")
    return record[key]


def nonempty(value) -> bool:
    """True for a string with content that is not a placeholder such as N/A."""
    return isinstance(value, str) and value.strip() not in ("", "N/A", "N/A.", "None", "nan")
