"""Video banks decoded from a folder of video files or image-sequence folders.

Each entry of `video_dir` is one video: a file OpenCV can decode (mp4, avi, ...) or a folder of
frames (png/jpg/..., sorted by name). Entries are sorted by name and split into train and test
by a seeded permutation (`convert.split_indices`); only the chosen split is decoded, once, with
OpenCV, centre-cropped and resized to S x S, optionally made grey, truncated or looped to a fixed
frame count, and cached on disk keyed by the paths, their sizes and mtimes and the settings.
The paper holds out 50 of its 250 ILSVRC videos for testing (App. A.3).
"""
from __future__ import annotations

import os
import warnings

import cv2
import numpy as np

from mjx_infopower.distractors import cache, convert

IMAGE_EXTENSIONS = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".webp", ".ppm", ".pgm")
# Files data sets ship next to their videos (annotations, archives): not videos, not errors.
NON_VIDEO_EXTENSIONS = (".txt", ".md", ".json", ".csv", ".tsv", ".yaml", ".yml", ".xml", ".npz",
                        ".npy", ".pkl", ".zip", ".tar", ".gz", ".tgz")


class UnreadableVideoError(ValueError):
    """A video file or frame that OpenCV cannot decode; the message names the path."""


def list_entries(video_dir: str) -> list[str]:
    """Sorted paths of the videos in `video_dir`: sub-folders (image sequences) and non-hidden
    files, except loose images and NON_VIDEO_EXTENSIONS (annotations, archives)."""
    if not os.path.exists(video_dir):
        raise FileNotFoundError(f"video_dir does not exist: {video_dir}")
    if not os.path.isdir(video_dir):
        raise NotADirectoryError(f"video_dir is not a folder: {video_dir}")
    entries, loose_images = [], []
    for name in sorted(os.listdir(video_dir)):
        if name.startswith("."):
            continue
        path = os.path.join(video_dir, name)
        if os.path.isdir(path):
            entries.append(path)
        elif name.lower().endswith(IMAGE_EXTENSIONS):
            loose_images.append(path)
        elif os.path.isfile(path) and not name.lower().endswith(NON_VIDEO_EXTENSIONS):
            entries.append(path)
    if not entries:
        hint = (f" ({len(loose_images)} loose images found: put each image sequence in its own "
                "sub-folder)") if loose_images else ""
        raise ValueError(f"no videos or image-sequence folders in video_dir: {video_dir}{hint}")
    return entries


def _resize(frame_bgr: np.ndarray, size: int) -> np.ndarray:
    if frame_bgr.ndim == 2:
        frame_bgr = cv2.cvtColor(frame_bgr, cv2.COLOR_GRAY2BGR)
    elif frame_bgr.shape[2] == 4:
        frame_bgr = cv2.cvtColor(frame_bgr, cv2.COLOR_BGRA2BGR)
    return convert.square_resize(cv2.cvtColor(frame_bgr, cv2.COLOR_BGR2RGB), size)


def decode_video_file(path: str, size: int, frames: int) -> np.ndarray:
    """uint8 [N <= frames, S, S, 3] RGB frames of a video file; raises naming the path."""
    cap = cv2.VideoCapture(path)
    try:
        if not cap.isOpened():
            raise UnreadableVideoError(f"OpenCV cannot open video file: {path}")
        out = []
        while len(out) < frames:
            ok, frame = cap.read()
            if not ok or frame is None:
                break
            out.append(_resize(frame, size))
    finally:
        cap.release()
    if not out:
        raise UnreadableVideoError(f"no decodable frames in video file: {path}")
    return np.stack(out)


def decode_image_folder(path: str, size: int, frames: int, skip_unreadable: bool,
                        skipped: list[str]) -> np.ndarray:
    """uint8 [N <= frames, S, S, 3] frames of an image-sequence folder (sorted by name)."""
    names = sorted(n for n in os.listdir(path)
                   if not n.startswith(".") and n.lower().endswith(IMAGE_EXTENSIONS))
    if not names:
        raise UnreadableVideoError(f"no image frames ({'/'.join(IMAGE_EXTENSIONS)}) in folder: {path}")
    out = []
    for name in names:
        if len(out) >= frames:
            break
        fpath = os.path.join(path, name)
        # IMREAD_COLOR: 8-bit BGR whatever is on disk (16-bit, grey, grey + alpha, BGRA)
        img = cv2.imread(fpath, cv2.IMREAD_COLOR)
        if img is None:
            if not skip_unreadable:
                raise UnreadableVideoError(f"OpenCV cannot read image frame: {fpath}")
            skipped.append(fpath)
            continue
        out.append(_resize(img, size))
    if not out:
        raise UnreadableVideoError(f"no readable image frames in folder: {path}")
    return np.stack(out)


def _decode_all(paths, size, frames, grayscale, skip_unreadable):
    videos, names, skipped = [], [], []
    for path in paths:
        try:
            if os.path.isdir(path):
                v = decode_image_folder(path, size, frames, skip_unreadable, skipped)
            else:
                v = decode_video_file(path, size, frames)
        except UnreadableVideoError:
            if not skip_unreadable:
                raise
            skipped.append(path)
            continue
        videos.append(convert.fix_length(v, frames))
        names.append(os.path.basename(path))
    if skipped:
        _warn_skipped(skipped)
    if not videos:
        raise ValueError(f"nothing decodable among {len(paths)} video(s) of the split in {os.path.dirname(paths[0])}: "
                         f"{[os.path.basename(p) for p in paths]}")
    out = convert.stack(videos)
    if grayscale:
        out = convert.to_grayscale(out)
    return out, names, skipped


def _warn_skipped(skipped, cached: bool = False) -> None:
    warnings.warn(f"skipped {len(skipped)} unreadable video(s)/frame(s)"
                  + (" (when the cache was built)" if cached else "") + f": {list(skipped)}", stacklevel=4)


def load(video_dir: str, size: int = 64, frames: int = 100, grayscale: bool = False,
         split: str = "train", test_fraction: float = 0.2, seed: int = 0,
         num_videos: int | None = None, cache_dir: str | None = None,
         skip_unreadable: bool = False) -> tuple[np.ndarray, list[str], bool]:
    """(uint8 [V, F, S, S, 3], names, cache_hit) for `split` of the videos in `video_dir`.

    `num_videos` keeps only the first that many entries (by name) before splitting.
    """
    entries = list_entries(video_dir)
    if num_videos is not None:
        if num_videos < 1:
            raise ValueError(f"num_videos must be >= 1, got {num_videos}")
        entries = entries[:num_videos]
    chosen = [entries[i] for i in convert.split_indices(len(entries), split, test_fraction, seed)]
    if not chosen:
        raise ValueError(f"split {split!r} of {video_dir} is empty ({len(entries)} videos, "
                         f"test_fraction={test_fraction})")
    stamps = []
    for p in chosen:
        stamps.append(cache.file_stamp(p))
        if os.path.isdir(p):
            stamps.extend(cache.file_stamp(os.path.join(p, n)) for n in sorted(os.listdir(p)))
    digest = cache.key({"source": "files", "decoder": 2, "stamps": stamps, "size": size, "frames": frames,
                        "grayscale": bool(grayscale), "skip_unreadable": bool(skip_unreadable)})

    def build():
        arr, names, skipped = _decode_all(chosen, size, frames, grayscale, skip_unreadable)
        return {"videos": arr, "names": np.asarray(names), "skipped": np.asarray(skipped, dtype=str)}

    arrays, hit = cache.cached(cache.path_for(cache_dir, "videos", digest), build)
    if hit and len(arrays.get("skipped", ())):   # a cache hit lists them again
        _warn_skipped([str(p) for p in arrays["skipped"]], cached=True)
    return arrays["videos"], [str(n) for n in arrays["names"]], hit
