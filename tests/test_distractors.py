"""Distractors: compositing exactly where the segmentation says, windows, grayscale, playback,
video files written here with OpenCV, image sequences, splits, cache, bad input, jit/vmap.

Tiny sizes throughout (16-32 px, few videos and frames) to fit the CPU budget."""
import os
import warnings

import cv2
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjx_infopower import distractors
from mjx_infopower.distractors import convert, playback, procedural, video_files

S = 32  # image side in most tests


@pytest.fixture(autouse=True)
def _private_cache(tmp_path, monkeypatch):
    """Keep every cache write of these tests out of ~/.cache."""
    monkeypatch.setenv("MJX_INFOPOWER_CACHE", str(tmp_path / "default-cache"))


def _bank(V=3, F=7, size=S, seed=0):
    """Random uint8 [V, F, S, S, 3] with every frame distinct."""
    return np.random.default_rng(seed).integers(0, 256, (V, F, size, size, 3), dtype=np.uint8)


def _scene(size=S, seed=1):
    """A fake render: rgb, and a segmentation with background (-1), floor (0) and agent (3, 4)."""
    rng = np.random.default_rng(seed)
    rgb = rng.integers(0, 256, (size, size, 3), dtype=np.uint8)
    seg = np.full((size, size), -1, np.int32)
    seg[size // 2:] = 0                      # floor in the lower half
    seg[size // 4: 3 * size // 4, size // 3: 2 * size // 3] = 3  # agent body
    seg[size // 8, size // 8] = 4            # a stray agent pixel in the sky
    return jnp.asarray(rgb), jnp.asarray(seg)


# -- compositing -------------------------------------------------------------------------------
def test_composite_background_floor_agent_exact():
    videos = _bank()
    dist = playback.Distractor(videos, level=3, ground_plane_alpha=0.3)
    rgb, seg = _scene()
    dstate = dist.init(jax.random.key(0))
    out = np.asarray(dist.composite(dstate, rgb, seg, (0,)))
    bg = videos[int(dstate.video), int(dstate.frame)].astype(np.float64)
    rgb, seg = np.asarray(rgb), np.asarray(seg)
    sky, floor, agent = seg == -1, seg == 0, seg >= 1
    np.testing.assert_array_equal(out[sky], bg[sky])
    np.testing.assert_array_equal(out[agent], rgb[agent])
    expected_floor = np.round(0.3 * rgb[floor] + 0.7 * bg[floor])
    assert np.max(np.abs(out[floor].astype(np.float64) - expected_floor)) <= 1  # float32 rounding
    assert out.dtype == np.uint8 and out.shape == (S, S, 3)


def test_floor_alpha_extremes_and_no_floor_ids():
    videos = _bank()
    rgb, seg = _scene()
    floor = np.asarray(seg) == 0
    for alpha, expect_video in ((1.0, False), (0.0, True)):
        dist = playback.Distractor(videos, ground_plane_alpha=alpha)
        d = dist.init(jax.random.key(1))
        out = np.asarray(dist.composite(d, rgb, seg, (0,)))
        want = videos[int(d.video), int(d.frame)] if expect_video else np.asarray(rgb)
        np.testing.assert_array_equal(out[floor], want[floor])
    # Without floor ids the floor is an ordinary (untouched) geom.
    out = np.asarray(dist.composite(d, rgb, seg, ()))
    np.testing.assert_array_equal(out[floor], np.asarray(rgb)[floor])


@pytest.mark.parametrize("size,sizes", [(64, (32, 40, 64)), (32, (16, 20, 32))])
def test_window_sizes_per_level(size, sizes):
    assert playback.window_sizes(size) == sizes
    videos = np.full((1, 1, size, size, 3), 200, np.uint8)
    dist = playback.Distractor(videos, ground_plane_alpha=1.0)
    rgb = jnp.zeros((size, size, 3), jnp.uint8)
    seg = jnp.full((size, size), -1, jnp.int32)  # all background
    for level, w in zip((1, 2, 3), sizes):
        out = np.asarray(dist.composite(dist.init(jax.random.key(0), level=level), rgb, seg, ()))
        changed = out[..., 0] == 200
        rows, cols = np.nonzero(changed)
        assert changed.sum() == w * w, (level, changed.sum(), w * w)
        start = (size - w) // 2
        assert rows.min() == start and rows.max() == start + w - 1  # centred
        assert cols.min() == start and cols.max() == start + w - 1


def test_grayscale_channels_equal():
    vids = procedural.videos(3, [0, 1], frames=4, size=16, grayscale=True)
    assert vids.shape == (2, 4, 16, 16, 3)
    np.testing.assert_array_equal(vids[..., 0], vids[..., 1])
    np.testing.assert_array_equal(vids[..., 0], vids[..., 2])
    colour = procedural.videos(3, [0, 1], frames=4, size=16)
    assert not np.array_equal(colour[..., 0], colour[..., 1])
    # Same luma as OpenCV's conversion.
    ref = cv2.cvtColor(colour[0, 0], cv2.COLOR_RGB2GRAY)
    assert np.max(np.abs(ref.astype(int) - vids[0, 0, ..., 0].astype(int))) <= 1
    dist = distractors.make("procedural", image_size=16, grayscale=True, num_videos=3, frames=4)
    v = np.asarray(dist.videos)
    np.testing.assert_array_equal(v[..., 0], v[..., 2])


# -- playback ------------------------------------------------------------------------------------
def test_switch_every_50_steps_and_frames_advance():
    dist = playback.Distractor(_bank(V=4, F=9, size=8))
    advance = jax.jit(dist.advance)
    d = dist.init(jax.random.key(0))
    v0, f0 = int(d.video), int(d.frame)
    keys = jax.random.split(jax.random.key(1), 120)
    videos, frames = [], []
    for k in keys:
        d = advance(d, k)
        videos.append(int(d.video))
        frames.append(int(d.frame))
    # Steps 1..49 keep the video and play frames in order, looping over F = 9.
    assert videos[:49] == [v0] * 49
    assert frames[:49] == [(f0 + i) % 9 for i in range(1, 50)]
    assert videos[49] != v0  # step 50: a different video (V > 1)
    assert videos[50:99] == [videos[49]] * 49 and videos[99] != videos[49]  # and again at 100
    assert int(d.steps) == 120 - 100


def test_random_start_differs_across_keys():
    dist = playback.Distractor(_bank(V=5, F=80, size=8))
    d = jax.vmap(dist.init)(jax.random.split(jax.random.key(0), 64))
    assert len(set(np.asarray(d.video).tolist())) > 1
    assert len(set(np.asarray(d.frame).tolist())) > 5
    # A 50-step segment never loops when F >= 50: starts lie in [0, F - 50].
    assert dist.start_frames == 31 and int(np.max(d.frame)) <= 30
    assert np.all(np.asarray(d.steps) == 0) and np.all(np.asarray(d.level) == 3)


def test_weights_respected():
    # Video 0 never sampled when its weight is 0 (the natural mix uses weights for 1-in-3).
    dist = playback.Distractor(_bank(V=3, F=2, size=4), weights=[0.0, 1.0, 2.0])
    d = jax.vmap(dist.init)(jax.random.split(jax.random.key(0), 300))
    counts = np.bincount(np.asarray(d.video), minlength=3)
    assert counts[0] == 0 and counts[2] > counts[1] > 50
    # A single positive-weight video stays when switching (nothing else may be drawn).
    single = playback.Distractor(_bank(V=3, F=2, size=4), weights=[0.0, 1.0, 0.0], switch_every=1)
    d = single.advance(single.init(jax.random.key(0)), jax.random.key(1))
    assert int(d.video) == 1 and int(d.steps) == 0


def test_jit_vmap_nested_and_traced_level():
    dist = playback.Distractor(_bank(V=3, F=5, size=16), ground_plane_alpha=0.5)
    rgb, seg = _scene(16)
    E, N = 2, 3  # seeds x envs
    keys = jax.random.split(jax.random.key(0), E * N).reshape(E, N)
    levels = jnp.array([[1, 2, 3], [3, 2, 1]], jnp.int32)
    init = jax.jit(jax.vmap(jax.vmap(dist.init)))
    d = init(keys, levels)
    assert d.level.shape == (E, N) and d.video.dtype == jnp.int32
    d = jax.jit(jax.vmap(jax.vmap(dist.advance)))(d, keys)
    comp = jax.jit(jax.vmap(jax.vmap(lambda s, r, g: dist.composite(s, r, g, (0,)))))
    out = comp(d, jnp.broadcast_to(rgb, (E, N) + rgb.shape), jnp.broadcast_to(seg, (E, N) + seg.shape))
    assert out.shape == (E, N, 16, 16, 3) and out.dtype == jnp.uint8
    for e in range(E):
        for n in range(N):
            one = jax.tree_util.tree_map(lambda x: x[e, n], d)
            np.testing.assert_array_equal(out[e, n], dist.composite(one, rgb, seg, (0,)))
    # Level changes the number of composited pixels: level 1 < level 3.
    diff = np.asarray(out != rgb).any(-1).sum((-1, -2))
    assert diff[0, 0] < diff[0, 2] and diff[1, 2] < diff[1, 0]


def test_videos_as_a_jit_argument_equal_the_closed_over_videos():
    videos = _bank(V=3, F=5, size=16)
    dist = playback.Distractor(videos, ground_plane_alpha=0.5)
    rgb, seg = _scene(16)
    d = dist.advance(dist.init(jax.random.key(3)), jax.random.key(4))
    closed = jax.jit(lambda s: dist.composite(s, rgb, seg, (0,)))(d)
    as_arg = jax.jit(lambda v, s: dist.with_videos(v).composite(s, rgb, seg, (0,)))(jnp.asarray(videos), d)
    np.testing.assert_array_equal(as_arg, closed)
    assert dist.videos.shape == videos.shape and not isinstance(dist.videos, jax.core.Tracer)  # untouched
    with pytest.raises(ValueError, match="do not match"):
        dist.with_videos(videos[:, :2])
    with pytest.raises(ValueError, match="do not match"):
        dist.with_videos(videos.astype(np.int32))


# -- procedural source ---------------------------------------------------------------------------
def test_procedural_deterministic_correlated_natural_spectrum():
    a = procedural.videos(0, [0, 1], frames=12, size=32)
    np.testing.assert_array_equal(a, procedural.videos(0, [0, 1], frames=12, size=32))
    assert not np.array_equal(a, procedural.videos(1, [0, 1], frames=12, size=32))
    np.testing.assert_array_equal(a[1], procedural.videos(0, [1], frames=12, size=32)[0])
    x = a.astype(np.float32)
    lag1 = np.corrcoef(x[:, :-1].ravel(), x[:, 1:].ravel())[0, 1]
    assert lag1 > 0.8, lag1  # temporally correlated
    assert x.std() > 20  # not flat
    # Power spectrum falls off roughly as 1/f^2 (natural images: slope near -2).
    g = x[..., 1] - x[..., 1].mean((2, 3), keepdims=True)
    power = (np.abs(np.fft.fft2(g)) ** 2).mean((0, 1))
    f = np.hypot(np.fft.fftfreq(32)[:, None], np.fft.fftfreq(32)[None])
    m = (f > 0.04) & (f < 0.4)
    slope = np.polyfit(np.log(f[m]), np.log(power[m]), 1)[0]
    assert -3.2 < slope < -1.2, slope


def test_procedural_split_deterministic_disjoint():
    tr = distractors.make("procedural", image_size=8, num_videos=10, frames=2, split="train")
    te = distractors.make("procedural", image_size=8, num_videos=10, frames=2, split="test")
    assert len(tr.names) == 8 and len(te.names) == 2
    assert not set(tr.names) & set(te.names)
    again = distractors.make("procedural", image_size=8, num_videos=10, frames=2, split="test")
    assert again.names == te.names
    np.testing.assert_array_equal(again.videos, te.videos)
    np.testing.assert_array_equal(te.videos, procedural.videos(0, [int(n.split("-")[-1]) for n in te.names], 2, 8))
    assert len(os.listdir(os.environ["MJX_INFOPOWER_CACHE"])) == 2  # train and test, each once


def test_split_indices_paper_ratio():
    tr = convert.split_indices(250, "train", 0.2, seed=0)
    te = convert.split_indices(250, "test", 0.2, seed=0)
    assert len(te) == 50 and len(tr) == 200 and not set(tr) & set(te)
    assert sorted(set(tr) | set(te)) == list(range(250))
    assert not np.array_equal(te, convert.split_indices(250, "test", 0.2, seed=1))


# -- video files -------------------------------------------------------------------------------------
def _write_video(path, fourcc, frames, size=(40, 24), colour_seed=0):
    rng = np.random.default_rng(colour_seed)
    w = cv2.VideoWriter(path, cv2.VideoWriter_fourcc(*fourcc), 10.0, size)
    assert w.isOpened(), path
    base = rng.integers(30, 220, 3)
    for t in range(frames):
        img = np.zeros((size[1], size[0], 3), np.uint8)
        img[:] = np.clip(base + 3 * t, 0, 255).astype(np.uint8)  # BGR, brightening over time
        w.write(img)
    w.release()


@pytest.fixture
def video_dir(tmp_path):
    d = tmp_path / "videos"
    d.mkdir()
    _write_video(str(d / "a.mp4"), "mp4v", 6, colour_seed=0)
    _write_video(str(d / "b.avi"), "MJPG", 3, colour_seed=1)
    seq = d / "c_frames"
    seq.mkdir()
    for i in range(4):
        cv2.imwrite(str(seq / f"{i:03d}.png"), np.full((20, 30, 3), (10 * i, 100, 200), np.uint8))
    (d / "annotations.json").write_text("{}")  # data-set side files are not videos
    return str(d)


def test_video_files_load_and_composite(video_dir, tmp_path):
    vids, names, hit = video_files.load(video_dir, size=16, frames=5, split="all",
                                        cache_dir=str(tmp_path / "cache"))
    assert names == ["a.mp4", "b.avi", "c_frames"] and not hit
    assert vids.shape == (3, 5, 16, 16, 3) and vids.dtype == np.uint8
    # b.avi has 3 frames: looped to 5.
    np.testing.assert_array_equal(vids[1, 3], vids[1, 0])
    # Image sequence: BGR (10*i, 100, 200) on disk -> RGB (200, 100, 10*i), in name order.
    np.testing.assert_array_equal(vids[2, :4, 5, 5], [[200, 100, 10 * i] for i in range(4)])
    np.testing.assert_array_equal(vids[2, 4], vids[2, 0])
    # Frames brighten over time in the mp4 (lossy codec: approximate).
    assert vids[0, 4].mean() > vids[0, 0].mean() + 5
    dist = distractors.make("natural", image_size=16, video_dir=video_dir, split="all", frames=5,
                            agent_fraction=0.0, ground_plane_alpha=0.0,
                            cache_dir=str(tmp_path / "cache"))
    rgb, seg = _scene(16)
    d = dist.init(jax.random.key(2))
    out = jax.jit(lambda d, r, s: dist.composite(d, r, s, (0,)))(d, rgb, seg)
    bgmask = np.asarray(seg) <= 0
    np.testing.assert_array_equal(np.asarray(out)[bgmask], vids[int(d.video), int(d.frame)][bgmask])


def test_video_files_cache_hit_and_invalidation(video_dir, tmp_path):
    cache_dir = str(tmp_path / "cache")
    first, _, hit0 = video_files.load(video_dir, size=8, frames=3, split="all", cache_dir=cache_dir)
    again, _, hit1 = video_files.load(video_dir, size=8, frames=3, split="all", cache_dir=cache_dir)
    assert not hit0 and hit1
    np.testing.assert_array_equal(first, again)
    assert len(os.listdir(cache_dir)) == 1
    _, _, hit2 = video_files.load(video_dir, size=8, frames=3, split="all", cache_dir=cache_dir,
                                  grayscale=True)
    assert not hit2  # other settings: other key
    os.utime(os.path.join(video_dir, "a.mp4"), ns=(1, 1))
    _, _, hit3 = video_files.load(video_dir, size=8, frames=3, split="all", cache_dir=cache_dir)
    assert not hit3  # a touched file invalidates


def test_corrupt_cache_is_rebuilt_and_16_bit_frames_decode(video_dir, tmp_path):
    """A cache file cut short or with a bad CRC is decoded again, not a crash; a 16-bit PNG
    sequence reads as 8-bit (not its low byte)."""
    cache_dir = str(tmp_path / "cache")
    first, _, _ = video_files.load(video_dir, size=8, frames=3, split="all", cache_dir=cache_dir)
    (entry,) = [os.path.join(cache_dir, n) for n in os.listdir(cache_dir)]
    data = bytearray(open(entry, "rb").read())
    for damaged in (bytes(data[: len(data) // 2]),
                    bytes(data[:200]) + bytes(b ^ 0xFF for b in data[200:220]) + bytes(data[220:])):
        with open(entry, "wb") as f:
            f.write(damaged)
        again, _, hit = video_files.load(video_dir, size=8, frames=3, split="all", cache_dir=cache_dir)
        assert not hit
        np.testing.assert_array_equal(again, first)
    deep = tmp_path / "deep"
    (deep / "v").mkdir(parents=True)
    cv2.imwrite(str(deep / "v" / "0.png"), np.full((8, 8, 3), 30000, np.uint16))
    vids, _, _ = video_files.load(str(deep), size=8, frames=1, split="all", cache_dir=cache_dir)
    assert abs(int(vids[0, 0, 4, 4, 0]) - round(30000 / 257)) <= 1, vids[0, 0, 4, 4]


def test_video_files_split_deterministic_disjoint(tmp_path):
    d = tmp_path / "many"
    d.mkdir()
    for i in range(10):
        seq = d / f"v{i:02d}"
        seq.mkdir()
        cv2.imwrite(str(seq / "0.png"), np.full((8, 8, 3), i * 20, np.uint8))
    kw = dict(size=8, frames=1, test_fraction=0.2, seed=3, cache_dir=str(tmp_path / "c"))
    _, train, _ = video_files.load(str(d), split="train", **kw)
    _, test, _ = video_files.load(str(d), split="test", **kw)
    _, test2, _ = video_files.load(str(d), split="test", **{**kw, "cache_dir": str(tmp_path / "c2")})
    assert len(train) == 8 and len(test) == 2 and not set(train) & set(test)
    assert test == test2


# -- bad input -----------------------------------------------------------------------------------
def test_bad_input_errors_name_the_problem(tmp_path):
    missing = str(tmp_path / "nope")
    with pytest.raises(FileNotFoundError, match="nope"):
        distractors.make("natural", video_dir=missing, agent_fraction=0.0)
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(ValueError, match="empty"):
        video_files.load(str(empty))
    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / "junk.mp4").write_bytes(b"this is not a video")
    with pytest.raises(ValueError, match="junk.mp4"):
        video_files.load(str(bad), split="all", cache_dir=str(tmp_path / "c"))
    with pytest.raises(ValueError, match="unknown distractor kind 'kinetics'.*natural.*shifted-agent"):
        distractors.make("kinetics")
    with pytest.raises(ValueError, match="level"):
        distractors.make("procedural", level=4)
    with pytest.raises(ValueError, match="split"):
        distractors.make("procedural", split="val")
    with pytest.raises(ValueError, match="video_dir"):
        distractors.make("procedural", video_dir=str(bad))


def test_skip_unreadable_warns_and_lists(tmp_path):
    d = tmp_path / "mixed"
    d.mkdir()
    (d / "broken.avi").write_bytes(b"\x00" * 64)
    seq = d / "good"
    seq.mkdir()
    cv2.imwrite(str(seq / "0.png"), np.full((8, 8, 3), 7, np.uint8))
    (seq / "1.png").write_bytes(b"not a png")
    with pytest.raises(ValueError, match="broken.avi"):
        video_files.load(str(d), size=8, frames=2, split="all", cache_dir=str(tmp_path / "c"))
    with pytest.raises(ValueError, match="1.png"):  # an unreadable frame is named too
        video_files.decode_image_folder(str(seq), 8, 2, skip_unreadable=False, skipped=[])
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        vids, names, _ = video_files.load(str(d), size=8, frames=2, split="all",
                                          cache_dir=str(tmp_path / "c"), skip_unreadable=True)
    assert names == ["good"] and vids.shape == (1, 2, 8, 8, 3)
    msg = " ".join(str(w.message) for w in caught)
    assert "broken.avi" in msg and "1.png" in msg
    with warnings.catch_warnings(record=True) as caught:   # from the cache: listed again
        warnings.simplefilter("always")
        _, _, hit = video_files.load(str(d), size=8, frames=2, split="all",
                                     cache_dir=str(tmp_path / "c"), skip_unreadable=True)
    msg = " ".join(str(w.message) for w in caught)
    assert hit and "broken.avi" in msg and "1.png" in msg and "when the cache was built" in msg
    only_bad = tmp_path / "only_bad"
    only_bad.mkdir()
    (only_bad / "x.mp4").write_bytes(b"nope")
    with pytest.raises(ValueError, match="nothing decodable"):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            video_files.load(str(only_bad), size=8, frames=2, split="all",
                             cache_dir=str(tmp_path / "c"), skip_unreadable=True)


def test_default_ground_plane_alpha_follows_dcs():
    assert distractors.default_ground_plane_alpha("walker-walk") == 1.0
    assert distractors.default_ground_plane_alpha("cheetah-run") == 1.0
    assert distractors.default_ground_plane_alpha("reacher-easy") == 0.0
    assert distractors.default_ground_plane_alpha("quadruped-walk") == 0.3
    dist = distractors.make("procedural", image_size=8, task="finger-spin", num_videos=2, frames=1)
    assert dist.ground_plane_alpha == 0.3


# -- agent-behind-agent --------------------------------------------------------------------------
class _FakeEnv:
    """A square whose position integrates the actions, drawn on a plain backdrop (pure JAX)."""

    action_size = 2

    def __init__(self, size):
        self.size = size

    def reset(self, rng):
        return jax.random.uniform(rng, (2,), minval=4.0, maxval=self.size - 4.0)

    def step(self, state, action):
        return jnp.clip(state + 2.0 * action, 0.0, self.size - 1.0)

    def render(self, state):
        idx = jnp.arange(self.size)
        on = (jnp.abs(idx[:, None] - state[0]) < 3) & (jnp.abs(idx[None, :] - state[1]) < 3)
        rgb = jnp.where(on[..., None], jnp.array([250, 120, 0], jnp.uint8), jnp.uint8(40))
        return {"rgb": rgb, "segmentation": jnp.where(on, 1, -1)}


def test_agent_videos_record_shift_cache(tmp_path):
    kw = dict(size=16, frames=6, num_videos=3, test_fraction=0.0, split="all",
              cache_dir=str(tmp_path), env=_FakeEnv(16))
    from mjx_infopower.distractors import agent

    vids, names = agent.load("fake-task", **kw)
    assert vids.shape == (3, 6, 16, 16, 3) and len(os.listdir(tmp_path)) == 1
    assert names == [f"agent-fake-task-0-{i}" for i in range(3)]
    # The agent moves: frames differ within a video, and videos differ from each other.
    assert not np.array_equal(vids[0, 0], vids[0, 5]) and not np.array_equal(vids[0], vids[1])
    # Frame 0 is the reset state, as the env renders it.
    env = _FakeEnv(16)
    first = env.render(env.reset(jax.random.split(jax.random.fold_in(jax.random.key(0), 1))[0]))["rgb"]
    np.testing.assert_array_equal(vids[1, 0], first)
    shifted, snames = agent.load("fake-task", shifted=True, **kw)
    assert len(os.listdir(tmp_path)) == 1  # same cache entry
    px = 4  # 0.25 * 16
    np.testing.assert_array_equal(shifted[0][..., px:, :], vids[0][..., :-px, :])  # even: right
    np.testing.assert_array_equal(shifted[1][..., :-px, :], vids[1][..., px:, :])  # odd: left
    assert snames[0].startswith("shifted-agent")
    grey, _ = agent.load("fake-task", grayscale=True, **kw)
    np.testing.assert_array_equal(grey[..., 0], grey[..., 2])


def test_natural_mixes_agent_videos_one_in_three(tmp_path):
    dist = distractors.make("natural", image_size=16, num_videos=4, frames=3, num_agent_videos=2,
                            test_fraction=0.0, split="all", cache_dir=str(tmp_path),
                            agent_env=_FakeEnv(16))
    assert dist.videos.shape == (6, 3, 16, 16, 3)
    assert [n.split("-")[0] for n in dist.names] == ["procedural"] * 4 + ["agent"] * 2
    np.testing.assert_allclose(np.asarray(dist.weights)[4:].sum(), 1 / 3, atol=1e-6)
    d = jax.vmap(dist.init)(jax.random.split(jax.random.key(0), 600))
    share = float(np.mean(np.asarray(d.video) >= 4))
    assert abs(share - 1 / 3) < 0.07, share
    # ... and at every switch too: the eval split's 10 videos + 1 agent video keep the third
    # (excluding the current video across both groups gave the agent video 0.27)
    few = playback.Distractor(np.zeros((11, 3, 4, 4, 3), np.uint8), switch_every=1,
                     weights=[2 / 30] * 10 + [1 / 3])
    keys = jax.random.split(jax.random.key(1), 4000)
    state = jax.vmap(few.init)(keys)
    shares = []
    for step in range(6):
        state = jax.vmap(few.advance)(state, jax.vmap(lambda k: jax.random.fold_in(k, step))(keys))
        shares.append(float(np.mean(np.asarray(state.video) == 10)))
    assert all(abs(x - 1 / 3) < 0.03 for x in shares), shares
    natural = np.asarray(state.video)[np.asarray(state.video) < 10]
    assert np.bincount(natural, minlength=10).min() > 0.07 * len(natural)   # uniform within
    only = distractors.make("shifted-agent", image_size=16, frames=3, num_agent_videos=2,
                            test_fraction=0.0, split="all", cache_dir=str(tmp_path),
                            agent_env=_FakeEnv(16))
    assert only.videos.shape == (2, 3, 16, 16, 3) and only.kind == "shifted-agent"


@pytest.mark.slow
def test_agent_videos_with_real_env(tmp_path):
    """Recordings of the real cartpole through envs.make + our renderer (compiles: ~1 min CPU)."""
    from mjx_infopower import envs
    from mjx_infopower.distractors import agent

    vids, names = agent.load("cartpole-balance", size=16, frames=3, num_videos=2, split="all",
                             cache_dir=str(tmp_path))
    assert vids.shape == (2, 3, 16, 16, 3) and vids.std() > 5
    env = envs.make("cartpole-balance", image_size=16, distractor=None)
    k_reset = jax.random.split(jax.random.fold_in(jax.random.key(0), 1))[0]
    np.testing.assert_array_equal(vids[1, 0], jax.jit(lambda k: env.render(env.reset(k))["rgb"])(k_reset))
    again, _ = agent.load("cartpole-balance", size=16, frames=3, num_videos=2, split="all",
                          cache_dir=str(tmp_path))  # cache hit: no recompilation
    np.testing.assert_array_equal(vids, again)


# ---- both splits in one bank (one env running training and evaluation episodes) ----------------

def _play(dist, key, split, steps=12):
    """(state after init, videos [steps], frames [steps]) of one env playing `steps` agent steps."""
    s = dist.init(key, split=split)

    def body(s, k):
        s = dist.advance(s, k)
        return s, (s.video, dist.frame(s))
    return s, jax.lax.scan(body, s, jax.random.split(key, steps))[1]


def test_two_splits_play_each_split_exactly_as_its_own_distractor():
    # Weight groups in both splits (the natural mix's form): each split of the joined bank draws
    # exactly what its one-split Distractor draws from the same key, at init and at every switch.
    train = playback.Distractor(_bank(V=5, F=6, size=4, seed=0), weights=[1, 1, 1, 2, 2], switch_every=2)
    test = playback.Distractor(_bank(V=3, F=6, size=4, seed=1), weights=[1, 1, 3], switch_every=2)
    both = playback.TwoSplitDistractor(train, test)
    assert both.num_train == 5 and both.num_videos == 8 and both.names == train.names + test.names
    np.testing.assert_array_equal(both.videos, np.concatenate([train.videos, test.videos]))
    keys = jax.random.split(jax.random.key(0), 32)
    play = jax.jit(jax.vmap(lambda k, s: _play(both, k, s)))
    for split, alone, offset in ((0, train, 0), (1, test, 5)):
        s, (videos, frames) = play(keys, jnp.full(32, split))
        s1, (videos1, frames1) = jax.jit(jax.vmap(lambda k: _play(alone, k, None)))(keys)
        np.testing.assert_array_equal(s.video, s1.video + offset)
        np.testing.assert_array_equal(s.frame, s1.frame)
        np.testing.assert_array_equal(videos, videos1 + offset)
        np.testing.assert_array_equal(frames, frames1)
        np.testing.assert_array_equal(both.split_of(s), np.full(32, split))
        assert len(np.unique(videos)) == alone.num_videos          # the switches do switch
    # mixed splits in one vmap: each env stays in its own
    split = jnp.arange(32) % 2
    s, (videos, _) = play(keys, split)
    np.testing.assert_array_equal(np.asarray(videos) >= 5, np.broadcast_to((np.asarray(split) == 1)[:, None], videos.shape))


def test_two_splits_from_make_and_their_errors():
    kw = dict(image_size=8, num_videos=10, frames=4, test_fraction=0.3, seed=3)
    train, test = (distractors.make("procedural", split=s, **kw) for s in ("train", "test"))
    both = distractors.make("procedural", split="train+test", **kw)
    assert isinstance(both, distractors.TwoSplitDistractor) and both.num_train == train.num_videos == 7
    np.testing.assert_array_equal(both.videos, np.concatenate([train.videos, test.videos]))
    assert both.names == train.names + test.names and both.with_videos(both.videos).num_train == 7
    with pytest.raises(ValueError, match="train\\+test"):
        train.init(jax.random.key(0), split=1)
    with pytest.raises(ValueError, match="unknown split 'tran'.*train\\+test"):
        distractors.make("procedural", split="tran", **kw)
    with pytest.raises(ValueError, match="num_frames"):
        playback.TwoSplitDistractor(train, distractors.make("procedural", split="test", **{**kw, "frames": 5}))
