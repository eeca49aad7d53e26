"""Host-side helpers shared by the video sources: frame conversion, fixed length, splits.

All NumPy/OpenCV, run once when a distractor is made; nothing here runs per step.
"""
from __future__ import annotations

from typing import Sequence

import cv2
import numpy as np

SPLITS = ("train", "test", "all")


def to_grayscale(frames: np.ndarray) -> np.ndarray:
    """uint8 [..., 3] RGB -> uint8 [..., 3] with three equal channels (ITU-R 601 luma, as
    OpenCV's RGB2GRAY; the Kinetics setting of the paper's Table 2)."""
    f = frames.astype(np.float32)
    y = 0.299 * f[..., 0] + 0.587 * f[..., 1] + 0.114 * f[..., 2]
    y = np.clip(np.round(y), 0, 255).astype(np.uint8)
    return np.repeat(y[..., None], 3, axis=-1)


def square_resize(image: np.ndarray, size: int) -> np.ndarray:
    """Centre-crop an [H, W, 3] image to a square, then resize it to [size, size, 3] (area
    interpolation when shrinking, so high frequencies are averaged rather than aliased)."""
    h, w = image.shape[:2]
    s = min(h, w)
    y0, x0 = (h - s) // 2, (w - s) // 2
    crop = image[y0:y0 + s, x0:x0 + s]
    if s == size:
        return np.ascontiguousarray(crop)
    interp = cv2.INTER_AREA if s > size else cv2.INTER_LINEAR
    return cv2.resize(crop, (size, size), interpolation=interp)


def fix_length(frames: np.ndarray, length: int) -> np.ndarray:
    """[N, ...] -> [length, ...]: truncate a long video, loop a short one."""
    n = frames.shape[0]
    if n < 1:
        raise ValueError("cannot fix the length of a video with no frames")
    if n >= length:
        return frames[:length]
    return frames[np.arange(length) % n]


def shift_sideways(frames: np.ndarray, pixels: int) -> np.ndarray:
    """[..., H, W, C] shifted right by `pixels` (left if negative), edge columns repeated."""
    if pixels == 0:
        return frames
    w = frames.shape[-2]
    src = np.clip(np.arange(w) - pixels, 0, w - 1)
    return frames[..., src, :]


def split_indices(n: int, split: str, test_fraction: float, seed: int) -> np.ndarray:
    """Indices of `split` among n items already sorted by name: a seeded permutation, the
    first round(n * test_fraction) of it are test (the paper holds out 50 of 250 videos)."""
    if split not in SPLITS:
        raise ValueError(f"unknown split {split!r}; choose one of {SPLITS} "
                         "(or 'train+test' in distractors.make: both in one bank)")
    if not 0.0 <= test_fraction < 1.0:
        raise ValueError(f"test_fraction must be in [0, 1), got {test_fraction}")
    if split == "all":
        return np.arange(n)
    perm = np.random.default_rng(int(seed)).permutation(n)
    n_test = int(round(n * test_fraction))
    if test_fraction > 0 and n >= 2:
        n_test = min(max(n_test, 1), n - 1)  # keep both splits non-empty when possible
    chosen = perm[:n_test] if split == "test" else perm[n_test:]
    return np.sort(chosen)


def stack(videos: Sequence[np.ndarray]) -> np.ndarray:
    """Stack same-shape uint8 videos [F, S, S, 3] into [V, F, S, S, 3]."""
    return np.stack([np.asarray(v, np.uint8) for v in videos])
