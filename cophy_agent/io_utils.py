"""Atomic file writes (write to a temporary file in the same folder, then rename) and the comparison of
settings stored beside a resumable job."""

from __future__ import annotations

import gzip
import json
import os
import pickle
import tempfile
import zlib
from typing import Any, Callable, Dict


def _atomic_write(path: str, write) -> str:
    folder = os.path.dirname(os.path.abspath(path))
    os.makedirs(folder, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=folder, prefix="." + os.path.basename(path) + ".", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as handle:
            write(handle)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return path


def atomic_write_bytes(path: str, data: bytes) -> str:
    return _atomic_write(path, lambda h: h.write(data))


def atomic_write_text(path: str, text: str) -> str:
    return atomic_write_bytes(path, text.encode("utf-8"))


def dump_gzip_pickle(path: str, obj: Any, compresslevel: int = 1) -> str:
    """Gzip pickle (NAVSIM's cache format: compresslevel 1), written atomically."""
    return atomic_write_bytes(path, gzip.compress(pickle.dumps(obj, protocol=pickle.HIGHEST_PROTOCOL), compresslevel))


def load_gzip_pickle(path: str) -> Any:
    """The object pickled in the gzip file ``path``; a truncated or corrupt file raises an error naming it."""
    try:
        with gzip.open(path, "rb") as handle:
            return pickle.load(handle)
    except (EOFError, gzip.BadGzipFile, pickle.UnpicklingError, zlib.error) as err:
        raise ValueError(
            f"{path} is truncated or corrupt ({type(err).__name__}: {err}); delete it and rerun the step that "
            "wrote it (cophy synth for scene files, cophy cache for the feature cache)"
        ) from err


def describe_changes(before: Dict, now: Dict, ignore: Callable[[str], bool] = lambda key: False, limit: int = 6) -> str:
    """``"key: old -> new, ..."`` for the keys whose values differ (``ignore``d keys skipped; at most ``limit``
    listed, then a count); empty when nothing differs."""
    changed = sorted(k for k in set(before) | set(now) if not ignore(k) and before.get(k) != now.get(k))
    text = ", ".join(f"{k}: {before.get(k)!r} -> {now.get(k)!r}" for k in changed[:limit])
    return text + (f" and {len(changed) - limit} more" if len(changed) > limit else "")


def read_json(path: str) -> Any:
    """The JSON document at ``path`` (the file closed after reading)."""
    with open(path) as handle:
        return json.load(handle)
