"""Replay ring buffer: insert wraps at capacity; sampled sequences are consecutive in write order,
never cross the write head, and carry the `first` flags of episode starts."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjx_infopower.train import replay


def _episode(start_step: int, length: int, action_size: int = 2):
  """An episode of `length` frames whose reward is its global write step (to check order)."""
  steps = np.arange(start_step, start_step + length)
  return {
      "obs": jnp.asarray(np.broadcast_to((steps % 251)[:, None, None, None], (length, 4, 4, 3)), jnp.uint8),
      "action": jnp.asarray(np.stack([steps, -steps], -1), jnp.float32)[:, :action_size],
      "reward": jnp.asarray(steps, jnp.float32),
      "first": jnp.asarray(np.arange(length) == 0),
  }


def test_insert_wraps_and_sequences_never_cross_write_head():
  cap, ep_len, T = 23, 6, 5
  state = replay.init(cap, (4, 4, 3), 2)
  insert = jax.jit(replay.insert)
  sample = jax.jit(replay.sample, static_argnums=(2, 3))
  step = 0
  for n_ep in range(9):  # 54 frames through a 23-frame ring: wraps twice
    state = insert(state, _episode(step, ep_len))
    step += ep_len
    assert int(state.written) == step
    size = int(state.size())
    assert size == min(step, cap)
    if size < T:
      continue
    batch = sample(state, jax.random.PRNGKey(n_ep), 64, T)
    r = np.asarray(batch["reward"])                           # global write step of each frame
    assert batch["obs"].shape == (64, T, 4, 4, 3) and batch["obs"].dtype == jnp.uint8
    # consecutive in write order (never jumps across the head from newest to stale frames)
    np.testing.assert_array_equal(np.diff(r, axis=1), 1.0)
    # inside the window of the newest min(written, C) frames
    assert r.min() >= step - size and r.max() <= step - 1, (r.min(), r.max(), step, size)
    # first flags sit exactly on episode starts (global step multiple of ep_len)
    np.testing.assert_array_equal(np.asarray(batch["first"]), (r % ep_len) == 0)
    np.testing.assert_array_equal(np.asarray(batch["obs"])[..., 0, 0, 0], r % 251)
    np.testing.assert_array_equal(np.asarray(batch["action"])[..., 0], r)
  # after wrapping, the sampler reaches both ends of the window
  starts = set()
  for i in range(20):
    starts |= set(np.asarray(sample(state, jax.random.PRNGKey(100 + i), 64, T)["reward"])[:, 0].tolist())
  assert min(starts) == step - cap and max(starts) == step - T


def test_insert_larger_than_capacity_is_refused():
  state = replay.init(4, (4, 4, 3), 2)
  with pytest.raises(ValueError, match="capacity 4"):
    replay.insert(state, _episode(0, 5))


def test_nbytes_matches_allocation():
  state = replay.init(10, (8, 8, 3), 3)
  real = sum(x.nbytes for x in jax.tree.leaves(state))
  assert replay.nbytes(10, (8, 8, 3), 3) == real == 10 * (8 * 8 * 3 + 12 + 4 + 1) + 4


def test_streams_keep_each_sequence_inside_one_stream():
  S, per, n, T = 3, 10, 4, 5
  state = replay.init(S * per, (4, 4, 3), 2, streams=S)
  insert = jax.jit(replay.insert)
  for chunk in range(5):   # 20 frames per stream through rings of 10: wraps
    ep = [_episode(chunk * n, n) for _ in range(S)]
    rows = {k: jnp.stack([e[k] for e in ep]) for k in replay.FIELDS}
    rows["reward"] = rows["reward"] + 1000.0 * jnp.arange(S)[:, None]   # stream id in the thousands
    state = insert(state, rows)
  assert int(state.written) == 20 and int(state.size()) == per
  batch = jax.jit(replay.sample, static_argnums=(2, 3))(state, jax.random.PRNGKey(0), 256, T)
  r = np.asarray(batch["reward"])
  stream, step = r // 1000, r % 1000
  assert (stream == stream[:, :1]).all() and set(stream[:, 0].tolist()) == {0, 1, 2}
  np.testing.assert_array_equal(np.diff(step, axis=1), 1.0)
  assert step.min() >= 20 - per and step.max() <= 19
  with pytest.raises(ValueError, match="not a multiple of its 3 streams"):
    replay.init(10, (4, 4, 3), 2, streams=3)
  with pytest.raises(ValueError, match="3 streams of 10"):
    replay.insert(state, {k: jnp.concatenate([v, v, v], 1) for k, v in rows.items()})
