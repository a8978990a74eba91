"""Atomic file writes (write to a temporary file in the same folder, then rename), the readers of the on-disk
artifacts (a missing, truncated or foreign file raises ``FileNotFoundError`` / ``ValueError`` naming the file and
the command that rebuilds it) and the comparison of settings stored beside a resumable job."""

from __future__ import annotations

import gzip
import json
import os
import pickle
import tempfile
import zipfile
import zlib
from typing import Any, Callable, Dict, Optional, Sequence


def _status_mib(field: str) -> Optional[float]:
    """A memory field of /proc/self/status (``VmHWM``, ``VmRSS``) in MiB; None where there is no such file."""
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith(field + ":"):
                    return float(line.split()[1]) / 1024.0  # kB
    except OSError:
        pass
    return None


def rss_mib() -> Optional[float]:
    """This process's resident memory now (MiB; VmRSS), None off Linux."""
    return _status_mib("VmRSS")


def max_rss_mib() -> float:
    """This process's peak resident memory (MiB): VmHWM of /proc/self/status on Linux, which starts afresh at exec
    (``ru_maxrss`` keeps the forking parent's peak across fork + exec, so a child of a big benchmark process
    reported the parent's), else ``ru_maxrss`` (KiB on Linux, bytes on macOS)."""
    peak = _status_mib("VmHWM")
    if peak is not None:
        return peak
    import resource
    import sys

    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return peak / 2**20 if sys.platform == "darwin" else peak / 1024.0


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


GZIP_PICKLE_FIX = "rerun the step that wrote it (cophy synth for scene files, cophy cache for the feature cache)"


def _missing(path: str, fix: str) -> FileNotFoundError:
    return FileNotFoundError(f"{path} does not exist; {fix}")


def load_gzip_pickle(path: str, fix: str = GZIP_PICKLE_FIX) -> Any:
    """The object pickled in the gzip file ``path``; a missing, truncated or corrupt file, or one pickled by
    another version of the package, raises an error naming it and ``fix`` (the command that rewrites it)."""
    if not os.path.isfile(path):
        raise _missing(path, fix)
    try:
        with gzip.open(path, "rb") as handle:
            return pickle.load(handle)
    except (EOFError, gzip.BadGzipFile, pickle.UnpicklingError, zlib.error) as err:
        raise ValueError(f"{path} is truncated or corrupt ({type(err).__name__}: {err}); delete it and {fix}") from err
    except (AttributeError, ImportError) as err:  # a class that moved or was renamed since the file was written
        raise ValueError(
            f"{path} was written by another version of cophy_agent ({type(err).__name__}: {err}); delete it and {fix}"
        ) from err


def read_json(path: str, fix: str = "") -> Any:
    """The JSON document at ``path`` (the file closed after reading); a missing or unparsable (truncated) file
    raises an error naming it, with ``fix`` (what rewrites it) when given."""
    then = f"; {fix}" if fix else ""
    if fix and not os.path.isfile(path):
        raise _missing(path, fix)
    try:
        with open(path, encoding="utf-8") as handle:
            return json.load(handle)
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise ValueError(f"{path} is truncated or not JSON ({type(err).__name__}: {err}){then}") from err


def json_fields(doc: Any, path: str, fields: Sequence[str], fix: str) -> Dict:
    """``doc`` (read from ``path``) if it is an object holding every one of ``fields``; else a ValueError naming the
    file, what it lacks and ``fix`` (a file of another format version)."""
    if not isinstance(doc, dict):
        raise ValueError(f"{path} holds a JSON {type(doc).__name__}, not an object (another format?); {fix}")
    missing = [f for f in fields if f not in doc]
    if missing:
        raise ValueError(f"{path} lacks {missing} (written by another version?); {fix}")
    return doc


def load_npy(path: str, fix: str, mmap_mode: Optional[str] = None) -> Any:
    """The array in the .npy file ``path`` (no pickled objects); missing, truncated or not an array: an error
    naming the file and ``fix``."""
    import numpy as np

    if not os.path.isfile(path):
        raise _missing(path, fix)
    try:
        return np.load(path, mmap_mode=mmap_mode, allow_pickle=False)
    except (ValueError, EOFError) as err:
        raise ValueError(
            f"{path} is truncated or not a .npy array ({type(err).__name__}: {err}); delete it and {fix}"
        ) from err


def load_torch(path: str, fix: str, mmap: bool = False) -> Any:
    """``torch.load(path, weights_only=True)`` on the CPU (``mmap``: the weights stay on disk where torch can);
    a missing, truncated or foreign file raises an error naming it and ``fix``."""
    import torch

    if not os.path.isfile(path):
        raise _missing(path, fix)
    try:
        if mmap:
            try:
                return torch.load(path, map_location="cpu", weights_only=True, mmap=True)
            except (TypeError, RuntimeError):  # torch < 2.1 has no mmap; a legacy or damaged file: read it plainly
                pass
        return torch.load(path, map_location="cpu", weights_only=True)
    except (RuntimeError, EOFError, pickle.UnpicklingError, zipfile.BadZipFile) as err:
        first = str(err).strip().split("\n")[0][:300]
        raise ValueError(
            f"{path} is truncated or not a torch checkpoint ({type(err).__name__}: {first}); {fix}"
        ) from err


def describe_changes(before: Dict, now: Dict, ignore: Callable[[str], bool] = lambda key: False, limit: int = 6) -> str:
    """``"key: old -> new, ..."`` for the keys whose values differ (``ignore``d keys skipped; at most ``limit``
    listed, then a count); empty when nothing differs."""
    changed = sorted(k for k in set(before) | set(now) if not ignore(k) and before.get(k) != now.get(k))
    text = ", ".join(f"{k}: {before.get(k)!r} -> {now.get(k)!r}" for k in changed[:limit])
    return text + (f" and {len(changed) - limit} more" if len(changed) > limit else "")
