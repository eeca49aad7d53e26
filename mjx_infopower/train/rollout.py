"""One episode of interaction as a `lax.scan`: reset, then exactly L env steps, in replay layout.

Used for the random prefill, for collection with the exploring policy and for evaluation. The
trainer never relies on the env's auto-reset: each episode starts from `env.reset` (docs/INTERFACES.md).
Cost: L env steps (each `action_repeat` physics steps and one render) plus L `act` calls.
"""

from __future__ import annotations

from typing import Callable

import jax
import jax.numpy as jnp


def rollout(env, act_fn: Callable, carry0, rng, n_steps: int, level) -> dict:
  """One episode: reset, then `n_steps` env steps with `act_fn(carry, obs, prev_action, first, key)`.

  Returns the trajectory in replay layout, [n_steps + 1, ...] (the reset frame first, with zero
  action and reward), plus `qpos` / `qvel` after each frame (for the similarity metric) and `done`.
  """
  k_reset, k_run = jax.random.split(rng)
  s0 = env.reset(k_reset, level=level)          # level: traced distractor level (ignored without one)
  a0 = jnp.zeros((env.action_size,), jnp.float32)

  def frame(s, action):
    return dict(obs=s.obs, action=action, reward=jnp.asarray(s.reward, jnp.float32),
                first=jnp.asarray(s.info["first"], bool), qpos=s.info["qpos"], qvel=s.info["qvel"])

  def step(c, key):
    s, acarry, prev_a = c
    acarry, action = act_fn(acarry, s.obs, prev_a, s.info["first"], key)
    action = jnp.clip(action, -1.0, 1.0)
    s = env.step(s, action)
    return (s, acarry, action), frame(s, action)

  _, traj = jax.lax.scan(step, (s0, carry0, a0), jax.random.split(k_run, n_steps))
  start = frame(s0, a0)
  start["reward"] = jnp.zeros_like(start["reward"])
  start["first"] = jnp.ones_like(start["first"])
  traj = jax.tree.map(lambda x0, xs: jnp.concatenate([x0[None], xs], 0), start, traj)
  assert traj["obs"].shape[0] == n_steps + 1, traj["obs"].shape
  return traj
