"""Caption generation for the cognitive priors: a teacher describes the front cameras of every token.

Teachers: the embedded one (``synthetic``: the synthetic world's ground-truth description) and the frozen,
fine-tuned VLM (``vlm``).  Captions are appended as JSON lines (flushed and fsync'ed per token) to
``<captions_dir>/captions.shard<i>of<n>.jsonl``; a rerun skips every token found in any caption file of the
folder, so an interrupted run resumes where it stopped, and ``--shard i/n`` workers split the tokens by a
stable hash.  :func:`build_store_from_captions` then encodes the texts with a TextEncoder into the prior store.
"""

from __future__ import annotations

import glob
import hashlib
import json
import os
import time
from typing import Dict, List, Optional, Sequence, Tuple

import numpy as np
from tqdm import tqdm

from cophy_agent.cognition.prior_store import PriorStore, write_prior_store
from cophy_agent.cognition.text_encoder import TextEncoder
from cophy_agent.io_utils import atomic_write_text

CAPTION_PROMPT = (
    "You see the ego vehicle's front-left, front and front-right cameras. Describe the driving scene for "
    "planning, in a few sentences: the traffic lights and traffic signs and their state; the road topology "
    "(lanes, junctions, crossings, curves); the other agents that matter (vehicles, pedestrians, cyclists) "
    "and what they do; and the manoeuvre the ego vehicle intends to make next."
)
FRONT_CAMERAS = ("cam_l0", "cam_f0", "cam_r0")
CAPTION_GLOB = "captions*.jsonl"


# ----------------------------------------------------------------------------- shards
def parse_shard(text: str) -> Tuple[int, int]:
    """``"i/n"`` -> (i, n) with 0 <= i < n."""
    try:
        i, n = (int(v) for v in text.split("/"))
    except ValueError:
        raise ValueError(f"--shard must look like i/n (e.g. 0/4), got {text!r}") from None
    if n <= 0 or not 0 <= i < n:
        raise ValueError(f"--shard i/n needs 0 <= i < n, got {text!r}")
    return i, n


def shard_of(token: str, num_shards: int) -> int:
    """The shard of a token: a stable hash, so every worker agrees whatever order it lists tokens in."""
    return int(hashlib.md5(token.encode("utf-8")).hexdigest()[:8], 16) % num_shards


def shard_tokens(tokens: Sequence[str], shard: Tuple[int, int]) -> List[str]:
    i, n = shard
    return [t for t in tokens if shard_of(t, n) == i]


def caption_file(captions_dir: str, shard: Tuple[int, int]) -> str:
    return os.path.join(captions_dir, f"captions.shard{shard[0]}of{shard[1]}.jsonl")


# ----------------------------------------------------------------------------- sources
class CaptionSource:
    """Tokens and their front-camera images from NAVSIM-like scene loaders (duck-typed).

    A loader needs ``tokens`` and ``get_agent_input_from_token(token)`` returning an AgentInput whose last
    ``cameras`` entry (the current frame) holds the named cameras with ``.image`` (H, W, 3) uint8 arrays: NAVSIM's
    ``SceneLoader`` and the synthetic world's loader both do.  ``references`` are ground-truth texts per token
    (the embedded teacher's captions), when known.
    """

    def __init__(
        self, loaders: Sequence, cameras: Sequence[str] = FRONT_CAMERAS, references: Optional[Dict[str, str]] = None
    ):
        self.cameras = tuple(cameras)
        self.references = dict(references or {})
        self._loader_of: Dict[str, object] = {}
        self.tokens: List[str] = []
        for loader in loaders:
            for token in loader.tokens:
                if token in self._loader_of:
                    raise ValueError(f"token {token} appears in two loaders")
                self._loader_of[token] = loader
                self.tokens.append(token)

    def agent_input(self, token: str):
        """The token's AgentInput (ego statuses, and the sensors its loader was built with)."""
        return self._loader_of[token].get_agent_input_from_token(token)

    def images(self, token: str) -> List:
        """The current frame's images of ``cameras``, each (H, W, 3) uint8 RGB."""
        frame = self.agent_input(token).cameras[-1]
        out = []
        for name in self.cameras:
            image = getattr(getattr(frame, name, None), "image", None)
            if image is None:
                raise ValueError(
                    f"token {token}: camera {name} has no image; load it in the scene loader's sensor_config "
                    f"(the current frame of {', '.join(self.cameras)})"
                )
            out.append(image)
        return out

    def reference(self, token: str) -> str:
        if token not in self.references:
            raise KeyError(f"token {token} has no reference description (the synthetic teacher needs one)")
        return self.references[token]


def synthetic_source(dataset, splits: Sequence[str], cameras: Sequence[str] = FRONT_CAMERAS) -> CaptionSource:
    """The tokens of ``splits`` of a SyntheticDataset, their front cameras and ground-truth descriptions."""
    from cophy_agent.navsim_api.training_scenes import current_frame_cameras

    sensor_config = current_frame_cameras(cameras, dataset.world_config.num_history_frames)
    loaders, references = [], {}
    for split in splits:
        records = dataset.records(split)
        references.update({r.token: r.description for r in records})
        loaders.append(dataset.loader(split, sensor_config))
    return CaptionSource(loaders, cameras, references)


def navsim_source(
    split: str, logs: str = "all", overrides: Sequence[str] = (), cameras: Sequence[str] = FRONT_CAMERAS
) -> CaptionSource:
    """The tokens of NAVSIM's ``train_test_split=<split>`` (``navsim_api.training_scenes``: NAVSIM's training
    config, a log set, Hydra ``overrides``) with the current frame's ``cameras``; no reference texts."""
    from cophy_agent.navsim_api.training_scenes import training_scene_loader

    return CaptionSource([training_scene_loader(split, logs, overrides, cameras)], cameras)


# ----------------------------------------------------------------------------- teachers
class SyntheticTeacher:
    """The embedded teacher: the ground-truth scene description stands in for the VLM's caption."""

    teacher_id = "synthetic:ground-truth"

    def caption(self, token: str, source: CaptionSource) -> str:
        return source.reference(token)


class TemplateTeacher:
    """Not a VLM: a fixed sentence from the log's driving command and ego status, for checking the priors'
    plumbing (sharding, resume, the prior store, training on NAVSIM data) where no VLM is at hand.  Its captions
    say nothing of the scene; never report them as the paper's teacher."""

    teacher_id = "template:driving-command+ego-status (not a VLM)"

    def caption(self, token: str, source: CaptionSource) -> str:
        from cophy_agent.synthetic.scenarios import COMMANDS

        status = source.agent_input(token).ego_statuses[-1]
        command = np.asarray(status.driving_command).reshape(-1)
        if command.shape != (len(COMMANDS),):
            raise ValueError(f"{token}: driving_command must be one-hot of {len(COMMANDS)}, got {command.tolist()}")
        speed = float(np.hypot(*np.asarray(status.ego_velocity, dtype=np.float64)[:2]))
        accel = float(np.asarray(status.ego_acceleration, dtype=np.float64)[0])
        trend = "accelerating" if accel > 0.5 else "braking" if accel < -0.5 else "at a steady speed"
        where = {"left": "turn left", "straight": "go straight", "right": "turn right", "unknown": "follow the road"}
        route = where[COMMANDS[int(command.argmax())]]
        return f"The ego vehicle drives at {speed:.1f} m/s, {trend}; the route says {route}."


class VLMCaptioner:
    """The frozen VLM: greedy decoding of its answer to ``prompt`` about the token's front cameras."""

    def __init__(
        self,
        model,
        processor,
        teacher_id: str,
        prompt: str = CAPTION_PROMPT,
        max_new_tokens: int = 160,
        min_new_tokens: int = 0,
        crop_to_patches: bool = True,
        max_patches: int = 6,
    ):
        from cophy_agent.cognition.vlm_inputs import ImageSettings

        self.model, self.processor, self.prompt = model.eval(), processor, prompt
        self.teacher_id = teacher_id
        self.max_new_tokens, self.min_new_tokens = max_new_tokens, min_new_tokens
        self.settings = ImageSettings(crop_to_patches, max_patches)

    def caption(self, token: str, source: CaptionSource) -> str:
        import torch

        from cophy_agent.cognition.vlm_inputs import encode_prompt, to_device

        inputs = encode_prompt(self.processor, source.images(token), self.prompt, self.settings)
        param = next(self.model.parameters())
        inputs = to_device(inputs, param.device, param.dtype)
        with torch.no_grad():
            out = self.model.generate(
                **inputs,
                max_new_tokens=self.max_new_tokens,
                min_new_tokens=self.min_new_tokens,
                do_sample=False,
            )  # (1, L + new)
        new = out[0, inputs["input_ids"].shape[1] :]
        return self.processor.tokenizer.decode(new, skip_special_tokens=True).strip()


def load_vlm_captioner(
    model: str, adapter: str = "", dtype: str = "bfloat16", device: str = "auto", **kwargs
) -> VLMCaptioner:
    """The VLM teacher from a model id/folder and an optional LoRA adapter (merged into the weights)."""
    from cophy_agent.cognition.vlm_load import load_vlm, pick_device
    from cophy_agent.cognition.vlm_lora import load_adapter

    net, processor = load_vlm(model, dtype, pick_device(device))
    teacher_id = f"vlm:{model}"
    if adapter:
        net = load_adapter(net, adapter).merge_and_unload()
        teacher_id += f"+lora:{adapter}"
    return VLMCaptioner(net, processor, teacher_id, **kwargs)


# ----------------------------------------------------------------------------- caption files
def read_captions(captions_dir: str) -> Dict[str, dict]:
    """token -> record of every caption file in the folder (a torn last line, from a crash, is ignored: the next
    ``cophy priors`` captions its token again).  A line in the middle that is not a caption record (JSON with a
    ``token`` and a ``text`` string) raises an error naming the file, the line and the fix."""
    records: Dict[str, dict] = {}
    for path in sorted(glob.glob(os.path.join(captions_dir, CAPTION_GLOB))):
        with open(path, "rb") as handle:
            data = handle.read()
        whole = data[: data.rfind(b"\n") + 1]  # the part after the last newline is torn or empty
        try:
            lines = whole.decode("utf-8").split("\n")
        except UnicodeDecodeError as err:
            raise ValueError(f"{path} is not UTF-8 text ({err}); delete it and rerun `cophy priors`") from None
        for number, line in enumerate(lines[:-1], 1):
            if not line.strip():
                continue
            try:
                record = json.loads(line)
            except json.JSONDecodeError:
                raise ValueError(f"{path}:{number} is not a caption record; fix or delete the line") from None
            if not (
                isinstance(record, dict)
                and isinstance(record.get("token"), str)
                and isinstance(record.get("text"), str)
            ):
                raise ValueError(
                    f"{path}:{number} is not a caption record (a JSON object with a token and a text string; written "
                    "by another version?); fix or delete the line, then rerun `cophy priors` for its token"
                )
            records.setdefault(record["token"], record)
    return records


def _repair_torn_tail(path: str) -> None:
    """Cut a partial last line (a crash mid-write) so appending continues on a line boundary."""
    if not os.path.isfile(path):
        return
    with open(path, "rb+") as handle:
        data = handle.read()
        if data and not data.endswith(b"\n"):
            handle.truncate(data.rfind(b"\n") + 1)


def generate_captions(
    source: CaptionSource,
    teacher,
    captions_dir: str,
    shard: Tuple[int, int] = (0, 1),
    progress: bool = True,
    limit: Optional[int] = None,
) -> Dict:
    """Caption this shard's tokens that no caption file of ``captions_dir`` holds yet; returns counts."""
    os.makedirs(captions_dir, exist_ok=True)
    path = caption_file(captions_dir, shard)
    _repair_torn_tail(path)
    done = read_captions(captions_dir)
    teachers = {r.get("teacher") for r in done.values()}
    if teachers - {teacher.teacher_id}:
        raise ValueError(
            f"{captions_dir} holds captions of teacher(s) {sorted(t for t in teachers if t)}, not "
            f"{teacher.teacher_id!r}; use another --captions-dir or the same teacher"
        )
    mine = shard_tokens(source.tokens, shard)
    pending = [t for t in mine if t not in done]
    todo = pending if limit is None else pending[:limit]
    empty, t0 = 0, time.perf_counter()
    with open(path, "a", encoding="utf-8") as handle:
        for token in tqdm(todo, desc=f"captions {shard[0]}/{shard[1]}", unit="token", disable=not progress):
            text = teacher.caption(token, source)
            if not isinstance(text, str):
                raise TypeError(f"teacher {teacher.teacher_id} returned {type(text).__name__} for {token}, not text")
            empty += not text.strip()
            handle.write(json.dumps({"token": token, "text": text, "teacher": teacher.teacher_id}) + "\n")
            handle.flush()
            os.fsync(handle.fileno())
    seconds = time.perf_counter() - t0
    return {
        "captions_file": path,
        "shard_tokens": len(mine),
        "written": len(todo),
        "skipped": len(mine) - len(pending),
        "remaining": len(pending) - len(todo),
        "empty_captions": empty,
        "seconds": seconds,
        "tokens_per_second": len(todo) / seconds if seconds > 0 else 0.0,
    }


def build_store_from_captions(
    captions_dir: str, tokens: Sequence[str], encoder: TextEncoder, out_dir: str
) -> PriorStore:
    """Encode the captions of ``tokens`` into a prior store at ``out_dir`` (atomic; skipped when up to date)."""
    records = read_captions(captions_dir)
    missing = [t for t in tokens if t not in records]
    if missing:
        raise ValueError(
            f"{len(missing)} of {len(tokens)} tokens have no caption in {captions_dir} (e.g. {missing[:3]}); "
            "run `cophy priors` for the remaining shards first"
        )
    texts = [records[t]["text"] for t in tokens]
    if os.path.isfile(os.path.join(out_dir, "index.json")):
        store = PriorStore(out_dir, expected_encoder=encoder.encoder_id)
        if store.tokens == list(tokens) and store.texts == texts:
            return store
    write_prior_store(out_dir, list(tokens), texts, encoder.encode(texts), encoder.encoder_id)
    teachers = sorted({records[t].get("teacher", "") for t in tokens})
    provenance = {"teachers": teachers, "captions": captions_dir}
    atomic_write_text(os.path.join(out_dir, "teacher.json"), json.dumps(provenance))
    return PriorStore(out_dir, expected_encoder=encoder.encoder_id)
