"""On-device replay: a ring buffer of uint8 frames per seed, sampled as fixed-length sequences.

Layout follows DreamerV3's time alignment (docs/INTERFACES.md): at index t, `obs[t]` is what the
agent sees after `action[t]` and `reward[t]`; `first[t]` marks an episode's first frame. Episodes
are written back to back, so a sampled sequence may run from the end of one episode into the start
of the next: the `first` flag there tells the RSSM to reset its state (paper Algorithm 1 samples
`{(a_t, o_t, r_t)}_{t=k}^{k+L}` from the dataset; Dreamer samples across episode boundaries the
same way). A sequence never crosses the write head: it lies wholly inside the `min(written, C)`
most recent frames, in write order, so it never mixes the newest frames with the stale ones they
overwrote.

Streams: with `streams=S > 1` the C frames are S rings of C/S frames, one per env of a seed that
runs continuously across iterations (config `collect_steps`): each insert appends n frames to every
stream at once (`written` counts the frames of one stream), and a sequence lies wholly inside one
stream, so it never joins the frames of two envs. S = 1 is the single ring above, bit for bit.

Memory: `C * (H*W*3 + 4*A + 4 + 1)` bytes per seed; frames stay uint8 until the agent scales them.
Cost: insert is one scatter of N frames; sampling is one gather of B*T frames.
"""

from __future__ import annotations

import flax.struct
import jax
import jax.numpy as jnp

FIELDS = ("obs", "action", "reward", "first")


@flax.struct.dataclass
class ReplayState:
  obs: jax.Array      # uint8 [C, H, W, 3]
  action: jax.Array   # float32 [C, A]
  reward: jax.Array   # float32 [C]
  first: jax.Array    # bool [C]
  written: jax.Array  # int32 []: frames written since init (per stream); next write at written % C_s
  streams: int = flax.struct.field(pytree_node=False, default=1)   # S rings of C / S frames

  @property
  def capacity(self) -> int:
    return self.obs.shape[0]

  @property
  def stream_capacity(self) -> int:
    """Frames per stream, C / S."""
    return self.capacity // self.streams

  def size(self) -> jax.Array:
    """Frames currently held per stream (traced): min(written, C / S)."""
    return jnp.minimum(self.written, self.stream_capacity)


def init(capacity: int, obs_shape: tuple[int, ...], action_size: int, streams: int = 1) -> ReplayState:
  """Empty buffer of `capacity` frames in `streams` rings of equal size (static shapes)."""
  if capacity <= 0:
    raise ValueError(f"replay capacity must be > 0, got {capacity}")
  if streams <= 0 or capacity % streams:
    raise ValueError(f"replay capacity {capacity} is not a multiple of its {streams} streams")
  return ReplayState(
      obs=jnp.zeros((capacity, *obs_shape), jnp.uint8),
      action=jnp.zeros((capacity, action_size), jnp.float32),
      reward=jnp.zeros((capacity,), jnp.float32),
      first=jnp.zeros((capacity,), bool),
      written=jnp.zeros((), jnp.int32),
      streams=streams,
  )


def nbytes(capacity: int, obs_shape: tuple[int, ...], action_size: int) -> int:
  """Device bytes of one seed's buffer, without allocating it."""
  shapes = jax.eval_shape(lambda: init(capacity, obs_shape, action_size))
  return sum(x.size * x.dtype.itemsize for x in jax.tree.leaves(shapes))


def insert(state: ReplayState, traj: dict) -> ReplayState:
  """Appends `traj` (dict of FIELDS, leading dim N, in time order) at the write head, wrapping;
  with S > 1 streams the fields are [S, N, ...]: N frames onto each stream."""
  S, lead = state.streams, traj["obs"].shape[:1 if state.streams == 1 else 2]
  n = lead[-1]
  if n > state.stream_capacity:
    raise ValueError(f"inserting {n} frames into a replay of capacity {state.capacity}"
                     + (f" ({S} streams of {state.stream_capacity})" if S > 1 else ""))
  if S > 1 and lead[0] != S:
    raise ValueError(f"inserting {lead[0]} streams into a replay of {S}")
  for k in FIELDS:
    want = (*lead, *getattr(state, k).shape[1:])
    assert traj[k].shape == want, (k, traj[k].shape, want)
  idx = (state.written + jnp.arange(n, dtype=jnp.int32)) % state.stream_capacity
  if S > 1:
    idx = (jnp.arange(S, dtype=jnp.int32)[:, None] * state.stream_capacity + idx[None]).reshape(-1)
    traj = {k: traj[k].reshape(S * n, *traj[k].shape[2:]) for k in FIELDS}
  return state.replace(
      obs=state.obs.at[idx].set(traj["obs"].astype(jnp.uint8)),
      action=state.action.at[idx].set(traj["action"].astype(jnp.float32)),
      reward=state.reward.at[idx].set(traj["reward"].astype(jnp.float32)),
      first=state.first.at[idx].set(traj["first"].astype(bool)),
      written=state.written + n,
  )


def sample(state: ReplayState, rng: jax.Array, batch_size: int, seq_len: int) -> dict:
  """B sequences of T consecutive frames, uniform over the start positions that fit (and, with
  S > 1, over the streams: each holds as many frames as the others).

  Returns dict obs uint8 [B,T,H,W,3], action f32 [B,T,A], reward f32 [B,T], first bool [B,T].
  The caller guarantees `size() >= seq_len` (program.py checks it statically from the prefill).
  """
  if seq_len > state.stream_capacity:
    raise ValueError(f"seq_len {seq_len} exceeds replay capacity {state.stream_capacity}"
                     + (" per stream" if state.streams > 1 else ""))
  size, cap = state.size(), state.stream_capacity
  oldest = state.written - size                                  # write index of the oldest frame
  if state.streams > 1:
    rng, k_stream = jax.random.split(rng)
    base = cap * jax.random.randint(k_stream, (batch_size, 1), 0, state.streams)
  else:
    base = 0
  offset = jax.random.randint(rng, (batch_size,), 0, jnp.maximum(size - seq_len + 1, 1))
  idx = base + (oldest + offset[:, None] + jnp.arange(seq_len)[None, :]) % cap   # [B, T]
  batch = {k: getattr(state, k)[idx] for k in FIELDS}
  assert batch["obs"].shape == (batch_size, seq_len, *state.obs.shape[1:]), batch["obs"].shape
  return batch
