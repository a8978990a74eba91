"""Driving VQA readers on small files in each dataset's public layout, the schema, and seeded mixing."""

from __future__ import annotations

import csv
import json
import os

import pytest

from cophy_agent.cognition.vqa import (
    Conversation,
    MixConfig,
    SourceSpec,
    mix_sources,
    read_drama,
    read_drivegpt4,
    read_drivelm,
    read_jsonl,
    read_lingoqa,
    read_nuscenes_qa,
    write_jsonl,
)
from cophy_agent.cognition.vqa.mixing import mix_conversations


def _dump(path, obj):
    os.makedirs(os.path.dirname(path), exist_ok=True)
    with open(path, "w") as handle:
        json.dump(obj, handle)
    return str(path)


def drivelm_file(folder):
    cams = {c: f"../nuscenes/samples/{c}/f1_{c}.jpg" for c in ("CAM_FRONT", "CAM_FRONT_LEFT", "CAM_FRONT_RIGHT")}
    cams.update({c: f"../nuscenes/samples/{c}/f1_{c}.jpg" for c in ("CAM_BACK", "CAM_BACK_LEFT", "CAM_BACK_RIGHT")})
    qa = {
        "perception": [
            {"Q": "What are the important objects?", "A": "A white car ahead.", "C": None, "con_up": None},
            {"Q": "Is <c1,CAM_FRONT,100.0,200.0> moving?", "A": "Yes.", "C": None},
        ],
        "prediction": [{"Q": "Will the car stop?", "A": "No.", "C": None}],
        "planning": [{"Q": "What should the ego do?", "A": "Keep going.", "C": None}],
        "behavior": [{"Q": "Predict the behavior of the ego vehicle.", "A": "Going straight, slowly.", "C": None}],
    }
    data = {
        "scene_a": {
            "scene_description": "city street",
            "key_frames": {"frame_1": {"key_object_infos": {}, "QA": qa, "image_paths": cams}},
        }
    }
    return _dump(os.path.join(folder, "data", "v1_0_train_nus.json"), data)


def test_drivelm_reader(tmp_path):
    path = drivelm_file(tmp_path)
    convs = read_drivelm(path)
    assert len(convs) == 5 and all(c.source == "drivelm" for c in convs)
    first = convs[0]
    assert first.question == "What are the important objects?" and first.answer == "A white car ahead."
    # six cameras in the fixed order, "../nuscenes" resolved against the JSON's folder
    assert len(first.images) == 6
    assert first.images[0] == os.path.normpath(os.path.join(tmp_path, "nuscenes/samples/CAM_FRONT/f1_CAM_FRONT.jpg"))
    kinds = ["perception", "perception", "prediction", "planning", "behavior"]
    assert [c.sample_id.split("/")[1] for c in convs] == kinds
    front = read_drivelm(path, cameras=("CAM_FRONT",), kinds=("planning",), image_root=str(tmp_path / "x"))
    assert len(front) == 1 and front[0].answer == "Keep going."
    assert front[0].images == [os.path.normpath(str(tmp_path / "nuscenes/samples/CAM_FRONT/f1_CAM_FRONT.jpg"))]
    with pytest.raises(ValueError, match="unknown QA kinds"):
        read_drivelm(path, kinds=("reasoning",))
    with pytest.raises(KeyError, match="CAM_X"):
        read_drivelm(path, cameras=("CAM_X",))


def test_nuscenes_qa_reader(tmp_path):
    data = {
        "info": {"version": "1.0"},
        "questions": [
            {"sample_token": "s1", "question": "Are there any cars?", "answer": "yes", "num_hop": 0},
            {"sample_token": "s2", "question": "How many trucks are there?", "answer": 2, "num_hop": 1},
        ],
    }
    path = _dump(str(tmp_path / "NuScenes_train_questions.json"), data)
    convs = read_nuscenes_qa(path, images_of={"s1": ["/cams/s1_front.jpg"]})
    assert [c.answer for c in convs] == ["yes", "2"]
    assert convs[0].images == ["/cams/s1_front.jpg"] and convs[1].images == []
    with pytest.raises(KeyError, match="sample_token s2"):
        read_nuscenes_qa(path, images_of={"s1": ["/a.jpg"]}, require_images=True)
    bare = _dump(str(tmp_path / "bare.json"), data["questions"])
    assert len(read_nuscenes_qa(bare, images_of=lambda t: [f"/{t}.jpg"])) == 2
    broken = _dump(str(tmp_path / "broken.json"), {"questions": [{"sample_token": "s1", "question": "q"}]})
    with pytest.raises(KeyError, match="NuScenes-QA: questions\\[0\\] has no field 'answer'"):
        read_nuscenes_qa(broken)


def test_drama_reader(tmp_path):
    url = "https://s3-us-west-2.amazonaws.com/hrius.scaleapi/data/drama/combined/clip_305_000786/frame_000786.png"
    data = [
        {
            "s3_fileUrl": url,
            "s3_instructionReference": url.replace("frame_000786.png", "video.mp4"),
            "Risk": "Yes",
            "Caption": "The pedestrian crossing in front of the ego car is a risk.",
            "Suggestions (to the ego car)": "Slow down and yield.",
            "Intention of Ego-vehicle": "N/A",
            "geometry": [[100, 200], [150, 300]],
        },
        {"s3_fileUrl": url, "Risk": "No", "Caption": "Nothing risky.", "Suggestions (to the ego car)": "Go."},
    ]
    path = _dump(str(tmp_path / "drama" / "integrated_output_v2.json"), data)
    convs = read_drama(path)
    assert len(convs) == 2  # intention is N/A, the second frame has no risk
    assert convs[0].answer.startswith("The pedestrian") and convs[1].answer == "Slow down and yield."
    expected = os.path.normpath(str(tmp_path / "drama/combined/clip_305_000786/frame_000786.png"))
    assert convs[0].images == [expected]
    assert len(read_drama(path, risky_only=False)) == 4


def test_lingoqa_reader_csv(tmp_path):
    path = str(tmp_path / "lingo" / "train.csv")
    os.makedirs(os.path.dirname(path))
    with open(path, "w", newline="") as handle:
        writer = csv.DictWriter(handle, fieldnames=["question_id", "segment_id", "question", "answer", "images"])
        writer.writeheader()
        frames = [f"images/train/seg1/{i}.jpg" for i in range(5)]
        writer.writerow(
            dict(question_id="q1", segment_id="seg1", question="Why?", answer="Red light.", images=json.dumps(frames))
        )
        writer.writerow(
            dict(question_id="q2", segment_id="seg1", question="Lanes?", answer="Two.", images=";".join(frames[:2]))
        )
    convs = read_lingoqa(path)
    assert [c.sample_id for c in convs] == ["q1", "q2"]
    assert len(convs[0].images) == 5 and convs[0].images[0] == os.path.normpath(str(tmp_path / "lingo" / frames[0]))
    assert len(convs[1].images) == 2
    assert read_lingoqa(path, max_images=2)[0].images == convs[0].images[-2:]


def test_lingoqa_reader_parquet(tmp_path):
    pa = pytest.importorskip("pyarrow", reason="LingoQA's parquet files are read with pyarrow (optional)")
    import pyarrow.parquet as pq

    table = pa.table(
        {
            "question_id": ["q1"],
            "segment_id": ["seg1"],
            "question": ["Is it raining?"],
            "answer": ["No."],
            "images": [["images/train/seg1/0.jpg", "images/train/seg1/1.jpg"]],
        }
    )
    path = str(tmp_path / "train.parquet")
    pq.write_table(table, path)
    convs = read_lingoqa(path)
    assert convs[0].answer == "No." and len(convs[0].images) == 2


def test_drivegpt4_reader(tmp_path):
    data = [
        {
            "id": "bddx_1",
            "video": "videos/1.mp4",
            "conversations": [
                {"from": "human", "value": "<video>\nWhat is the action of the ego car?"},
                {"from": "gpt", "value": "The car slows down."},
                {"from": "human", "value": "Why?"},
                {"from": "gpt", "value": "Because the light turns red."},
            ],
        },
        {
            "id": "img_2",
            "image": ["a.jpg", "b.jpg"],
            "conversations": [{"from": "human", "value": "<image>\nDescribe."}, {"from": "gpt", "value": "A road."}],
        },
    ]
    path = _dump(str(tmp_path / "drivegpt4.json"), data)
    convs = read_drivegpt4(path, frames_of=lambda v: [v + "/0.jpg", v + "/1.jpg"])
    assert [c.question for c in convs] == ["What is the action of the ego car?", "Why?", "Describe."]
    assert convs[1].answer == "Because the light turns red."
    assert convs[0].images == [os.path.normpath(str(tmp_path / "videos/1.mp4")) + s for s in ("/0.jpg", "/1.jpg")]
    assert len(convs[2].images) == 2


@pytest.mark.parametrize(
    "reader,dataset,filename",
    [
        (read_drivelm, "DriveLM", "v1_0_train_nus.json"),
        (read_nuscenes_qa, "NuScenes-QA", "NuScenes_train_questions.json"),
        (read_drama, "DRAMA", "integrated_output_v2.json"),
        (read_lingoqa, "LingoQA", "train.parquet"),
        (read_drivegpt4, "DriveGPT4", "train.json"),
    ],
)
def test_missing_file_names_dataset_and_path(tmp_path, reader, dataset, filename):
    path = str(tmp_path / "nowhere" / filename)
    with pytest.raises(FileNotFoundError) as info:
        reader(path)
    assert dataset in str(info.value) and path in str(info.value) and "expected" in str(info.value)


def test_schema_validation_and_jsonl_round_trip(tmp_path):
    with pytest.raises(ValueError, match="Conversation.answer"):
        Conversation(["a.jpg"], "q?", "  ", "drivelm")
    with pytest.raises(TypeError, match="Conversation.images"):
        Conversation("a.jpg", "q?", "a", "drivelm")
    convs = [Conversation(["a.jpg"], "q1?", "a1", "drama", "1"), Conversation([], "q2?", "a2", "lingoqa", "2")]
    path = write_jsonl(str(tmp_path / "mix.jsonl"), convs)
    assert read_jsonl(path) == convs


def _convs(source, n):
    return [Conversation([], f"{source} q{i}?", f"a{i}", source, str(i)) for i in range(n)]


def test_mixing_is_seeded_and_respects_weights_and_caps():
    per = {"drivelm": _convs("drivelm", 10), "drama": _convs("drama", 10)}
    cfg = MixConfig([SourceSpec("drivelm", "x", weight=2.0, max_samples=3), SourceSpec("drama", "y", weight=0.5)], 7)
    mixed = mix_conversations(per, cfg)
    assert mixed == mix_conversations(per, cfg)  # deterministic
    counts = {s: sum(c.source == s for c in mixed) for s in per}
    assert counts == {"drivelm": 6, "drama": 5}
    assert len({c.question for c in mixed if c.source == "drivelm"}) == 3  # capped before weighting
    other = mix_conversations(per, MixConfig(cfg.sources, seed=8))
    assert [c.question for c in other] != [c.question for c in mixed]
    assert len(mix_conversations(per, MixConfig(cfg.sources, seed=7, total=4))) == 4
    with pytest.raises(ValueError, match="not a known VQA source"):
        SourceSpec("bddx", "p")
    with pytest.raises(ValueError, match="each source once"):
        MixConfig([SourceSpec("drama", "a"), SourceSpec("drama", "b")])


def test_mix_sources_reads_files(tmp_path):
    cfg = MixConfig([SourceSpec("drivelm", drivelm_file(tmp_path), max_samples=2)], seed=1)
    mixed = mix_sources(cfg)
    assert len(mixed) == 2 and all(c.source == "drivelm" and len(c.images) == 6 for c in mixed)
    with pytest.raises(ValueError, match="sources is empty"):
        mix_sources(MixConfig([]))
