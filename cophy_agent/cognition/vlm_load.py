"""Loading the VLM teacher (InternVL3 through transformers) from a local folder or the Hugging Face cache.

Without weights it fails fast, before any download attempt, with the model id/path and how to get it.
"""

from __future__ import annotations

import os
from typing import Optional, Tuple

DEFAULT_VLM = "OpenGVLab/InternVL3-8B-hf"
DTYPES = ("bfloat16", "float16", "float32")


class VLMUnavailableError(FileNotFoundError):
    """The VLM's weights are neither a local folder nor cached, and downloading is off (or failed)."""


def hub_offline() -> bool:
    return os.environ.get("HF_HUB_OFFLINE", "").strip().lower() in ("1", "true", "yes", "on")


def _cached(repo_id: str) -> bool:
    try:
        from huggingface_hub import try_to_load_from_cache
    except ImportError:
        return False
    try:
        found = try_to_load_from_cache(repo_id, "config.json")
    except Exception:  # malformed repo ids raise HFValidationError
        return False
    return isinstance(found, str) and os.path.isfile(found)


def _how_to_fix(model: str) -> str:
    return (
        f"download it where the hub is reachable (`hf download {model} --local-dir DIR`) and pass "
        "--model DIR (any local InternVL folder with config.json works), or unset HF_HUB_OFFLINE to let "
        "transformers download it"
    )


def resolve_vlm_source(model: str) -> str:
    """``model`` if it can be loaded: a local folder with config.json, a cached hub id, or a hub id while online."""
    if not model:
        raise ValueError(f"VLM model is empty; pass a local folder or a hub id such as {DEFAULT_VLM}")
    if os.path.exists(model):
        if not os.path.isfile(os.path.join(model, "config.json")):
            raise VLMUnavailableError(f"VLM folder {model!r} has no config.json; it is not a transformers model folder")
        return model
    if _cached(model):
        return model
    if hub_offline():
        raise VLMUnavailableError(
            f"VLM weights {model!r} are not available: not a local folder and not in the Hugging Face cache, "
            f"and HF_HUB_OFFLINE=1 forbids downloading. Fix: {_how_to_fix(model)}"
        )
    return model


def torch_dtype(name: str):
    import torch

    if name not in DTYPES:
        raise ValueError(f"dtype must be one of {list(DTYPES)}, got {name!r}")
    return getattr(torch, name)


def require_internvl() -> None:
    """transformers with InternVL (``InternVLForConditionalGeneration``, 4.52 and later), else a clear error."""
    try:
        from transformers import InternVLForConditionalGeneration  # noqa: F401
    except ImportError:
        import transformers

        raise ImportError(
            f"transformers {transformers.__version__} has no InternVL; the VLM teacher needs transformers>=4.56 "
            "(pip install 'cophy-agent[vlm]')"
        ) from None


def _dtype_kwarg(name: str) -> dict:
    import transformers

    major, minor = (int(v) for v in transformers.__version__.split(".")[:2])
    return {"dtype" if (major, minor) >= (4, 56) else "torch_dtype": torch_dtype(name)}


def load_vlm(model: str = DEFAULT_VLM, dtype: str = "bfloat16", device: str = "cpu") -> Tuple[object, object]:
    """(model, processor) of an image-text-to-text VLM (InternVL3 by default), in eval mode on ``device``."""
    source = resolve_vlm_source(model)
    require_internvl()
    from transformers import AutoModelForImageTextToText, AutoProcessor

    local = os.path.isdir(source) or hub_offline()
    try:
        processor = AutoProcessor.from_pretrained(source, local_files_only=local)
        net = AutoModelForImageTextToText.from_pretrained(source, local_files_only=local, **_dtype_kwarg(dtype))
    except OSError as error:
        raise VLMUnavailableError(f"could not load VLM {model!r} ({error}). Fix: {_how_to_fix(model)}") from error
    return net.to(device).eval(), processor


def pick_device(device: Optional[str] = None) -> str:
    """``device`` or, for ``auto``/None, cuda when available else cpu."""
    import torch

    if device in (None, "", "auto"):
        return "cuda" if torch.cuda.is_available() else "cpu"
    return device
