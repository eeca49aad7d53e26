"""Interaction as a `lax.scan`, in replay layout: whole episodes (`rollout`) or a continuing stream.

`rollout`: reset, then exactly L env steps. Used for the random prefill, for collection with the
exploring policy and for evaluation; each episode starts from `env.reset` (docs/INTERFACES.md).
Cost: L env steps (each `action_repeat` physics steps and one render) plus L `act` calls.

`stream` (config `collect_steps`): an env that runs on across calls, n ticks a call. A tick is one
`env.step`; the tick after an episode's L-th step is the env's own auto-reset, which writes the
next episode's first frame (reward 0, action ignored, `first`), so the frames are the same rows
as `rollout`'s: an episode is its first frame and L steps, L + 1 ticks, at the same cost per tick.
"""

from __future__ import annotations

from typing import Callable

import jax
import jax.numpy as jnp


def frame(s, action) -> dict:
  """The replay row of env state `s` reached by `action`, with the simulator state after it."""
  return dict(obs=s.obs, action=action, reward=jnp.asarray(s.reward, jnp.float32),
              first=jnp.asarray(s.info["first"], bool), qpos=s.info["qpos"], qvel=s.info["qvel"])


def first_frame(env, s) -> tuple[jax.Array, dict]:
  """(zero action, replay row) of reset state `s`: an episode's first frame, reward 0, `first`."""
  a0 = jnp.zeros((env.action_size,), jnp.float32)
  row = frame(s, a0)
  row["reward"], row["first"] = jnp.zeros_like(row["reward"]), jnp.ones_like(row["first"])
  return a0, row


def stream_start(env, rng, carry0, level) -> tuple[dict, dict]:
  """(stream, row): a new episode's reset state as a stream (see `stream`) and its first row."""
  s = env.reset(rng, level=level)
  a0, row = first_frame(env, s)
  return {"env": s, "carry": carry0, "action": a0, "ep_return": jnp.zeros((), jnp.float32),
          "t": jnp.zeros((), jnp.int32)}, row


def stream(env, act_fn: Callable, st: dict, rng, n_ticks: int, episode_len: int, action_repeat: int):
  """`n_ticks` ticks of a continuing env -> (stream, rows [n_ticks, ...], finished, env_steps).

  `st`: the env state, `act_fn`'s carry, the action of the current frame's row, the current
  episode's return and agent steps so far (from `stream_start`, then from the last call). An
  episode ends after `episode_len` agent steps (or when the env says done): the next tick is the
  env's auto-reset. `finished` [n_ticks]: the return of the episode that ended at that tick, NaN
  elsewhere; `env_steps`: the control steps taken (`action_repeat` per tick that was not a reset).
  """
  def tick(c, key):
    s, acarry, prev_a = c["env"], c["carry"], c["action"]
    ended = tick_ended(s.done, c["t"], episode_len)
    s = s.replace(done=jnp.where(ended, jnp.ones_like(s.done), s.done))   # the env resets next
    acarry, action = act_fn(acarry, s.obs, prev_a, s.info["first"], key)
    action = tick_action(ended, action)
    s = env.step(s, action)
    finished, ep_return, t = tick_counts(ended, c["ep_return"], c["t"], s.reward)
    return {"env": s, "carry": acarry, "action": action, "ep_return": ep_return, "t": t}, (frame(s, action), finished)

  st, (rows, finished) = jax.lax.scan(tick, st, jax.random.split(rng, n_ticks))
  resets = jnp.sum(rows["first"].astype(jnp.int32))
  return st, rows, finished, (n_ticks - resets) * action_repeat


# A stream tick's bookkeeping, shared with stream_eval.collect (which steps its K envs batched
# beside the eval envs); every argument may carry leading batch axes.
def tick_ended(done, t, episode_len: int):
  """bool: the episode has ended (the env said done, or `episode_len` agent steps were taken), so
  this tick is the env's auto-reset."""
  return (done > 0) | (t >= episode_len)


def tick_action(ended, action):
  """The action `env.step` gets: clipped to [-1, 1]; zeros at a reset, which ignores it."""
  return jnp.where(ended[..., None], 0.0, jnp.clip(action, -1.0, 1.0))


def tick_counts(ended, ep_return, t, reward):
  """(finished, ep_return, t) after a tick that stepped to `reward`: the return of the episode
  that ended at it (NaN elsewhere), and the running return and agent steps of the current one."""
  return (jnp.where(ended, ep_return, jnp.nan), jnp.where(ended, 0.0, ep_return + reward),
          jnp.where(ended, 0, t + 1))


def rollout(env, act_fn: Callable, carry0, rng, n_steps: int, level) -> dict:
  """One episode: reset, then `n_steps` env steps with `act_fn(carry, obs, prev_action, first, key)`.

  Returns the trajectory in replay layout, [n_steps + 1, ...] (the reset frame first, with zero
  action and reward), plus `qpos` / `qvel` after each frame (for the similarity metric) and `done`.
  """
  k_reset, k_run = jax.random.split(rng)
  s0 = env.reset(k_reset, level=level)          # level: traced distractor level (ignored without one)
  a0, start = first_frame(env, s0)

  def step(c, key):
    s, acarry, prev_a = c
    acarry, action = act_fn(acarry, s.obs, prev_a, s.info["first"], key)
    action = jnp.clip(action, -1.0, 1.0)
    s = env.step(s, action)
    return (s, acarry, action), frame(s, action)

  _, traj = jax.lax.scan(step, (s0, carry0, a0), jax.random.split(k_run, n_steps))
  traj = jax.tree.map(lambda x0, xs: jnp.concatenate([x0[None], xs], 0), start, traj)
  assert traj["obs"].shape[0] == n_steps + 1, traj["obs"].shape
  return traj
