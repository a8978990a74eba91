"""The VLM teacher's fine-tuning on a tiny random InternVL built offline: answer-only labels, LoRA on the
language model only, a loss that drops on a repeated sample, adapter save/reload, fail-fast loading."""

from __future__ import annotations

import json
import os

os.environ.setdefault("HF_HUB_OFFLINE", "1")  # before transformers is imported

import numpy as np  # noqa: E402
import pytest  # noqa: E402
import torch  # noqa: E402

pytest.importorskip("peft", reason="VLM LoRA needs peft (dev extra)")

from cophy_agent.cognition.vlm_inputs import IGNORE_INDEX, ImageSettings, collate, encode_example  # noqa: E402
from cophy_agent.cognition.vlm_load import VLMUnavailableError, load_vlm  # noqa: E402
from cophy_agent.cognition.vlm_lora import (  # noqa: E402
    LLM_PROJECTIONS,
    LoRASettings,
    apply_lora,
    load_adapter,
    lora_module_names,
    trainable_parameter_names,
)
from cophy_agent.cognition.vlm_tiny import build_tiny_internvl, save_tiny_internvl  # noqa: E402
from cophy_agent.cognition.vlm_train import VLMTrainConfig, answer_loss, train_vlm_lora  # noqa: E402
from cophy_agent.cognition.vqa import Conversation  # noqa: E402
from cophy_agent.io_utils import read_json  # noqa: E402

QUESTION = "Describe the traffic lights, the road and the other agents."
ANSWER = "The light ahead is red ; the ego car stops behind a truck in the right lane ."
NO_TILES = ImageSettings(crop_to_patches=False, max_patches=1)


def camera(seed=0, hw=(40, 60)):
    return np.random.default_rng(seed).integers(0, 255, size=(*hw, 3), dtype=np.uint8)


@pytest.fixture(scope="module")
def tiny_folder(tmp_path_factory):
    return save_tiny_internvl(str(tmp_path_factory.mktemp("tiny_vlm")), [QUESTION, ANSWER])


def test_tiny_model_uses_the_internvl_classes():
    from transformers import InternVLConfig, InternVLForConditionalGeneration, InternVLProcessor

    model, processor = build_tiny_internvl([QUESTION])
    assert isinstance(model, InternVLForConditionalGeneration) and isinstance(model.config, InternVLConfig)
    assert isinstance(processor, InternVLProcessor)
    assert sum(p.numel() for p in model.parameters()) < 200_000


def test_labels_mask_the_prompt_and_keep_the_answer():
    _, processor = build_tiny_internvl([QUESTION, ANSWER])
    ex = encode_example(processor, [camera(0), camera(1)], QUESTION, ANSWER, NO_TILES, 512)
    ids, labels = ex["input_ids"], ex["labels"]
    kept = labels != IGNORE_INDEX
    # the supervised tokens are exactly the answer and its end-of-turn token, at the end of the sequence
    assert processor.tokenizer.decode(ids[kept]).split() == ANSWER.split() + ["<|im_end|>"]
    assert kept.nonzero().min() == len(ids) - int(kept.sum())
    image_id = processor.tokenizer.context_image_token_id
    assert int((ids == image_id).sum()) == 2 and not kept[ids == image_id].any()
    assert ex["pixel_values"].shape == (2, 3, 28, 28)
    # truncation shortens the answer, never the prompt
    prompt_len = len(ids) - int(kept.sum())
    short = encode_example(processor, [camera(0), camera(1)], QUESTION, ANSWER, NO_TILES, prompt_len + 3)
    assert len(short["input_ids"]) == prompt_len + 3 and int((short["labels"] != IGNORE_INDEX).sum()) == 3
    with pytest.raises(ValueError, match="max_length"):
        encode_example(processor, [camera(0)], QUESTION, ANSWER, NO_TILES, 5)
    batch = collate([ex, short], pad_id=processor.tokenizer.pad_token_id)
    assert batch["input_ids"].shape == batch["labels"].shape == (2, len(ids))
    assert (batch["labels"][1, len(short["input_ids"]) :] == IGNORE_INDEX).all()
    assert batch["pixel_values"].shape[0] == 4


def test_lora_only_on_language_model_projections():
    model, _ = build_tiny_internvl([QUESTION])
    wrapped = apply_lora(model, LoRASettings(r=4, alpha=8, dropout=0.0))
    names = lora_module_names(wrapped)
    layers = model.config.text_config.num_hidden_layers
    assert len(names) == layers * len(LLM_PROJECTIONS)
    assert all(".language_model." in n for n in names)
    assert {n.rsplit(".", 1)[1] for n in names} == set(LLM_PROJECTIONS)
    trainable = trainable_parameter_names(wrapped)
    assert trainable and all("lora_" in n and ".language_model." in n for n in trainable)
    vision = [p for n, p in wrapped.named_parameters() if "vision_tower" in n or "multi_modal_projector" in n]
    assert vision and not any(p.requires_grad for p in vision)
    with pytest.raises(ValueError, match="projections"):
        LoRASettings(projections=("fc1",))


def test_lora_training_lowers_the_loss_and_the_adapter_reloads_identically(tiny_folder, tmp_path):
    model, processor = load_vlm(tiny_folder, dtype="float32")
    conv = Conversation([os.path.join(tmp_path, "cam.png")], QUESTION, ANSWER, "drivelm", "x")
    from PIL import Image

    Image.fromarray(camera(3)).save(conv.images[0])
    batch = collate([encode_example(processor, conv.images, QUESTION, ANSWER, NO_TILES, 512)], 1)
    with torch.no_grad():
        before = float(answer_loss(model, batch))
        base_logits = model(**batch).logits
    cfg = VLMTrainConfig(
        model=tiny_folder,
        epochs=2,
        lr=3e-2,
        lora_r=8,
        lora_alpha=16,
        lora_dropout=0.0,
        batch_size=1,
        grad_accum=1,
        warmup_ratio=0.0,
        bf16=False,
        gradient_checkpointing=True,
        crop_to_patches=False,
        max_patches=1,
        device="cpu",
    )
    info = train_vlm_lora([conv] * 4, cfg, str(tmp_path / "run"), model, processor, progress=False)
    trained = info["model"].eval()
    assert info["steps"] == 8 and len(info["losses"]) == 8
    with torch.no_grad():
        after = float(answer_loss(trained, batch))
        trained_logits = trained(**batch).logits
    assert after < 0.25 * before, (before, after, info["losses"])
    log = [json.loads(line) for line in open(tmp_path / "run" / "train_log.jsonl")]
    assert [r["step"] for r in log] == list(range(1, 9))
    # a fresh base model + the saved adapter gives the trained model's outputs, and they differ from the base
    fresh, _ = load_vlm(tiny_folder, dtype="float32")
    reloaded = load_adapter(fresh, info["adapter"]).eval()
    with torch.no_grad():
        reloaded_logits = reloaded(**batch).logits
    assert torch.allclose(reloaded_logits, trained_logits, atol=1e-5)
    assert not torch.allclose(reloaded_logits, base_logits, atol=1e-3)
    assert not any(p.requires_grad for p in reloaded.parameters())
    assert read_json(os.path.join(info["adapter"], "cophy_vlm.json"))["base_model"] == tiny_folder


def test_bf16_step_runs(tiny_folder, tmp_path):
    model, processor = load_vlm(tiny_folder, dtype="float32")
    conv = Conversation([], QUESTION, ANSWER, "nuscenes_qa")
    cfg = VLMTrainConfig(model=tiny_folder, max_steps=1, grad_accum=1, bf16=True, gradient_checkpointing=False)
    info = train_vlm_lora([conv], cfg, str(tmp_path / "run"), model, processor, progress=False)
    assert info["steps"] == 1 and np.isfinite(info["losses"][0])
    assert next(p for n, p in info["model"].named_parameters() if "vision_tower" in n).dtype == torch.bfloat16


def test_config_defaults_follow_the_paper():
    cfg = VLMTrainConfig()
    assert (cfg.epochs, cfg.lr, cfg.model) == (5, 2e-4, "OpenGVLab/InternVL3-8B-hf")
    assert cfg.bf16 and cfg.gradient_checkpointing
    with pytest.raises(ValueError, match="VLMTrainConfig.epochs"):
        VLMTrainConfig(epochs=0)


def test_loading_without_weights_fails_fast_and_names_the_model(monkeypatch, tmp_path):
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    with pytest.raises(VLMUnavailableError) as info:
        load_vlm("cophy-tests/no-such-internvl")
    message = str(info.value)
    assert "cophy-tests/no-such-internvl" in message and "HF_HUB_OFFLINE" in message and "--model" in message
    with pytest.raises(VLMUnavailableError, match="config.json"):
        load_vlm(str(tmp_path))


def test_cli_vlm_train_on_a_llava_style_file(tiny_folder, tmp_path):
    from PIL import Image

    from cophy_agent.cli import main

    Image.fromarray(camera(5)).save(tmp_path / "frame.png")
    data = [
        {
            "id": "s1",
            "image": "frame.png",
            "conversations": [{"from": "human", "value": "<image>\n" + QUESTION}, {"from": "gpt", "value": ANSWER}],
        }
    ]
    (tmp_path / "drivegpt4.json").write_text(json.dumps(data))
    out = tmp_path / "run"
    args = ["vlm-train", "--source", f"drivegpt4={tmp_path / 'drivegpt4.json'}", "--model", tiny_folder]
    args += ["--out", str(out), "--max-steps", "2", "--grad-accum", "1", "--no-bf16", "--no-tiles", "--quiet"]
    assert main(args) == 0
    assert os.path.isfile(out / "adapter" / "adapter_config.json")
    assert len(open(out / "mix.jsonl").readlines()) == 1
    assert main(["vlm-train", "--source", "drivelm=/nowhere/v1_0_train_nus.json", "--out", str(out)]) == 2
