"""Background-video distractors composited on device (issue 2, item 5).

    dist = distractors.make("natural", image_size=64, task="walker-walk", level=3)
    dstate = dist.init(rng)                    # DistractorState: video, frame, steps, level
    dstate = dist.advance(dstate, rng)         # one agent step; new video every 50 steps
    rgb = dist.composite(dstate, rgb, segmentation, renderer.floor_geom_ids)

Kinds (paper Sec. 5 and App. A.3):
  "natural"        procedural videos (or the videos of `video_dir`) with agent-behind-agent
                   videos mixed in one time in three, as the paper's appendix does;
  "procedural"     only the built-in 1/f colour-noise videos (no agent videos, no files);
  "agent"          only pre-recorded motion of the same morphology;
  "shifted-agent"  the same shifted sideways (paper Table 3).
`None` (no distractor) is handled by `envs.make`, not here.
"""
from __future__ import annotations

import numpy as np

from mjx_infopower.distractors import convert, procedural, video_files
from mjx_infopower.distractors.playback import (  # noqa: F401  (re-exported types)
    LEVEL_WINDOWS_AT_64, SWITCH_EVERY, Distractor, DistractorState, TwoSplitDistractor, window_mask,
    window_sizes)

KINDS = ("natural", "procedural", "agent", "shifted-agent")
DEFAULT_PROCEDURAL_VIDEOS = 50  # train + test; 40/10 at the default test_fraction
DEFAULT_AGENT_VIDEOS = 6        # train + test recordings of the task's own morphology
TWO_SPLITS = "train+test"       # `make(split=...)`: both splits in one bank, picked per env


def default_ground_plane_alpha(task: str) -> float:
    """Floor opacity over the video, the Distracting Control Suite's per-domain default
    (`suite_utils.get_background_kwargs`): reacher 0.0, walker and cheetah 1.0, others 0.3."""
    domain = task.split("-")[0]
    if domain == "reacher":
        return 0.0
    if domain in ("walker", "cheetah"):
        return 1.0
    return 0.3


def _procedural_bank(image_size, frames, grayscale, split, seed, num_videos, test_fraction, cache_dir):
    n = DEFAULT_PROCEDURAL_VIDEOS if num_videos is None else int(num_videos)
    if n < 1:
        raise ValueError(f"num_videos must be >= 1, got {num_videos}")
    idx = convert.split_indices(n, split, test_fraction, seed)
    if idx.size == 0:
        raise ValueError(f"split {split!r} of {n} procedural videos is empty (test_fraction={test_fraction})")
    names = [f"procedural-{seed}-{i}" for i in idx]
    return procedural.cached_videos(seed, idx, frames, image_size, grayscale, cache_dir), names


def _agent_bank(task, shifted, image_size, frames, grayscale, split, seed, num_agent_videos,
                test_fraction, agent_shift, cache_dir, agent_env):
    from mjx_infopower.distractors import agent  # imports envs lazily: envs imports us

    return agent.load(task, shifted=shifted, size=image_size, frames=frames, grayscale=grayscale,
                      split=split, seed=seed, num_videos=num_agent_videos,
                      test_fraction=test_fraction, shift=agent_shift, cache_dir=cache_dir,
                      env=agent_env)


def make(kind: str, image_size: int = 64, task: str = "walker-walk", video_dir: str | None = None,
         level: int = 3, grayscale: bool = False, split: str = "train", seed: int = 0, *,
         num_videos: int | None = None, frames: int = 100, test_fraction: float = 0.2,
         switch_every: int = SWITCH_EVERY, ground_plane_alpha: float | None = None,
         agent_fraction: float = 1 / 3, num_agent_videos: int = DEFAULT_AGENT_VIDEOS,
         agent_shift: float = 0.25, cache_dir: str | None = None,
         skip_unreadable: bool = False, agent_env=None) -> Distractor:
    """Build a distractor (host side, once). Returns a `Distractor` with pure init/advance/composite.

    Args:
      kind: one of KINDS.
      image_size: S, the side of the (square) observations the videos are composited into.
      task: the env task (agent videos record it; the floor alpha default depends on its domain).
      video_dir: folder of video files / image-sequence folders for "natural"; None uses the
        procedural videos.
      level: default distractor level 1, 2, 3 (windows 32, 40, 64 px at 64x64; Table 1).
      grayscale: grey videos (3 equal channels), the Kinetics setting of Table 2.
      split: "train", "test" or "all"; the split is deterministic in `seed`. "train+test": both
        splits in one bank (a `TwoSplitDistractor`), the split picked per env by
        `init(rng, split=0 | 1)` (train | test) and kept by playback and auto-reset.
      seed: seeds the procedural videos, the agent recordings and the split permutation.
      num_videos: procedural videos in total (default 50), or the first N files of video_dir.
      frames: F, frames per video (truncated or looped).
      test_fraction: share of videos held out as test (0.2 = the paper's 50 of 250).
      switch_every: agent steps between video changes (50 in the paper).
      ground_plane_alpha: floor opacity over the video (None: the DCS default of the domain).
      agent_fraction: sampling mass of agent-behind-agent videos in "natural" (1/3, paper App.).
      num_agent_videos: recordings of the task's morphology in total (train + test).
      agent_shift: sideways shift of "shifted-agent" videos, as a fraction of the image width.
      cache_dir: where decoded / recorded videos are cached (default ~/.cache/mjx_infopower).
      skip_unreadable: skip undecodable files (listed in a warning) instead of raising.
      agent_env: env to record agent videos with, instead of `envs.make(task, distractor=None)`.
    """
    if kind not in KINDS:
        raise ValueError(f"unknown distractor kind {kind!r}; choose one of {KINDS} "
                         "(or distractor=None in envs.make for none)")
    if split == TWO_SPLITS:
        kw = dict(image_size=image_size, task=task, video_dir=video_dir, level=level, grayscale=grayscale,
                  seed=seed, num_videos=num_videos, frames=frames, test_fraction=test_fraction,
                  switch_every=switch_every, ground_plane_alpha=ground_plane_alpha,
                  agent_fraction=agent_fraction, num_agent_videos=num_agent_videos,
                  agent_shift=agent_shift, cache_dir=cache_dir, skip_unreadable=skip_unreadable,
                  agent_env=agent_env)
        return TwoSplitDistractor(make(kind, split="train", **kw), make(kind, split="test", **kw))
    if not isinstance(image_size, (int, np.integer)) or image_size < 1:
        raise ValueError(f"image_size must be a positive int, got {image_size!r}")
    if level not in (1, 2, 3):
        raise ValueError(f"level must be 1, 2 or 3 (windows {LEVEL_WINDOWS_AT_64} px at 64x64), got {level!r}")
    if frames < 1:
        raise ValueError(f"frames must be >= 1, got {frames}")
    if not 0.0 <= agent_fraction <= 1.0:
        raise ValueError(f"agent_fraction must be in [0, 1], got {agent_fraction}")
    if video_dir is not None and kind != "natural":
        raise ValueError(f"video_dir is only used by kind 'natural', not {kind!r}")
    alpha = default_ground_plane_alpha(task) if ground_plane_alpha is None else float(ground_plane_alpha)
    common = dict(level=level, ground_plane_alpha=alpha, switch_every=switch_every, kind=kind)
    agent_args = (image_size, frames, grayscale, split, seed, num_agent_videos, test_fraction,
                  agent_shift, cache_dir, agent_env)

    if kind in ("agent", "shifted-agent"):
        vids, names = _agent_bank(task, kind == "shifted-agent", *agent_args)
        return Distractor(vids, names=names, **common)

    if kind == "natural" and video_dir is not None:
        base, base_names, _ = video_files.load(
            video_dir, size=image_size, frames=frames, grayscale=grayscale, split=split,
            test_fraction=test_fraction, seed=seed, num_videos=num_videos, cache_dir=cache_dir,
            skip_unreadable=skip_unreadable)
    else:
        base, base_names = _procedural_bank(image_size, frames, grayscale, split, seed,
                                            num_videos, test_fraction, cache_dir)
    if kind == "procedural" or agent_fraction == 0.0:
        return Distractor(base, names=base_names, **common)

    # "natural": agent-behind-agent videos get `agent_fraction` of the sampling mass.
    agent_vids, agent_names = _agent_bank(task, False, *agent_args)
    vids = np.concatenate([base, agent_vids])
    nb, na = base.shape[0], agent_vids.shape[0]
    if agent_fraction == 1.0:
        weights = np.concatenate([np.zeros(nb), np.ones(na) / na])
    else:
        weights = np.concatenate([np.full(nb, (1 - agent_fraction) / nb), np.full(na, agent_fraction / na)])
    return Distractor(vids, weights=weights, names=list(base_names) + list(agent_names), **common)
