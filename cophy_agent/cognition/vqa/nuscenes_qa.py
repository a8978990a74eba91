"""NuScenes-QA: ``NuScenes_{train,val}_questions.json`` with a ``questions`` list of sample_token/question/answer.

Layout::

    {"info": {...}, "questions": [{"sample_token": "...", "question": "...", "answer": "...",
                                   "num_hop": 0, "template_type": "exist", ...}, ...]}

(a bare top-level list of the same records is accepted too).  The images are the nuScenes key frame's camera
files: pass ``images_of`` mapping a sample token to its image paths (e.g. from nuScenes' sample_data table);
without it a question has no images and ``require_images`` refuses it.
"""

from __future__ import annotations

from typing import Callable, Dict, List, Optional, Union

from cophy_agent.cognition.vqa.schema import Conversation, field_of, load_json

DATASET = "NuScenes-QA"
EXPECTED = 'NuScenes-QA\'s NuScenes_train_questions.json: {"questions": [{"sample_token", "question", "answer"}]}'

ImagesOf = Union[Callable[[str], List[str]], Dict[str, List[str]]]


def read_nuscenes_qa(
    path: str, images_of: Optional[ImagesOf] = None, require_images: bool = False
) -> List[Conversation]:
    """One conversation per question; ``images_of`` (callable or dict) gives the images of a sample token."""
    data = load_json(DATASET, path, EXPECTED)
    questions = data.get("questions") if isinstance(data, dict) else data
    if not isinstance(questions, list):
        raise ValueError(f"{DATASET}: {path} has no 'questions' list; expected {EXPECTED}")
    lookup = images_of.get if isinstance(images_of, dict) else images_of
    out = []
    for number, item in enumerate(questions):
        where = f"questions[{number}]"
        token = field_of(DATASET, item, "sample_token", where)
        question = field_of(DATASET, item, "question", where)
        answer = field_of(DATASET, item, "answer", where)
        images = list(lookup(token) or []) if lookup is not None else []
        if require_images and not images:
            raise KeyError(f"{DATASET}: no images for sample_token {token} ({where}); extend images_of")
        out.append(Conversation(images, str(question), str(answer), "nuscenes_qa", f"{token}/{number}"))
    return out
