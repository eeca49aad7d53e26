"""On-disk cache of decoded or recorded video banks, as npz files keyed by a content hash.

The key hashes everything that determines the array (source paths with their sizes and
modification times, image size, frame count, grayscale, a format version), so a changed file
or setting misses the cache instead of returning stale frames. Writes go to a temporary file
and are renamed into place, so concurrent processes never read a half-written cache.
"""
from __future__ import annotations

import hashlib
import json
import os
import tempfile
import zipfile
from typing import Any, Callable

import numpy as np

FORMAT_VERSION = 1


def default_dir() -> str:
    """`$MJX_INFOPOWER_CACHE` if set (read at call time), else `~/.cache/mjx_infopower`."""
    return os.environ.get("MJX_INFOPOWER_CACHE") or os.path.join(
        os.path.expanduser("~"), ".cache", "mjx_infopower")


def key(parts: dict[str, Any]) -> str:
    """Hex digest of a JSON-serialisable description of what a cached array depends on."""
    blob = json.dumps({"version": FORMAT_VERSION, **parts}, sort_keys=True, default=str)
    return hashlib.sha256(blob.encode()).hexdigest()[:24]


def file_stamp(path: str) -> list:
    """[path, size, mtime_ns]: what a cache key needs to know about one source file."""
    st = os.stat(path)
    return [os.path.abspath(path), st.st_size, st.st_mtime_ns]


def path_for(cache_dir: str | None, prefix: str, digest: str) -> str:
    return os.path.join(cache_dir or default_dir(), f"{prefix}-{digest}.npz")


def load(path: str) -> dict[str, np.ndarray] | None:
    """The arrays of a cache file, or None when it is missing or unreadable."""
    if not os.path.exists(path):
        return None
    try:
        with np.load(path, allow_pickle=False) as data:
            return {k: data[k] for k in data.files}
    except (OSError, ValueError, EOFError, KeyError, zipfile.BadZipFile):
        return None  # a corrupt or truncated entry (npz = zip: bad CRC, cut short) is rebuilt


def save(path: str, **arrays: np.ndarray) -> None:
    """Write arrays atomically (temporary file in the same folder, then rename)."""
    os.makedirs(os.path.dirname(path), exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=os.path.dirname(path), suffix=".tmp.npz")
    try:
        with os.fdopen(fd, "wb") as f:
            np.savez(f, **arrays)
        os.chmod(tmp, 0o644)  # mkstemp makes 0600; a cache is shareable
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.remove(tmp)
        raise


def cached(path: str, build: Callable[[], dict[str, np.ndarray]]) -> tuple[dict[str, np.ndarray], bool]:
    """(arrays, hit): load `path`, or call `build()` and save its arrays there."""
    arrays = load(path)
    if arrays is not None:
        return arrays, True
    arrays = build()
    save(path, **arrays)
    return arrays, False
