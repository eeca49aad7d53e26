"""Diagonal Gaussian and tanh-Gaussian densities as plain functions of (mean, std) arrays.

No distribution objects: every function takes arrays and reduces over the last axis, so they
compose with vmap/scan and cost nothing to trace. All computed in float32.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np

# log(2 pi) rounded to float32 (the value jnp.log gave), without touching a JAX backend at import
LOG_2PI = float(np.float32(math.log(2.0 * math.pi)))


def _f32(*xs):
  return [jnp.asarray(x, jnp.float32) for x in xs]


def gaussian_log_prob(x, mean, std):
  """log N(x; mean, diag(std^2)), summed over the last axis."""
  x, mean, std = _f32(x, mean, std)
  z = (x - mean) / std
  return jnp.sum(-0.5 * z * z - jnp.log(std) - 0.5 * LOG_2PI, axis=-1)


def gaussian_entropy(std):
  """Entropy of a diagonal Gaussian, summed over the last axis: sum 0.5 log(2 pi e std^2)."""
  (std,) = _f32(std)
  return jnp.sum(0.5 * (LOG_2PI + 1.0) + jnp.log(std), axis=-1)


def gaussian_kl(mean_q, std_q, mean_p, std_p):
  """KL(N(mean_q, std_q) || N(mean_p, std_p)) for diagonal Gaussians, summed over the last axis."""
  mean_q, std_q, mean_p, std_p = _f32(mean_q, std_q, mean_p, std_p)
  var_ratio = (std_q / std_p) ** 2
  t1 = ((mean_q - mean_p) / std_p) ** 2
  return jnp.sum(0.5 * (var_ratio + t1 - 1.0 - jnp.log(var_ratio)), axis=-1)


def tanh_gaussian_sample(rng, mean, std):
  """Reparameterised sample a = tanh(mean + std * eps), eps ~ N(0, I), and log pi(a)."""
  eps = jax.random.normal(rng, jnp.shape(mean), jnp.float32)
  return tanh_gaussian_from_noise(eps, mean, std)


def tanh_gaussian_from_noise(eps, mean, std):
  """a = tanh(mean + std * eps) for given standard-normal `eps`, and its log-density log pi(a).

  The log-density includes the tanh change of variables, log|d tanh(u)/du| = 2 (log 2 - u -
  softplus(-2u)) (numerically stable form, as in SAC / Dreamer's TanhBijector).
  """
  eps, mean, std = _f32(eps, mean, std)
  u = mean + std * eps
  log_det = 2.0 * (jnp.log(2.0) - u - jax.nn.softplus(-2.0 * u))
  log_prob = gaussian_log_prob(u, mean, std) - jnp.sum(log_det, axis=-1)
  return jnp.tanh(u), log_prob


def tanh_gaussian_mode(mean):
  """tanh(mean): the action the actor takes without exploration."""
  return jnp.tanh(jnp.asarray(mean, jnp.float32))
