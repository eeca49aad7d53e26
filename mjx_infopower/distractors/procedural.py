"""Built-in procedural background videos with natural-image-like statistics.

No video data set can be downloaded here, so the default "natural" distractor uses videos made
from a seed: colour noise with a 1/f amplitude spectrum (the power law of natural images,
power ~ 1/f^2), correlated across channels (a luminance field plus weaker chroma fields),
drifting smoothly (a Fourier phase shift per frame) and slowly morphing (a rotation between two
independent noise fields, which keeps the spectrum), with a few soft blobs moving along smooth
paths on top. Consecutive frames are strongly correlated, as in the paper's ILSVRC videos.

Cost: NumPy FFTs, about 0.1 s per 100-frame 64x64 video on one CPU core, so `cached_videos`
keeps them on disk (keyed by seed, indices, sizes and this file's source).
Video `i` of a seed is drawn from `np.random.default_rng([seed, i])`, so train and test splits
(disjoint index sets) use different seeds, and a video does not depend on how many are made.
"""
from __future__ import annotations

import hashlib
from typing import Sequence

import numpy as np

from mjx_infopower.distractors import cache, convert


def _noise_fields(rng: np.random.Generator, size: int) -> np.ndarray:
    """complex [2, 3, S, S]: two independent 1/f^beta spectra for each of 3 colour fields."""
    fy = np.fft.fftfreq(size)[:, None]
    fx = np.fft.fftfreq(size)[None, :]
    f = np.sqrt(fx**2 + fy**2)
    f[0, 0] = 1.0
    beta = rng.uniform(0.9, 1.3)  # amplitude exponent; natural images sit near 1
    amp = f**-beta
    amp[0, 0] = 0.0
    spec = rng.normal(size=(2, 3, size, size)) + 1j * rng.normal(size=(2, 3, size, size))
    return spec * amp


def _drift(rng: np.random.Generator, frames: int, size: int) -> np.ndarray:
    """float [F, 2]: smooth camera-like drift in pixels (constant velocity plus a slow wobble)."""
    t = np.arange(frames, dtype=np.float64)
    angle = rng.uniform(0, 2 * np.pi)
    speed = rng.uniform(0.1, 0.6) * size / 64  # pixels per agent step
    wobble = rng.uniform(0, 3, size=2) * size / 64
    omega = rng.uniform(0.02, 0.08, size=2)
    phase = rng.uniform(0, 2 * np.pi, size=2)
    dx = speed * np.cos(angle) * t + wobble[0] * np.sin(omega[0] * t + phase[0])
    dy = speed * np.sin(angle) * t + wobble[1] * np.sin(omega[1] * t + phase[1])
    return np.stack([dx, dy], -1)


def _texture(rng: np.random.Generator, frames: int, size: int) -> np.ndarray:
    """float [F, S, S, 3] in roughly [0, 255]: drifting, morphing correlated 1/f colour noise."""
    spec = _noise_fields(rng, size)
    d = _drift(rng, frames, size)
    fy = np.fft.fftfreq(size)[:, None]
    fx = np.fft.fftfreq(size)[None, :]
    shift = np.exp(-2j * np.pi * (fx[None] * d[:, 0, None, None] + fy[None] * d[:, 1, None, None]))
    theta = rng.uniform(0.01, 0.04) * np.arange(frames)  # slow morph, radians per step
    mixed = (np.cos(theta)[:, None, None, None] * spec[0][None]
             + np.sin(theta)[:, None, None, None] * spec[1][None])  # [F, 3, S, S]
    fields = np.fft.ifft2(mixed * shift[:, None]).real
    fields /= fields[:, 0].std() + 1e-8
    lum, chroma = fields[:, 0], fields[:, 1:]  # chroma fields weaker, as in natural images
    mean = rng.uniform(50, 200, size=3)
    mixing = rng.uniform(0.15, 0.45, size=(3, 2)) * rng.choice([-1, 1], size=(3, 2))
    contrast = rng.uniform(25, 55)
    rgb = lum[..., None] + np.einsum("fkhw,ck->fhwc", chroma / (chroma.std() + 1e-8), mixing)
    return mean + contrast * rgb


def _blobs(rng: np.random.Generator, frames: int, size: int, image: np.ndarray) -> np.ndarray:
    """Paint 1-4 soft ellipses moving on smooth periodic paths over `image` [F, S, S, 3]."""
    t = np.arange(frames, dtype=np.float64)[:, None, None]
    yy, xx = np.mgrid[0:size, 0:size].astype(np.float64)
    for _ in range(rng.integers(1, 5)):
        c0 = rng.uniform(0, size, size=2)
        amp = rng.uniform(0.1, 0.4, size=2) * size
        omega = rng.uniform(0.01, 0.06, size=2)
        phase = rng.uniform(0, 2 * np.pi, size=2)
        cx = c0[0] + amp[0] * np.sin(omega[0] * t + phase[0])
        cy = c0[1] + amp[1] * np.sin(omega[1] * t + phase[1])
        rx, ry = rng.uniform(0.06, 0.22, size=2) * size
        r2 = ((xx[None] - cx) / rx) ** 2 + ((yy[None] - cy) / ry) ** 2
        alpha = (1.0 / (1.0 + np.exp(np.minimum(6.0 * (r2 - 1.0), 50.0))))[..., None]  # soft edge, [F, S, S, 1]
        colour = rng.uniform(0, 255, size=3)
        shade = 1.0 + 0.25 * (image - image.mean()) / (image.std() + 1e-8)  # keep some texture
        image = (1 - alpha) * image + alpha * colour * shade
    return image


def video(seed: int, index: int, frames: int, size: int) -> np.ndarray:
    """uint8 [F, S, S, 3]: procedural video `index` of `seed`."""
    rng = np.random.default_rng([int(seed), int(index)])
    image = _blobs(rng, frames, size, _texture(rng, frames, size))
    return np.clip(np.round(image), 0, 255).astype(np.uint8)


def videos(seed: int, indices: Sequence[int], frames: int, size: int,
           grayscale: bool = False) -> np.ndarray:
    """uint8 [V, F, S, S, 3]: the procedural videos `indices` of `seed` (grey: 3 equal channels)."""
    if frames < 1 or size < 1:
        raise ValueError(f"frames and size must be >= 1, got frames={frames}, size={size}")
    out = np.stack([video(seed, i, frames, size) for i in indices]) if len(indices) else \
        np.zeros((0, frames, size, size, 3), np.uint8)
    return convert.to_grayscale(out) if grayscale else out


def cached_videos(seed: int, indices: Sequence[int], frames: int, size: int,
                  grayscale: bool = False, cache_dir: str | None = None) -> np.ndarray:
    """`videos(...)`, loaded from the disk cache when the same videos were made before."""
    with open(__file__, "rb") as f:
        code = hashlib.sha256(f.read()).hexdigest()[:16]
    digest = cache.key({"source": "procedural", "seed": int(seed), "indices": [int(i) for i in indices],
                        "frames": frames, "size": size, "code": code})
    arrays, _ = cache.cached(cache.path_for(cache_dir, "procedural", digest),
                             lambda: {"videos": videos(seed, indices, frames, size)})
    return convert.to_grayscale(arrays["videos"]) if grayscale else arrays["videos"]
