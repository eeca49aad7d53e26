"""Behaviour learning on imagined latent rollouts (sec:practical "Planning objective"; Dreamer,
Hafner et al. 2020, eqs. 5-8): tanh-Gaussian actor and value net trained on lambda-returns of
H-step prior rollouts started from every posterior state of the batch.

Imagined reward of state z_k (k = 1..H), reached from z_{k-1} by a_{k-1} ~ pi(. | z_{k-1}):
    r_k = E[q(r | z_k)] + w * log q_psi(a_{k-1} | z_k, z_{k-1})
(the paper's value estimate V(z_t) ~ E[ln q(r_t | z_t) + ln q_psi(a_{t-1} | z_t, z_{t-1})]),
or, with cfg.policy_entropy, w * (log q_psi - log pi(a_{k-1} | z_{k-1})), the whole one-sample
empowerment bound (empowerment.py). w is the traced empowerment weight; the term is present only
when cfg.empowerment_policy. cfg.empowerment_center subtracts log q_psi's constant normaliser (its
value at a perfect prediction), which the value net otherwise learns as an offset first. The
entropy is off by default: with weight 1 it outweighed a sparse reward and kept the policy random
(docs/PERF_NOTES.md, the point-mass check).
The actor maximises the lambda-return by backpropagating through the dynamics (Dreamer's analytic
gradient); world-model parameters are constants here.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from mjx_infopower.agents import config as config_lib, dists, empowerment, rssm


def _lambda_inputs(reward, value, bootstrap, discount: float, lambda_: float):
  assert reward.shape == value.shape and bootstrap.shape == value.shape[1:], (
      reward.shape, value.shape, bootstrap.shape)
  next_value = jnp.concatenate([value[1:], bootstrap[None]], 0)
  return reward + discount * (1.0 - lambda_) * next_value


def lambda_return(reward, value, bootstrap, discount: float, lambda_: float):
  """Dreamer's TD(lambda) return over the time axis 0:

      R_k = r_k + discount * ((1 - lambda) V_{k+1} + lambda R_{k+1}),  R_{K} := bootstrap,

  with V_{k+1} = value[k + 1] for k < K - 1 and bootstrap for k = K - 1. reward, value [K, N].
  Computed in closed form, R = M x + g^(K - k) bootstrap with x_k = r_k + discount (1 - lambda)
  V_{k+1}, g = discount lambda and M[k, j] = g^(j - k) for j >= k: one [K, K] matmul (f32 at full
  precision) instead of the recurrence's K dependent steps, which cost ~8 kernel launches each
  forward and backward on a GPU (the one-seed update's 114 in `returns`; docs/PERF_NOTES.md,
  thirty-ninth session). `lambda_return_scan` is the recurrence itself, the reference.
  """
  x = _lambda_inputs(reward, value, bootstrap, discount, lambda_)
  K, g = x.shape[0], discount * lambda_
  k = np.arange(K)
  expo = k[None, :] - k[:, None]                                        # j - k
  weights = np.where(expo >= 0, g ** np.maximum(expo, 0), 0.0)         # [K, K], upper triangle
  tail = (g ** (K - k)).reshape((K,) + (1,) * (x.ndim - 1))            # g^(K - k)
  returns = jnp.tensordot(jnp.asarray(weights, x.dtype), x, axes=(1, 0),
                          precision=jax.lax.Precision.HIGHEST)
  return returns + jnp.asarray(tail, x.dtype) * bootstrap[None].astype(x.dtype)


def lambda_return_scan(reward, value, bootstrap, discount: float, lambda_: float):
  """`lambda_return` as the reversed lax.scan of its recurrence (the reference it is tested
  against)."""
  x = _lambda_inputs(reward, value, bootstrap, discount, lambda_)

  def step(agg, inp):
    ret = inp + discount * lambda_ * agg
    return ret, ret

  _, returns = jax.lax.scan(step, bootstrap, x, reverse=True)
  return returns


def make_policy(nets):
  """policy(actor_params, feat, eps) -> (action, log_prob): a reparameterised tanh-Gaussian
  sample."""
  def policy(actor_params, feat, eps):
    mean, std = nets.actor.apply(actor_params, feat)
    return dists.tanh_gaussian_from_noise(eps, mean, std)
  return policy


@functools.partial(jax.custom_vjp, nondiff_argnums=(0,))
def actor_and_critic_view(apply, params, x):
  """(y, y) for y = apply(params, x), one forward read two ways: the first output's gradient goes
  to x alone (as apply(stop_gradient(params), x)), the second's to params alone (as
  apply(params, stop_gradient(x))). behavior_loss's value net, whose targets for the actor and
  whose regression for the value loss are the same forward on the imagined states (Dreamer's two
  calls: `value_once=False`, the reference)."""
  y = apply(params, x)
  return y, y


def _view_fwd(apply, params, x):
  y, vjp = jax.vjp(apply, params, x)
  return (y, y), vjp


def _view_bwd(apply, vjp, cotangents):
  to_x, to_params = cotangents
  # two pullbacks of one linearisation; XLA drops the half of each that is not returned
  return vjp(to_params)[0], vjp(to_x)[1]


actor_and_critic_view.defvjp(_view_fwd, _view_bwd)


def behavior_loss(nets, cfg: config_lib.AgentConfig, actor_params, value_params, model_params,
                  start, emp_weight, rng):
  """Actor loss + value loss on one imagined rollout; returns (loss, metrics).

  `start`: posterior states, dict of [N, .] (stop_gradient applied here). The actor loss sees the
  value net through stop_gradient and the value loss sees the rollout through stop_gradient, so
  one gradient of the sum gives each network exactly its own Dreamer gradient.
  """
  model_params = jax.lax.stop_gradient(model_params)
  start = jax.lax.stop_gradient(start)
  H = cfg.horizon
  with jax.named_scope("imagine"):
    states, actions, log_pi = rssm.imagine(nets.rssm, model_params["rssm"], start,
                                           make_policy(nets), H, nets.actor.action_size, rng,
                                           cfg.scan_unroll, actor_params, cfg.hoist_scan_grads,
                                           cfg.dw_chunks)
  feat = rssm.feature(states)                                                  # [H + 1, N, D]
  N = feat.shape[1]
  # The returns read the reward of states 1..H-1 (V(z_H) bootstraps): `trim_last_reward` computes
  # the reward head and the bonus there alone (R = H - 1 rows), else on all H (the reference).
  R = H - 1 if cfg.trim_last_reward else H
  reward = nets.reward.apply(model_params["reward"], feat[1:R + 1])[..., 0]    # [R, N]
  metrics = {"behavior/reward": jnp.mean(reward)}
  if cfg.empowerment_policy:
    x = empowerment.inverse_input(cfg.inverse_features, states)
    log_q = empowerment.inverse_log_prob(nets.inverse, model_params["inverse"], x[1:R + 1],
                                         x[:R], actions[:R])
    if cfg.empowerment_center:   # a constant: the bonus <= 0, no action's gradient changes
      log_q = log_q - empowerment.log_normalizer(nets.actor.action_size, cfg.inverse_std)
    bonus = (empowerment.bound(log_q, log_pi[:R]) if cfg.policy_entropy else log_q)  # [R, N]
    reward = reward + emp_weight * bonus
    metrics["behavior/empowerment"] = jnp.mean(bonus)
  if cfg.value_once:   # one forward of V on z_1..z_H for the returns and the value regression
    value, value_pred = actor_and_critic_view(nets.value.apply, value_params, feat[1:])
    value, value_pred = value[..., 0], value_pred[:-1, :, 0]                 # [H, N], [H-1, N]
  else:
    value = nets.value.apply(jax.lax.stop_gradient(value_params), feat[1:])[..., 0]  # [H, N]
    value_pred = nets.value.apply(value_params, jax.lax.stop_gradient(feat[1:-1]))[..., 0]
  assert reward.shape == (R, N) and value.shape == (H, N), (reward.shape, value.shape, (R, H, N))
  # Dreamer: returns for states 1..H-1, bootstrapped with V(z_H).
  with jax.named_scope("returns"):
    returns = lambda_return(reward[:H - 1], value[:-1], value[-1], cfg.discount, cfg.lambda_)
  weight = cfg.discount ** jnp.arange(H - 1, dtype=jnp.float32)[:, None]      # [H-1, 1]
  actor_loss = -jnp.mean(weight * returns)
  value_loss = jnp.mean(weight * 0.5 * (value_pred - jax.lax.stop_gradient(returns)) ** 2)
  metrics.update({"loss/actor": actor_loss, "loss/value": value_loss,
                  "behavior/return": jnp.mean(returns), "behavior/entropy": -jnp.mean(log_pi)})
  return actor_loss + value_loss, metrics
