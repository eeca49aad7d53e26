"""Dreamer's recurrent state-space model (RSSM): GRU deterministic state (200) and a Gaussian
stochastic state (30) with a prior p(z_t | h_t) and a posterior q(z_t | h_t, o_t).

Paper: sec:practical, the forward model q_chi(z_t | z_{t-1}, a_{t-1}) and the posterior
p(z_t | z_{t-1}, a_{t-1}, o_t); sizes from the appendix. The module has single-step methods; the
scans over time (`observe` for training and `latents`, `imagine` for behaviour) are plain functions
so the actor's one-step `act` reuses exactly the same `obs_step`.

A state is a dict of arrays {"deter": [.., deter], "stoch": [.., stoch], "mean", "std"}.
"""

from __future__ import annotations

from typing import Any, Callable

import flax.linen as nn
import jax
import jax.numpy as jnp

from mjx_infopower.agents import scan_grads

State = dict


def zero_state(deter: int, stoch: int, batch_shape=()) -> State:
  z = lambda n: jnp.zeros(tuple(batch_shape) + (n,), jnp.float32)
  return {"deter": z(deter), "stoch": z(stoch), "mean": z(stoch), "std": jnp.ones(
      tuple(batch_shape) + (stoch,), jnp.float32)}


def feature(state: State):
  """Latent feature [stoch, deter] used by every head: [..., stoch + deter]."""
  return jnp.concatenate([state["stoch"], state["deter"]], -1)


class GRU(nn.Module):
  """GRU cell with all three gates from one matmul of [x, h]: DreamerV2's cell (the reset gate
  scales the whole candidate pre-activation, the update gate has a -1 bias), not Keras's GRU of
  Dreamer v1; one kernel per step instead of six."""
  features: int
  dtype: Any = jnp.float32

  @nn.compact
  def __call__(self, h, x):
    parts = nn.Dense(3 * self.features, dtype=self.dtype, name="gates")(
        jnp.concatenate([x.astype(self.dtype), h.astype(self.dtype)], -1)).astype(jnp.float32)
    reset, cand, update = jnp.split(parts, 3, -1)
    cand = jnp.tanh(jax.nn.sigmoid(reset) * cand)
    update = jax.nn.sigmoid(update - 1.0)   # biased towards keeping h at init
    return update * cand + (1.0 - update) * h.astype(jnp.float32)


class RSSM(nn.Module):
  """Single steps of the RSSM, split so the training scan carries only what the recurrence needs:
  `deter_step` (h_t from h_{t-1}, z_{t-1}, a_{t-1}), `prior_stats` (p(z_t | h_t)) and
  `post_stats` (q(z_t | h_t, o_t), with the embedding's projection `embed_proj` hoisted out)."""
  deter: int = 200
  stoch: int = 30
  hidden: int = 200
  min_std: float = 0.1
  dtype: Any = jnp.float32

  def setup(self):
    dense = lambda n, name, bias=True: nn.Dense(n, dtype=self.dtype, use_bias=bias, name=name)
    self.img_in = dense(self.hidden, "img_in")
    self.gru = GRU(self.deter, dtype=self.dtype, name="gru")
    self.img_hidden = dense(self.hidden, "img_hidden")
    self.img_stats = dense(2 * self.stoch, "img_stats")
    self.obs_deter = dense(self.hidden, "obs_deter")
    self.obs_embed = dense(self.hidden, "obs_embed", bias=False)
    self.obs_stats = dense(2 * self.stoch, "obs_stats")

  def _stats(self, x, layer):
    mean, std = jnp.split(layer(x).astype(jnp.float32), 2, -1)
    return mean, nn.softplus(std) + self.min_std

  def deter_step(self, state: State, action):
    """h_t = GRU(h_{t-1}, elu(Dense([z_{t-1}, a_{t-1}])))."""
    x = jnp.concatenate([state["stoch"], action.astype(jnp.float32)], -1).astype(self.dtype)
    return self.gru(state["deter"], nn.elu(self.img_in(x)))

  def prior_stats(self, deter):
    """(mean, std) of the prior p(z_t | h_t); works on any leading shape."""
    return self._stats(nn.elu(self.img_hidden(deter.astype(self.dtype))), self.img_stats)

  def embed_proj(self, embed):
    """The embedding's share of the posterior's hidden layer (batched outside the scan)."""
    return self.obs_embed(embed.astype(self.dtype)).astype(jnp.float32)

  def post_stats(self, deter, proj):
    """(mean, std) of the posterior q(z_t | h_t, o_t), proj = embed_proj(embedding of o_t)."""
    x = self.obs_deter(deter.astype(self.dtype)).astype(jnp.float32) + proj
    return self._stats(nn.elu(x.astype(self.dtype)), self.obs_stats)

  def img_step(self, state: State, action, eps) -> State:
    """Prior step: (z_{t-1}, a_{t-1}) -> h_t -> p(z_t | h_t); z_t = mean + std * eps (eps = 0:
    the mean). Noise comes in as an argument so scans draw it once, outside the loop."""
    deter = self.deter_step(state, action)
    mean, std = self.prior_stats(deter)
    return {"deter": deter, "stoch": mean + std * eps, "mean": mean, "std": std}

  def obs_step(self, state: State, action, embed, eps):
    """Posterior step: returns (posterior, prior) for o_t with embedding `embed`; eps [..., 2,
    stoch] is the standard-normal noise of the prior ([..., 0, :]) and posterior ([..., 1, :])."""
    prior = self.img_step(state, action, eps[..., 0, :])
    mean, std = self.post_stats(prior["deter"], self.embed_proj(embed))
    post = {"deter": prior["deter"], "stoch": mean + std * eps[..., 1, :], "mean": mean, "std": std}
    return post, prior

  def __call__(self, state, action, embed, eps):   # used only by init to create every parameter
    return self.obs_step(state, action, embed, eps)


def reset_where(first, state: State, action, zero: State):
  """Zero the previous state and action where `first` (start of an episode)."""
  keep = jnp.logical_not(first)[..., None]
  state = jax.tree.map(lambda s, z: jnp.where(keep, s, z), state, zero)
  return state, jnp.where(keep, action, 0.0)


def observe(rssm: RSSM, params, embeds, actions, firsts, rng, sample: bool = True,
            unroll: int = 1, hoist_grads: bool = False, dw_chunks: int = 1):
  """Posterior and prior over a batch of sequences, one lax.scan over time.

  embeds [B, T, E], actions [B, T, A] (action[t] led to obs[t]), firsts bool [B, T].
  The state before t = 0 is zero (as at an episode start); sample=False uses the means. The scan
  carries only the recurrence (GRU and posterior); the embedding projection before it and the
  prior's statistics after it run batched over B x T. Returns (post, prior), dicts of [B, T, .]
  arrays (the prior without a sample: training needs only its mean and std). `hoist_grads`: the
  scan's Dense weight gradients taken after the backward loop (scan_grads.py; same values),
  each as networks.weight_grad(..., dw_chunks).
  """
  B, T = firsts.shape
  assert embeds.shape[:2] == (B, T) and actions.shape[:2] == (B, T), (
      embeds.shape, actions.shape, (B, T))
  zero = zero_state(rssm.deter, rssm.stoch, (B,))
  swap = lambda x: jnp.swapaxes(x, 0, 1)
  proj = rssm.apply(params, swap(embeds), method=RSSM.embed_proj)               # [T, B, hidden]

  def step(p, state, inp):
    proj, action, first, eps = inp
    state, action = reset_where(first, state, action, zero)
    deter = rssm.apply(p, state, action, method=RSSM.deter_step)
    mean, std = rssm.apply(p, deter, proj, method=RSSM.post_stats)
    post = {"deter": deter, "stoch": mean + std * eps, "mean": mean, "std": std}
    return post, post

  shape = (T, B, rssm.stoch)
  eps = jax.random.normal(rng, shape) if sample else jnp.zeros(shape)
  _, post = scan_grads.scan(step, params, zero, (proj, swap(actions), swap(firsts), eps),
                            unroll=unroll, hoist=hoist_grads, name="observe",
                            dw_chunks=dw_chunks)
  post = jax.tree.map(swap, post)
  mean, std = rssm.apply(params, post["deter"], method=RSSM.prior_stats)
  return post, {"deter": post["deter"], "mean": mean, "std": std}


def imagine(rssm: RSSM, params, start: State, policy: Callable, horizon: int, action_size: int,
            rng, unroll: int = 1, policy_params=None, hoist_grads: bool = False,
            dw_chunks: int = 1):
  """Roll the prior forward `horizon` steps from `start` (dict of [N, .]) with actions from
  `policy(policy_params, feat, eps) -> (action, log_prob)` (eps [N, A] standard normal); one
  lax.scan (Dreamer's imagine_ahead), all noise drawn before it. `hoist_grads`: the gradients of
  the Dense layers among `policy_params` taken after the backward loop (scan_grads.py; same
  values; each as networks.weight_grad(..., dw_chunks)); the world model's `params` are
  constants here either way.

  Returns (states, actions, log_probs): states [H + 1, N, .] including the start at index 0;
  actions[k] and log_probs[k] ([H, N, A] and [H, N]) were taken in states[k], leading to
  states[k + 1]. Gradients flow through the actions into the dynamics (the actor's gradient);
  the policy sees the feature with stop_gradient, as Dreamer.
  """
  def step(pp, state, eps):
    eps_act, eps_img = eps
    action, log_prob = policy(pp, jax.lax.stop_gradient(feature(state)), eps_act)
    succ = rssm.apply(params, state, action, eps_img, method=RSSM.img_step)
    return succ, (succ, action, log_prob)

  n = start["deter"].shape[0]
  k_act, k_img = jax.random.split(rng)
  eps = (jax.random.normal(k_act, (horizon, n, action_size)),
         jax.random.normal(k_img, (horizon, n, rssm.stoch)))
  _, (states, actions, log_probs) = scan_grads.scan(step, policy_params, start, eps,
                                                    unroll=unroll, hoist=hoist_grads,
                                                    name="imagine", dw_chunks=dw_chunks)
  states = jax.tree.map(lambda s0, s: jnp.concatenate([s0[None], s], 0), start, states)
  return states, actions, log_probs
