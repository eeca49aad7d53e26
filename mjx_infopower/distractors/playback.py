"""Video playback state and on-device compositing of background distractors.

A `Distractor` holds its videos as one static device array `uint8 [V, F, S, S, 3]` and offers
three pure functions: `init(rng)`, `advance(dstate, rng)` and `composite(dstate, rgb,
segmentation, floor_geom_ids)`. Everything that changes per step (video index, frame index,
steps since the last switch, distractor level) is the small pytree `DistractorState`, so all of
it runs inside the jitted env step, under `vmap`, with no host call.

Paper pointers (InfoPower, ICLR 2022): videos change every 50 agent steps (Sec. 5, Fig. 4);
levels L1/L2/L3 are centred distractor windows of 32x32, 40x40 and 64x64 pixels at 64x64
(App. "Result on varying distractor levels", Table 1); the initial video is random (App. A.3).
"""
from __future__ import annotations

import copy
from typing import Sequence

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

# Window side per level at the paper's 64x64 (Table 1); scaled with the image size.
LEVEL_WINDOWS_AT_64 = (32, 40, 64)
SWITCH_EVERY = 50  # agent steps between video changes (paper, Sec. 5)


@struct.dataclass
class DistractorState:
    """Playback position of one environment's background video (all int32 scalars)."""

    video: jax.Array  # int32 []: index into the video axis V
    frame: jax.Array  # int32 []: index into the frame axis F
    steps: jax.Array  # int32 []: agent steps since the current video started
    level: jax.Array  # int32 []: distractor level 1, 2 or 3 (traced, so it can be vmapped)


def window_sizes(image_size: int) -> tuple[int, ...]:
    """Window side in pixels for levels 1, 2, 3 at `image_size` (32/40/64 at 64, Table 1)."""
    return tuple(int(round(image_size * w / 64)) for w in LEVEL_WINDOWS_AT_64)


def window_mask(level: jax.Array, image_size: int) -> jax.Array:
    """bool [S, S]: True inside the centred distractor window of `level` (traced int)."""
    sizes = jnp.asarray(window_sizes(image_size), jnp.int32)
    w = sizes[jnp.clip(jnp.asarray(level, jnp.int32), 1, 3) - 1]
    start = (image_size - w) // 2
    idx = jnp.arange(image_size, dtype=jnp.int32)
    inside = (idx >= start) & (idx < start + w)
    return inside[:, None] & inside[None, :]


class Distractor:
    """Static video bank plus the pure playback and compositing functions.

    Args:
      videos: uint8 [V, F, S, S, 3], the video bank (host or device array).
      weights: float [V] sampling probabilities of each video (normalised here), or None for
        uniform. The "natural" kind gives agent-behind-agent videos a third of the mass.
      level: default level for `init` (1, 2 or 3).
      ground_plane_alpha: opacity of the floor over the video, as the Distracting Control
        Suite's `ground_plane_alpha` (1.0: floor opaque, no video; 0.0: video replaces it).
      switch_every: agent steps between video changes.
      names: optional names of the videos (for people; not used on device).
    """

    def __init__(self, videos, weights=None, level: int = 3, ground_plane_alpha: float = 0.3,
                 switch_every: int = SWITCH_EVERY, names: Sequence[str] | None = None,
                 kind: str = "custom"):
        videos = np.asarray(videos)
        if videos.ndim != 5 or videos.shape[-1] != 3 or videos.shape[2] != videos.shape[3]:
            raise ValueError(f"videos must be uint8 [V, F, S, S, 3], got shape {videos.shape}")
        if videos.dtype != np.uint8:
            raise ValueError(f"videos must be uint8, got {videos.dtype}")
        if videos.shape[0] < 1 or videos.shape[1] < 1:
            raise ValueError(f"need at least one video of one frame, got shape {videos.shape}")
        if level not in (1, 2, 3):
            raise ValueError(f"level must be 1, 2 or 3 (windows {LEVEL_WINDOWS_AT_64}), got {level!r}")
        if not 0.0 <= float(ground_plane_alpha) <= 1.0:
            raise ValueError(f"ground_plane_alpha must be in [0, 1], got {ground_plane_alpha}")
        if int(switch_every) < 1:
            raise ValueError(f"switch_every must be >= 1, got {switch_every}")
        V = videos.shape[0]
        if weights is None:
            weights = np.ones(V)
        weights = np.asarray(weights, np.float64)
        if weights.shape != (V,) or np.any(weights < 0) or weights.sum() <= 0:
            raise ValueError(f"weights must be [V]={V} non-negative with a positive sum, got {weights}")
        self.kind = kind
        self.num_videos, self.num_frames, self.image_size = V, videos.shape[1], videos.shape[2]
        self.videos = jnp.asarray(videos)  # uint8 [V, F, S, S, 3], static
        self.weights = jnp.asarray(weights / weights.sum(), jnp.float32)
        # Videos of equal weight form a group (natural: the videos, the agent videos). A switch
        # draws the group by its mass, then another member of it: excluding the current video
        # across groups instead would shrink a small group's share (one agent video among 11:
        # 0.27 of the time, not 1/3).
        _, group = np.unique(weights / weights.sum(), return_inverse=True)
        self._group = jnp.asarray(group.reshape(V), jnp.int32)
        self._group_logits = jnp.log(jnp.asarray(
            np.bincount(group.reshape(V), weights / weights.sum()), jnp.float32))
        self._num_groups = int(group.max()) + 1
        self.level = int(level)
        self.ground_plane_alpha = float(ground_plane_alpha)
        self.switch_every = int(switch_every)
        # Start frames from which a whole `switch_every`-step segment plays without looping
        # (no jump cut); videos shorter than that loop from any start.
        F = self.num_frames
        self.start_frames = F - self.switch_every + 1 if F >= self.switch_every else F
        self.names = tuple(names) if names is not None else tuple(f"video{i}" for i in range(V))
        if len(self.names) != V:
            raise ValueError(f"{len(self.names)} names for {V} videos")

    def __repr__(self):
        return (f"Distractor(kind={self.kind!r}, videos={tuple(self.videos.shape)}, level={self.level}, "
                f"ground_plane_alpha={self.ground_plane_alpha}, switch_every={self.switch_every})")

    def with_videos(self, videos) -> "Distractor":
        """A copy playing `videos` (same shape and dtype; may be a tracer): lets a jitted program
        take the videos as an argument instead of closing over them as a constant."""
        if tuple(videos.shape) != tuple(self.videos.shape) or videos.dtype != self.videos.dtype:
            raise ValueError(f"videos {videos.dtype}{tuple(videos.shape)} do not match this distractor's "
                             f"{self.videos.dtype}{tuple(self.videos.shape)}")
        out = copy.copy(self)
        out.videos = videos
        return out

    # -- playback --------------------------------------------------------------------------
    def split_of(self, dstate: DistractorState):
        """The split a state's video belongs to: None here (one split); see TwoSplitDistractor."""
        del dstate
        return None

    def _pick(self, rng, exclude=None, split=None):
        """Random (video, start frame < start_frames) from the weights. At a switch (`exclude`,
        the current video) the new video is another one of the current video's weight group
        when the drawn group is that group and it has others, so each video keeps its weight."""
        if split is not None:
            raise ValueError(f"{self!r} holds one split; a per-env split needs "
                             "distractors.make(..., split='train+test')")
        k_video, k_frame = jax.random.split(rng)
        logits = jnp.log(self.weights)
        index = jnp.arange(self.num_videos)
        if exclude is not None and self.num_videos > 1 and self._num_groups == 1:
            others = jnp.where(index == exclude, -jnp.inf, logits)
            # Keep the current video only if it is the one video with positive weight.
            logits = jnp.where(jnp.any(jnp.isfinite(others)), others, logits)
        elif exclude is not None and self.num_videos > 1:
            k_video, k_group = jax.random.split(k_video)
            members = self._group == jax.random.categorical(k_group, self._group_logits)
            others = members & (index != exclude)
            logits = jnp.where(jnp.where(jnp.any(others), others, members), 0.0, -jnp.inf)
        video = jax.random.categorical(k_video, logits).astype(jnp.int32)
        frame = jax.random.randint(k_frame, (), 0, self.start_frames, dtype=jnp.int32)
        return video, frame

    def init(self, rng, level=None, split=None) -> DistractorState:
        """Random video and start frame; `level` (int or traced) overrides the default level;
        `split` (0 train, 1 test; int or traced) only for a TwoSplitDistractor."""
        video, frame = self._pick(rng, split=split)
        level = self.level if level is None else level
        return DistractorState(video=video, frame=frame, steps=jnp.zeros((), jnp.int32),
                               level=jnp.asarray(level, jnp.int32))

    def advance(self, dstate: DistractorState, rng) -> DistractorState:
        """One agent step of playback: next frame (looping after the last); a new random video
        and start frame every `switch_every` steps (50 in the paper)."""
        steps = dstate.steps + 1
        switch = steps >= self.switch_every
        new_video, new_frame = self._pick(rng, exclude=dstate.video, split=self.split_of(dstate))
        return dstate.replace(
            video=jnp.where(switch, new_video, dstate.video),
            frame=jnp.where(switch, new_frame, (dstate.frame + 1) % self.num_frames),
            steps=jnp.where(switch, 0, steps).astype(jnp.int32),
        )

    def frame(self, dstate: DistractorState) -> jax.Array:
        """uint8 [S, S, 3]: the current background frame."""
        return self.videos[dstate.video, dstate.frame]

    # -- compositing -----------------------------------------------------------------------
    def composite(self, dstate: DistractorState, rgb, segmentation, floor_geom_ids=()) -> jax.Array:
        """uint8 [S, S, 3]: `rgb` with the video where `segmentation == -1`, and blended under
        the floor (`segmentation` in `floor_geom_ids`) at opacity `ground_plane_alpha`, inside
        the level's centred window; agent pixels and pixels outside the window are untouched.

        One fused integer pass: per pixel a video weight w in 0..256 (256 background, the
        floor's 256 * (1 - alpha) rounded, 0 elsewhere) and out = (w bg + (256 - w) rgb + 128) >> 8,
        exact for w = 0 and 256; the floor's alpha is quantised to 1/256. On CPU this is ~8x
        faster than selecting with `where` on [S, S, 3] and blending in float32.
        """
        S = self.image_size
        assert rgb.shape == (S, S, 3), (rgb.shape, (S, S, 3))
        assert segmentation.shape == (S, S), (segmentation.shape, (S, S))
        bg = self.frame(dstate)
        window = window_mask(dstate.level, S)
        w = jnp.where((segmentation == -1) & window, 256, 0)
        floor_ids = tuple(int(i) for i in floor_geom_ids)
        w_floor = int(round(256 * (1.0 - self.ground_plane_alpha)))
        if floor_ids and w_floor > 0:
            floor = jnp.isin(segmentation, jnp.asarray(floor_ids, jnp.int32)) & window
            w = jnp.where(floor, w_floor, w)
        w = w.astype(jnp.uint16)[..., None]
        out = (w * bg.astype(jnp.uint16) + (256 - w) * rgb.astype(jnp.uint16) + 128) >> 8
        return out.astype(jnp.uint8)


class TwoSplitDistractor(Distractor):
    """The train and the test videos in one bank, the split chosen per environment at `init`
    (`split` 0: train, 1: test), so that one env, one vmapped step, can run training and
    evaluation episodes side by side (evaluation uses the test split: paper appendix).

    `DistractorState.video` indexes the joined bank `[train videos, test videos]`; a video below
    `num_train` is a train video. So a switch (`advance`) and an env's auto-reset (which passes
    `split_of(old state)`) stay in the split the env started in, with no extra state field, and
    each split draws its videos with its own weights, exactly as its one-split Distractor does.
    """

    def __init__(self, train: Distractor, test: Distractor):
        for name in ("num_frames", "image_size", "level", "ground_plane_alpha", "switch_every", "kind"):
            if getattr(train, name) != getattr(test, name):
                raise ValueError(f"train and test distractors differ in {name}: "
                                 f"{getattr(train, name)!r} != {getattr(test, name)!r}")
        if isinstance(train, TwoSplitDistractor) or isinstance(test, TwoSplitDistractor):
            raise ValueError("the splits of a TwoSplitDistractor must be one-split Distractors")
        self.kind = train.kind
        self.num_train = train.num_videos
        self.num_videos = train.num_videos + test.num_videos
        self.num_frames, self.image_size = train.num_frames, train.image_size
        self.videos = jnp.concatenate([train.videos, test.videos])  # uint8 [V_train + V_test, F, S, S, 3]
        self.level, self.ground_plane_alpha = train.level, train.ground_plane_alpha
        self.switch_every, self.start_frames = train.switch_every, train.start_frames
        self.names = tuple(train.names) + tuple(test.names)
        # The splits' sampling alone (weights, groups); their video arrays are dropped, so the
        # bank is on the device once.
        self._splits = []
        for d in (train, test):
            d = copy.copy(d)
            d.videos = None
            self._splits.append(d)

    def __repr__(self):
        return (f"TwoSplitDistractor(kind={self.kind!r}, videos={tuple(self.videos.shape)} "
                f"(train {self.num_train}), level={self.level}, "
                f"ground_plane_alpha={self.ground_plane_alpha}, switch_every={self.switch_every})")

    def split_of(self, dstate: DistractorState) -> jax.Array:
        """int32 []: 0 for a train video, 1 for a test video."""
        return (dstate.video >= self.num_train).astype(jnp.int32)

    def _pick(self, rng, exclude=None, split=None):
        """Each split's own pick (the same key; one of them is kept) in the joined indices."""
        split = jnp.asarray(0 if split is None else split, jnp.int32)
        train, test = self._splits
        v0, f0 = train._pick(rng, exclude=exclude)        # pylint: disable=protected-access
        v1, f1 = test._pick(rng, exclude=None if exclude is None else exclude - self.num_train)  # pylint: disable=protected-access
        is_test = split == 1
        return (jnp.where(is_test, v1 + self.num_train, v0).astype(jnp.int32),
                jnp.where(is_test, f1, f0).astype(jnp.int32))
