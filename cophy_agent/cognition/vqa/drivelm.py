"""DriveLM (nuScenes part): scene -> key_frames -> QA {perception, prediction, planning, behavior} + image_paths.

Layout of ``v1_0_train_nus.json`` (one file for the split)::

    {"<scene_token>": {
        "scene_description": "...",
        "key_frames": {
            "<frame_token>": {
                "key_object_infos": {...},
                "QA": {"perception": [{"Q": "...", "A": "...", ...}], "prediction": [...],
                       "planning": [...], "behavior": [...]},
                "image_paths": {"CAM_FRONT": "../nuscenes/samples/CAM_FRONT/....jpg", ...}}}}}

Image paths are relative to ``image_root`` (default: the JSON file's folder, as in DriveLM's own layout).
"""

from __future__ import annotations

from typing import List, Optional, Sequence

from cophy_agent.cognition.vqa.schema import (
    Conversation,
    default_image_root,
    field_of,
    load_json,
    nonempty,
    resolve_image,
)

DATASET = "DriveLM"
EXPECTED = "DriveLM's v1_0_train_nus.json: {scene_token: {key_frames: {frame_token: {QA: {...}, image_paths: {...}}}}}"
QA_KINDS = ("perception", "prediction", "planning", "behavior")
CAMERAS = ("CAM_FRONT", "CAM_FRONT_LEFT", "CAM_FRONT_RIGHT", "CAM_BACK", "CAM_BACK_LEFT", "CAM_BACK_RIGHT")


def read_drivelm(
    path: str,
    image_root: Optional[str] = None,
    cameras: Sequence[str] = CAMERAS,
    kinds: Sequence[str] = QA_KINDS,
) -> List[Conversation]:
    """One conversation per QA pair of the chosen ``kinds``; images are the frame's ``cameras`` in that order."""
    unknown = set(kinds) - set(QA_KINDS)
    if unknown:
        raise ValueError(f"{DATASET}: unknown QA kinds {sorted(unknown)}; choose from {list(QA_KINDS)}")
    data = load_json(DATASET, path, EXPECTED)
    if not isinstance(data, dict):
        raise ValueError(f"{DATASET}: {path} must hold a JSON object keyed by scene token; expected {EXPECTED}")
    root = default_image_root(path, image_root)
    out = []
    for scene_token, scene in data.items():
        frames = field_of(DATASET, scene, "key_frames", f"scene {scene_token}")
        for frame_token, frame in frames.items():
            where = f"key frame {frame_token} of scene {scene_token}"
            qa = field_of(DATASET, frame, "QA", where)
            paths = field_of(DATASET, frame, "image_paths", where)
            missing = [c for c in cameras if c not in paths]
            if missing:
                raise KeyError(f"{DATASET}: {where} has no image_paths for {missing} (has {sorted(paths)})")
            images = [resolve_image(paths[c], root) for c in cameras]
            for kind in kinds:
                for number, pair in enumerate(qa.get(kind, [])):
                    question = field_of(DATASET, pair, "Q", f"{kind}[{number}] of {where}")
                    answer = field_of(DATASET, pair, "A", f"{kind}[{number}] of {where}")
                    if nonempty(question) and nonempty(answer):
                        out.append(
                            Conversation(list(images), question, answer, "drivelm", f"{frame_token}/{kind}/{number}")
                        )
    return out
